"""``python -m hecal``: the ``hecal`` command line (see ``hecal.cli``)."""

import sys

from .cli import main

sys.exit(main())
