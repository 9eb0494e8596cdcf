"""``python -m drod ...``: the same command line as the ``drod`` console script."""

import sys

from drod.cli import main

sys.exit(main())
