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


_swallowed: list[BaseException] = []
"""Ctrl-Cs that Python could not raise: a KeyboardInterrupt that arrives while the interpreter
runs a callback (a weakref callback of the import machinery, a finalizer) is "ignored" and
printed as a traceback through ``sys.unraisablehook``, and the program goes on."""


def _keep_interrupts(previous):
    def hook(unraisable) -> None:
        if isinstance(unraisable.exc_value, KeyboardInterrupt):
            _swallowed.append(unraisable.exc_value)  # reported by main, not printed
        else:
            previous(unraisable)
    return hook


def main(argv=None) -> int:
    """Entry point of the ``dropfoot`` console script; returns the exit code.

    See :func:`dropfoot.cli.app.main`; this one also turns a Ctrl-C during the imports into
    exit code 130, including one that Python swallowed in a callback and one that a library
    swallowed or turned into another error (:mod:`dropfoot._interrupt`, imported here, not at
    the top, so that this function exists before anything is imported): the command does not
    start after it, and its outputs are not published.
    """
    sys.unraisablehook = _keep_interrupts(sys.unraisablehook)
    previous_handler = None
    try:
        from dropfoot import _interrupt

        previous_handler = _interrupt.install()
        from dropfoot.cli.app import main as run

        if _swallowed or _interrupt.received():
            return interrupted()
        code = run(argv)
        if code != 130 and (_swallowed or _interrupt.received()):  # 130: already reported
            return interrupted()
        return code
    except KeyboardInterrupt:
        return interrupted()
    except Exception:
        # A Ctrl-C that a C extension turned into another error while it was being imported
        # (pybind11's "ImportError: initialization failed") is still a Ctrl-C.
        if _received():
            return interrupted()
        raise
    finally:
        if previous_handler is not None:
            sys.modules["dropfoot._interrupt"].restore(previous_handler)


def _received() -> bool:
    """Whether :mod:`dropfoot._interrupt` (if it was imported) recorded a Ctrl-C."""
    module = sys.modules.get("dropfoot._interrupt")
    return bool(module is not None and module.received())
