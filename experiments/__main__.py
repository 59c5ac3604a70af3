"""``python -m experiments``: the same command line as the ``vispos`` console script."""

import sys

from experiments.cli import main

sys.exit(main())
