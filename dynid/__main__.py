"""``python -m dynid``: the command line of :mod:`dynid.cli`."""

import sys

from dynid.cli import main

sys.exit(main())
