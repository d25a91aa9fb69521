"""``python -m hifoojax``: the command line (see :mod:`hifoojax.cli`)."""

import sys

from .cli import main

sys.exit(main())
