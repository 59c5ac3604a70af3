"""``python -m vispos``: the same command line as the ``vispos`` console script."""

import sys

from vispos.cli import main

sys.exit(main())
