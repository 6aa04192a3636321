"""``python -m dropfoot.cli COMMAND ...``: the same as the ``dropfoot`` console script."""
import sys

from dropfoot.cli.app import main

sys.exit(main())
