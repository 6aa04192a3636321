"""The ``dropfoot`` command line: argument parsing, progress bars and exit codes around the API."""
from dropfoot.cli.app import main

__all__ = ["main"]
