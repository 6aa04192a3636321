"""Ctrl-C that no library can swallow.

Python's own SIGINT handler raises ``KeyboardInterrupt`` wherever the interpreter happens to be.
When that is inside a C extension's initialisation, the extension may turn it into an
``ImportError: initialization failed`` (pybind11, as in ``scipy.optimize._highspy``) or clear
it and carry on (the command then ran to its end and exited 0). The command line's handler,
:func:`on_sigint`, raises the same ``KeyboardInterrupt`` and also records that it came, so the
entry point reports the Ctrl-C whatever became of the exception, and :func:`check`, called before
outputs are moved into place, keeps a swallowed Ctrl-C from publishing them.

This module imports only :mod:`signal` (built in): the console script's entry point imports it
before anything else.
"""
from __future__ import annotations

import signal

__all__ = ["install", "restore", "received", "check", "on_sigint"]

_received = False


def on_sigint(signum: int, frame: object) -> None:
    """SIGINT handler: remember the Ctrl-C, then raise it as Python's default handler does."""
    global _received
    _received = True
    raise KeyboardInterrupt


def install() -> object:
    """Make :func:`on_sigint` the SIGINT handler; return the one it replaces, for
    :func:`restore`. Nothing changes, and ``None`` is returned, outside the main thread (where
    ``signal`` allows no handler) and when SIGINT is ignored: a process started with SIGINT
    ignored (a background job of a shell script, ``nohup``) keeps ignoring it, as Python
    itself does."""
    global _received
    _received = False
    try:
        if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
            return None
        return signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread
        return None


def restore(previous: object) -> None:
    """Put back the handler :func:`install` replaced (a host program, a test runner), and
    forget the Ctrl-C: it has been reported."""
    global _received
    _received = False
    if previous is not None:
        signal.signal(signal.SIGINT, previous)


def received() -> bool:
    """Whether a Ctrl-C came since :func:`install`, whatever became of its exception."""
    return _received


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a Ctrl-C came and was swallowed on its way up."""
    if _received:
        raise KeyboardInterrupt
