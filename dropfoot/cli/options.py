"""Options shared by several commands, and the one way to declare a numeric option.

Every numeric option is declared with :func:`add_number` and a :class:`Bounds`; the command's
function is registered with :func:`set_command`, which checks every such option before the
command runs. A value that is not a number, not finite or out of range ends the command with one
line naming the option and the allowed range, e.g.
``--cycles: 0 is out of range: allowed 1 <= cycles <= 10000`` (exit code 2, through
:class:`~dropfoot.errors.UserError`). The check runs in the command rather than in argparse's
``type=`` so that it is the same whoever calls the command: ``dropfoot.cli.app.main`` or a test
that calls ``args.func(args)``.

The limits below are what a user would find sensible; each says why. They are not the physics'
limits (the parameter tables check those): they refuse runs that can never finish, or need more
memory than a workstation has, before anything starts.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from dropfoot.errors import UserError

__all__ = ["ArgumentParser", "Bounds", "add_number", "set_command", "check_numbers",
           "check_macro_steps", "add_orthosis_options", "orthosis_scenario",
           "add_params_option", "parameter_set", "add_gains_option",
           "note_unused_controller_values", "add_fmu_dir_option",
           "add_executor_options", "add_progress_option", "make_executor", "output_folder",
           "component_assignments", "SIMULATED_CYCLES", "EVALUATION_CYCLES", "BASE_STEP",
           "WORKERS", "POPSIZE", "MAXITER", "SEED", "MAX_MACRO_STEPS"]


@dataclass(frozen=True)
class Bounds:
    """The allowed values of a numeric option: ``lo <= value <= hi`` (``lo < value`` when
    ``open_lower``), whole numbers when ``integer``."""

    lo: float
    hi: float
    integer: bool = False
    open_lower: bool = False

    def describe(self, name: str) -> str:
        """``"1 <= cycles <= 10000"``."""
        low = "<" if self.open_lower else "<="
        return f"{self._text(self.lo)} {low} {name} <= {self._text(self.hi)}"

    def _text(self, value: float) -> str:
        return str(int(value)) if self.integer else f"{value:g}"

    def parse(self, option: str, name: str, value: Any) -> int | float:
        """The number ``value`` (the text typed, or a default) stands for, checked.

        Raises
        ------
        UserError
            ``"--cycles: 0 is out of range: allowed 1 <= cycles <= 10000"``, or that the text
            is not a (whole, finite) number.
        """
        text = str(value).strip()
        try:
            number = int(text) if self.integer else float(text)
        except ValueError:
            kind = "a whole number" if self.integer else "a number"
            raise UserError(f"{option}: '{text}' is not {kind}") from None
        if not math.isfinite(number):
            raise UserError(f"{option}: '{text}' is not a finite number")
        too_low = number <= self.lo if self.open_lower else number < self.lo
        if too_low or number > self.hi:
            raise UserError(f"{option}: {text} is out of range: allowed "
                            f"{self.describe(name)}")
        return number


# ------------------------------------------------------------------------------------- limits
SIMULATED_CYCLES = Bounds(1, 10_000, integer=True)
"""Gait cycles of one FMU co-simulation (simulate, experiment, study, export-ssp): 10000 cycles
are about 3 h of walking, 2.4 million recorded rows (about 1 GB) and 2-3 h of wall time at the
default step; the paper's study is 60 cycles."""

EVALUATION_CYCLES = Bounds(1, 1_000, integer=True)
"""Gait cycles of one evaluation that is repeated for every grid point, candidate or patient
(sweep, optimize, cohort, study --optimize-cycles)."""

BASE_STEP = Bounds(1e-5, 0.025)
"""Macro step [s]: no coarser step can divide the controllers' 0.025 s sample period; below
10 us a 60-cycle run is more than 7 million steps."""

WORKERS = Bounds(1, 256, integer=True)
"""Local worker processes: each is a Python interpreter with numpy, casadi and the FMUs loaded
(some 200 MB); more than 256 is more than any one machine runs well."""

POPSIZE = Bounds(1, 50, integer=True)
"""Differential evolution's population per tuned parameter (scipy's default is 15): at most
250 evaluations per generation for the five hybrid parameters."""

