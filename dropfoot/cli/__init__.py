"""The ``dropfoot`` command line: argument parsing, progress and exit codes around the API.

This module imports nothing of the package, so that :func:`main`, the console script's entry
point, exists before anything slow is imported: a Ctrl-C at any moment after the interpreter has
started ends with one line and exit code 130, never a traceback.
"""
import sys

__all__ = ["main", "interrupted"]


def interrupted() -> int:
    """Report a Ctrl-C on stderr; return its exit code, 130 (128 + SIGINT)."""
    print("dropfoot: interrupted", file=sys.stderr)
    return 130


def main(argv=None) -> int:
    """Entry point of the ``dropfoot`` console script; returns the exit code.

    See :func:`dropfoot.cli.app.main`; this one also turns a Ctrl-C during the imports into
    exit code 130.
    """
    try:
        from dropfoot.cli.app import main as run

        return run(argv)
    except KeyboardInterrupt:
        return interrupted()
