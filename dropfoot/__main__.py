"""``python -m dropfoot COMMAND ...``: the same as the ``dropfoot`` console script."""
import sys

from dropfoot.cli import main

sys.exit(main())