MAXITER = Bounds(1, 1_000, integer=True)
"""Generations of differential evolution (scipy's default cap)."""

SEED = Bounds(0, 2**32 - 1, integer=True)
"""Seeds: numpy's and scipy's legacy seeding takes 32-bit values."""

MAX_MACRO_STEPS = 20_000_000
"""Macro steps of one co-simulation (run length / step): about 3-4 h at the 0.6 ms a macro step
of the five FMUs takes; 10000 cycles at the default 1 ms step are 11 million."""


# ------------------------------------------------------------------------------- declaration
class ArgumentParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (argparse prints the usage first)."""

    def error(self, message: str):
        """Print ``prog: error: message`` on one line and exit with code 2."""
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help' for usage)\n")


def add_number(p: argparse.ArgumentParser, flag: str, bounds: Bounds, *, default: Any = None,
               help: str, metavar: str | None = None) -> None:
    """Add the numeric option ``flag`` with its allowed range (checked by :func:`set_command`).

    Parameters
    ----------
    p
        The command's parser.
    flag
        The option, e.g. ``"--cycles"``; its value is ``args.cycles``.
    bounds
        The allowed values; the help text states them.
    default
        The value when the option is not given (``None``: not checked).
    help
        What the option means, with its default; the allowed range is appended.
    metavar
        The placeholder in the usage (default: the option name in capitals).
    """
    dest = flag.lstrip("-").replace("-", "_")
    allowed = f"allowed: {bounds.describe(dest)}"
    # "... (default: 3)" -> "... (default: 3; allowed: 1 <= cycles <= 1000)"
    help = f"{help[:-1]}; {allowed})" if help.endswith(")") else f"{help} ({allowed})"
    p.add_argument(flag, default=default, metavar=metavar or dest.upper(), help=help)
    numbers = dict(p.get_default("_numbers") or {})
    numbers[dest] = (flag, bounds)
    p.set_defaults(_numbers=numbers)


def check_numbers(args: argparse.Namespace) -> None:
    """Replace the text of every option of :func:`add_number` in ``args`` by its number.

    Raises
    ------
    UserError
        Naming the first option that is not a number or out of range, with the range.
    """
    numbers: Mapping[str, tuple[str, Bounds]] = getattr(args, "_numbers", None) or {}
    for dest, (flag, bounds) in numbers.items():
        value = getattr(args, dest)
        if value is not None:
            setattr(args, dest, bounds.parse(flag, dest, value))


def set_command(p: argparse.ArgumentParser, func: Callable[[argparse.Namespace], int]) -> None:
    """Make ``func(args)`` the command of ``p``: called after :func:`check_numbers`, and
    followed, however it ends, by the release of the output folders it claimed
    (:func:`output_folder`)."""
    def command(args: argparse.Namespace) -> int:
        try:
            check_numbers(args)
            return func(args)
        finally:
            outputs = sys.modules.get("dropfoot.io.outputs")  # not imported: nothing claimed
            if outputs is not None:
                outputs.release_output_dirs()

    command.__doc__ = func.__doc__
    p.set_defaults(func=command)


def check_macro_steps(duration: float, step: float, what: str,
                      limit: int = MAX_MACRO_STEPS) -> None:
    """Refuse a co-simulation of more than ``limit`` macro steps (it would run for hours).

    Parameters
    ----------
    duration, step
        Simulated time and macro step [s].
    what
        The options that set them, for the message, e.g. ``"--cycles 9000 at --base-step 1e-05"``.
    limit
        At most this many steps.

    Raises
    ------
    UserError
        ``"--cycles 9000 at --base-step 1e-05 is 1e+09 macro steps: at most 2e+07 ..."``.
    """
    steps = duration / step
    if steps > limit:
        raise UserError(f"{what} is {steps:.3g} macro steps of the master: at most {limit:.3g} "
                        f"(fewer cycles or a larger step)")


# --------------------------------------------------------------------------- shared options
def add_fmu_dir_option(p: argparse.ArgumentParser,
                       help: str = "folder of the FMUs, built there if missing or stale") -> None:
    """``--fmu-dir DIR`` (default ``build/fmus``)."""
    p.add_argument("--fmu-dir", default="build/fmus", metavar="DIR",
                   help=f"{help} (default: build/fmus)")


PARAMS_HELP = ("the parameter set to start from: physiological (the literature values of "
               "'dropfoot params'; default), paper-fit (the fit to the paper, once calibrated) "
               "or an .ssv file (docs/parameters.md)")


def add_params_option(p: argparse.ArgumentParser, help: str = PARAMS_HELP) -> None:
    """``--params NAME|FILE.ssv``: the parameter set a command runs on (see
    :func:`parameter_set`); ``--set`` overrides it."""
    p.add_argument("--params", default="physiological", metavar="NAME|FILE.ssv", help=help)


def parameter_set(args: argparse.Namespace, option: str = "--params"):
    """The :class:`~dropfoot.model.parameter_sets.ParameterSet` of ``--params``, read and
    checked before anything runs.

    Raises
    ------
    UserError
        One line: a CSV (controller gains, given with ``--gains``), an unknown name, a missing
        or bad file (naming it, the parameter and its allowed range), or a placeholder set.
    """
    from dropfoot.errors import ParameterSetError
    from dropfoot.system.parameter_files import load_parameter_set

    text = str(args.params).strip()
    if text.lower().endswith(".csv"):
        raise UserError(f"{option} '{text}': controller gains in a CSV (optimum_<controller>.csv "
                        f"of 'dropfoot optimize') are given with --gains; {option} takes a "
                        f"parameter set: physiological, paper-fit or an .ssv file")
    try:
        return load_parameter_set(text)
    except ParameterSetError as exc:
        raise UserError(f"{option}: {' '.join(str(exc).split())}") from None


def note_unused_controller_values(params) -> None:
    """Say on stderr that a ``--params`` set's controller values are not used: the commands
    that run several controllers (study, experiment, cohort) take gains from ``--gains``."""
    if params.controller is not None:
        print(f"note: --params {params.source}: its controller values (for "
              f"{params.controller}) are not used here; give the file to --gains for them",
              file=sys.stderr)


def add_orthosis_options(p: argparse.ArgumentParser) -> None:
    """``--controller``, ``--params``, ``--set`` and ``--fmu-dir``: the orthosis a command
    wires, as ``dropfoot simulate`` runs it (also ``dropfoot export-ssp``); see
    :func:`orthosis_scenario`."""
    p.add_argument("--controller", default=None, metavar="NAME|PATH.fmu",
                   help="hybrid, fes, pam or none (our controllers, Table 3 gains), or the path "
                        "of any FMU with the controller interface (default: the controller "
                        "whose gains the --params set carries, else hybrid)")
    add_params_option(p)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter of the set: component.parameter=value in SI "
                        "units (repeatable; 'dropfoot params' lists them)")
    add_fmu_dir_option(p)


def orthosis_scenario(args: argparse.Namespace, cycles: int):
    """The :class:`~dropfoot.system.scenario.Scenario` of :func:`add_orthosis_options`:
    ``--controller`` on the ``--params`` set with the ``--set`` overrides on top.

    Raises
    ------
    UserError
        One line naming the bad option, parameter or file.
    """
    from dropfoot.cli.errors import one_line
    from dropfoot.errors import ParameterError, SettingsError
    from dropfoot.system.scenario import Scenario, parse_assignments

    params = parameter_set(args)
    controller = args.controller or params.controller or "hybrid"
    try:
        return Scenario(controller, parse_assignments(args.set), cycles, params)
    except (SettingsError, ParameterError) as exc:
        raise UserError(one_line(exc)) from None


def add_progress_option(p: argparse.ArgumentParser) -> None:
    """``--no-progress``."""
    p.add_argument("--no-progress", action="store_true",
                   help="no progress on stderr (a bar on a terminal, else a line per stage)")


def add_executor_options(p: argparse.ArgumentParser, *, scheduler: bool = True,
                         default_workers: int | None = None,
                         workers_help: str = "local worker processes (default: one per core; "
                                             "1 runs in-process)") -> None:
    """``--scheduler ADDRESS`` (unless ``scheduler`` is false), ``--workers N`` and
    ``--no-progress``: where the evaluations run (see :func:`make_executor`)."""
    if scheduler:
        p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the evaluations on a Dask cluster, e.g. tcp://host:8786; its "
                            "workers must see the FMUs (default: local worker processes)")
    add_number(p, "--workers", WORKERS, default=default_workers, metavar="N", help=workers_help)
    add_progress_option(p)


def make_executor(args: argparse.Namespace):
    """The executor of ``--scheduler`` and ``--workers`` (:func:`add_executor_options`).

    Raises
    ------
    UserError
        A bad scheduler address, an unreachable scheduler or Dask missing, on one line.
    """
    from dropfoot.studies.executor import make_executor as make

    try:
        return make(getattr(args, "scheduler", None), args.workers)
    except (ValueError, OSError, ImportError) as exc:
        raise UserError(" ".join(str(exc).split())) from None


def output_folder(text: str, option: str = "--out") -> Path:
    """Check and claim the output folder ``text`` before a long run
    (:func:`dropfoot.io.outputs.prepare_output_dir`: locked against another run into it).

    Raises
    ------
    UserError
        Blank, a file, not writable, or being written by another dropfoot run.
    """
    from dropfoot.errors import SettingsError
    from dropfoot.io.outputs import prepare_output_dir

    if not text.strip():
        raise UserError(f"{option} must name a folder")
    try:
        return prepare_output_dir(text)
    except SettingsError as exc:
        raise UserError(str(exc)) from None


def component_assignments(items: Sequence[str], option: str,
                          component: str) -> dict[str, float]:
    """``--pam r0=0.005`` items -> ``{"r0": 0.005}``: ``NAME=VALUE`` settings of one component,
    parsed by :func:`dropfoot.system.scenario.parse_assignments` (as ``component.NAME=VALUE``).

    Raises
    ------
    UserError
        Naming ``option`` and the bad item.
    """
    from dropfoot.errors import SettingsError
    from dropfoot.system.scenario import parse_assignments

    for item in items:
        name, sep, _ = item.partition("=")
        if not sep or not name.strip():
            raise UserError(f"{option} expects NAME=VALUE, got '{item}'")
    try:
        parsed = parse_assignments([f"{component}.{item.strip()}" for item in items])
    except SettingsError as exc:  # the message names '--set component.NAME'
        raise UserError(str(exc).replace(f"--set {component}.", f"{option} ")) from None
    return parsed.get(component, {})


def add_gains_option(p: argparse.ArgumentParser, default_text: str) -> None:
    """``--gains FILE``: controller gains from ``optimum_<controller>.csv`` files of ``dropfoot
    optimize`` or ``.ssv`` files carrying them (repeatable; read by
    :func:`dropfoot.studies.gains.read_gains`)."""
    p.add_argument("--gains", action="extend", nargs="+", default=[],
                   metavar="FILE.csv|FILE.ssv",
                   help="controller gains: optimum_<controller>.csv of 'dropfoot optimize' "
                        "(the row of its controller) or an .ssv with controller values, e.g. "
                        f"optimum_<controller>.ssv (repeatable; {default_text})")


def add_search_options(p: argparse.ArgumentParser, popsize: int, maxiter: int) -> None:
    """``--popsize``, ``--maxiter`` and ``--seed`` of the optimiser's global search
    (differential evolution), with this command's defaults."""
    add_number(p, "--popsize", POPSIZE, default=popsize, metavar="N",
               help=f"population per parameter of the global search (default: {popsize})")
    add_number(p, "--maxiter", MAXITER, default=maxiter, metavar="N",
               help=f"generations of the global search (default: {maxiter})")
    add_number(p, "--seed", SEED, default=1, help="seed of the global search (default: 1)")


_ENGINE_HELP = {
    "compiled": "the closed loop generated from the equations and compiled (fast; default)",
    "reference": "the scipy ground truth (slow)",
    "cosim": "the FMU co-simulation (what a device runs; slow, first-order coupling error)",
}


def add_engine_option(p: argparse.ArgumentParser,
                      choices: Sequence[str] = ("compiled", "reference"), note: str = "") -> None:
    """``--engine``: where a search scores its candidates, or where a run goes
    (docs/engines.md); the first choice is the default, ``note`` ends the help."""
    p.add_argument("--engine", choices=list(choices), default=choices[0],
                   help="; ".join(f"{c}: {_ENGINE_HELP[c]}" for c in choices) + note)
