"""The package's exceptions: one base, :class:`DropfootError`, and a kind per cause.

Each kind also subclasses the built-in exception a caller would expect (``ValueError`` for bad
input, ``RuntimeError`` for a failed run), so ``except ValueError`` keeps working. The command
line prints a :class:`DropfootError` raised by a user's mistake as one line
(:func:`dropfoot.cli.errors.one_line`) and exits with 2; it never shows a traceback for one.

This module imports nothing else of the package, so every layer (and every FMU) can use it.
"""
from __future__ import annotations

__all__ = ["DropfootError", "UserError", "ParameterError", "ParameterSetError", "SettingsError",
           "StudyError", "GainsFileError", "ExperimentError", "EvaluationError"]


class DropfootError(Exception):
    """Base of every exception the package raises on purpose."""


class UserError(DropfootError):
    """A mistake in what the user asked for (an option, a file, a value); printed without a
    traceback."""


class ParameterError(DropfootError, ValueError):
    """Parameter values outside their allowed range or unknown names; lists every problem.

    Parameters
    ----------
    problems : list of str
        One sentence per problem, each naming the parameter and its allowed range.
    """

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


class ParameterSetError(ParameterError):
    """A parameter set (a built-in name or an ``.ssv`` file) cannot be used: unreadable,
    malformed, or holding unknown, mis-united, out-of-range or inconsistent values.

    Parameters
    ----------
    source : str
        The set: its file (as given) or its built-in name; it heads the message.
    problems : list of str
        One sentence per problem, each naming the parameter and, for a bad value, its allowed
        range.
    """

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        super().__init__(problems)

    def __str__(self) -> str:
        return f"parameter set {self.source}: " + "; ".join(self.problems)

    def __reduce__(self):  # picklable with its fields (the default would pass the message)
        return (type(self), (self.source, self.problems))


class SettingsError(DropfootError, ValueError):
    """A bad simulation setting (option, ``NAME=VALUE`` item, file); the message says which."""


class StudyError(DropfootError, ValueError):
    """A bad study input (parameter file, option); the message says which."""


class GainsFileError(DropfootError, ValueError):
    """A controller gains file (``--gains``: a CSV written by ``dropfoot optimize`` or an
    ``.ssv``) cannot be used; the message names the file and the problem."""


class ExperimentError(DropfootError, ValueError):
    """The experiment cannot be run as asked; the message says why."""


class EvaluationError(DropfootError, RuntimeError):
    """An evaluation raised an exception; the original exception is chained as ``__cause__``.

    Parameters
    ----------
    index : int
        Position of the failing item in the items given to ``Executor.map``.
    message : str
        The original exception's type and message, e.g. ``"ValueError: bad gain"``.
    description : str, optional
        The ``description`` given to ``Executor.map``, if any.
    item_repr : str, optional
        A (shortened) ``repr`` of the failing item.
    """

    def __init__(self, index: int, message: str, description: str = "",
                 item_repr: str = "") -> None:
        self.index = index
        self.message = message
        self.description = description
        self.item_repr = item_repr

    def __str__(self) -> str:
        where = f" of {self.description!r}" if self.description else ""
        item = f" (item {self.item_repr})" if self.item_repr else ""
        return f"evaluation {self.index}{where} failed{item}: {self.message}"

    def __reduce__(self):  # picklable, so that nested executors can pass it on
        return (type(self), (self.index, self.message, self.description, self.item_repr))
