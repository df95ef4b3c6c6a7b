"""``python -m hecal``: the ``hecal`` command line (see ``hecal.cli.commands``)."""

import sys

from hecal.cli.commands import main

sys.exit(main())
