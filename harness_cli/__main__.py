"""``python -m harness_cli``: the ``harness`` console script."""

import sys

from harness_cli.main import main

sys.exit(main())
