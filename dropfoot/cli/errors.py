"""How the command line reports an error: on one line."""
from __future__ import annotations

from dropfoot.errors import ParameterSetError, UserError

__all__ = ["UserError", "one_line"]


def one_line(exc: BaseException) -> str:
    """An error message folded onto one line: wiring problems, the FMU log lines of a failed
    co-simulation (the last three that are not ``[ok]``), or every problem of a
    :class:`ParameterError` (after the file of a :class:`ParameterSetError`)."""
    from cosim.errors import (  # cosim imports nothing of dropfoot
        CosimError,
        WiringError,
    )

    if isinstance(exc, WiringError):
        if len(exc.problems) == 1:
            return f"wiring problem: {exc.problems[0]}"
        return f"{len(exc.problems)} wiring problems: " + "; ".join(exc.problems)
    if isinstance(exc, CosimError):
        head = str(exc).splitlines()[0]
        errors = [line for line in exc.log if not line.startswith("[ok]")]
        return head + (f"; FMU log: {' | '.join(errors[-3:])}" if errors else "")
    if isinstance(exc, ParameterSetError):  # its problems, headed by its file (or name)
        return " ".join(str(exc).split())
    problems = getattr(exc, "problems", None)
    if problems:
        return "; ".join(problems)
    return " ".join(str(exc).split())
