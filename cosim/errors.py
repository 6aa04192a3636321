"""Exceptions of the co-simulation master.

* :class:`WiringError`: the system description is wrong (a malformed ``.ssd``, a connection to a
  variable that does not exist, an output wired to an output, mismatched units ...). Raised
  before any FMU is instantiated; the message lists every problem found, one per line.
* :class:`ParameterValuesError`: a parameter values file (``.ssv``) cannot be read; every
  problem listed, each with its line.
* :class:`CosimError`: an FMU call failed while the system was running. The message names the
  FMU instance, the simulation time, the FMI function and the FMU's own log lines.
* :class:`NonFiniteError`: a :class:`CosimError` raised when an FMU output about to be passed on
  to another FMU is NaN or infinite; it names the instance and variable that produced it.
"""
from __future__ import annotations

import math
from typing import Sequence

__all__ = ["WiringError", "ParameterValuesError", "CosimError", "NonFiniteError"]

_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


def status_label(status: int | None) -> str:
    """Name of an FMI 2.0 status code (``3 -> 'error'``); ``'unknown'`` for anything else."""
    if status is not None and 0 <= status < len(_STATUS):
        return _STATUS[status]
    return "unknown"


class WiringError(ValueError):
    """The system description is invalid; :attr:`problems` holds one line per problem.

    Parameters
    ----------
    problems
        Every problem found, each a self-contained sentence naming the element concerned.
    origin
        The file the system came from (an ``.ssd``), if any; it heads the message.
    system
        Name of the system, if known.
    """

    def __init__(self, problems: Sequence[str], origin: str | None = None,
                 system: str | None = None):
        self.problems = list(problems)
        self.origin = origin
        self.system = system
        where = []
        if system:
            where.append(f"system '{system}'")
        if origin:
            where.append(f"from {origin}")
        head = f"{len(self.problems)} wiring problem(s)"
        if where:
            head += " in " + " ".join(where)
        super().__init__(head + ":\n" + "\n".join(f"  - {p}" for p in self.problems))


class ParameterValuesError(ValueError):
    """An SSP parameter values file (``.ssv``) is unreadable or malformed.

    Parameters
    ----------
    problems
        Every problem found, each naming its line and element.
    origin
        The file; it heads the message.
    """

    def __init__(self, problems: Sequence[str], origin: str | None = None):
        self.problems = list(problems)
        self.origin = origin
        head = f"{origin}: " if origin else ""
        super().__init__(head + "; ".join(self.problems))

    def __reduce__(self):  # picklable with its fields (the default would pass the message)
        return (type(self), (self.problems, self.origin))


class CosimError(RuntimeError):
    """An FMI call failed during a co-simulation run.

    Parameters
    ----------
    instance
        Name of the FMU instance (the component name).
    time
        Simulation time of the failing call [s] (the communication point for ``fmi2DoStep``).
    function
        The FMI function that failed, e.g. ``fmi2DoStep``.
    status
        The FMI status it returned (2 discard, 3 error, 4 fatal), None when it did not return one.
    log
        The FMU's log lines, oldest first.
    detail
        Extra text (e.g. the Python exception raised by fmpy when there is no status).
    head
        First line of the message, replacing the default ``FMU instance '...' failed in ...``.
    """

    def __init__(self, instance: str, time: float, function: str, status: int | None,
                 log: Sequence[str] = (), detail: str = "", *, head: str | None = None):
        self.instance = instance
        self.time = time
        self.function = function
        self.status = status
        self.log = list(log)
        if head is None:
            head = f"FMU instance '{instance}' failed in {function} at t = {time:g} s"
            if status is not None:
                head += f" (status {status}, {status_label(status)})"
            if detail:
                head += f": {detail}"
        body = "\n".join(f"  {line}" for line in self.log) if self.log else "  (no log lines)"
        super().__init__(f"{head}\nFMU log of '{instance}':\n{body}")


class NonFiniteError(CosimError):
    """An FMU output that the master was about to set on an input is NaN or infinite.

    The run stops before the value reaches the driven FMU, so the error names the FMU that
    produced it (:attr:`instance`, with its log), not the one that would have refused it.

    Parameters
    ----------
    instance
        The FMU instance whose output it is.
    variable
        The output variable.
    value
        The non-finite value.
    time
        Master time at which it was to be passed on [s].
    target
        The input it was to be set on, ``"<component>.<input>"``.
    log
        The producing FMU's log lines, oldest first.
    """

    def __init__(self, instance: str, variable: str, value: float, time: float, target: str,
                 log: Sequence[str] = ()):
        self.variable = variable
        self.value = value
        self.target = target
        label = "NaN" if math.isnan(value) else f"{value:+}"
        head = (f"{instance}.{variable} is {label} at t = {time:g} s (output of instance "
                f"'{instance}', input of {target})")
        super().__init__(instance, time, "fmi2GetReal", None, log, head=head)
