"""Controller gains from files: the one reader behind ``--gains`` (study, experiment, cohort).

A gains file is either

* a CSV table with a ``controller`` column, such as the ``optimum_<controller>.csv`` that
  ``dropfoot optimize`` writes or a ``study.csv``: the row whose ``controller`` is exactly one
  of ours (``fes``, ``pam``, ``hybrid``, ``none``) gives that controller's values, one column
  per own parameter (``kp``, ``ki``, ``kd``, ``t_pc``, ``t_pr``, ``sample_period``...; empty
  cells are not values). Rows such as ``hybrid (Table 3)`` are comparison rows: skipped. A
  ``J`` column is kept as the optimiser's J.
* an ``.ssv`` parameter set carrying controller values (:mod:`dropfoot.system.parameter_files`,
  e.g. the ``optimum_<controller>.ssv`` of ``dropfoot optimize``): its ``controller.*`` values,
  for the controller it names. Its other values are not gains: give the file to ``--params``
  for those.

The rules, the same for every command: every tuned parameter of the controller (those
``dropfoot optimize`` searches) must be given, as a finite number in its allowed range, and the
values must be consistent (``t_pc <= t_pr``); a controller may appear once, in one row of one
file; a file must hold a row for at least one of the controllers asked for.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import pandas as pd

from dropfoot.errors import GainsFileError, ParameterError, ParameterSetError
from dropfoot.model.parameters import BOUND_TO_GAIT, CONTROLLERS
from dropfoot.studies.tuning import TUNED, pid_form_of, tuned_names
from dropfoot.system.parameter_checks import validate_parameters
from dropfoot.system.parameter_files import read_parameter_set

__all__ = ["ControllerSetting", "own_parameters", "read_gains_file", "read_gains"]


@dataclass
class ControllerSetting:
    """The parameters one controller runs with, and where they came from."""

    controller: str
    parameters: dict[str, float]
    source: str
    """``paper Table 3``, ``optimized (...)`` or ``file <path>``."""
    J_tuning: float = math.nan
    tuning_cycles: float = math.nan
    evaluations: float = math.nan


def own_parameters(controller: str) -> list[str]:
    """The parameters of ``controller`` a gains file may set (not the gait timing it
    inherits)."""
    return [p.name for p in CONTROLLERS[controller] if p.name not in BOUND_TO_GAIT]


def _checked(path: Path, controller: str, values: Mapping[str, float]) -> dict[str, float]:
    """``values`` when they hold every tuned parameter, in range and consistent."""
    names = tuned_names(controller, pid_form_of(controller, values)) if controller in TUNED \
        else ()
    missing = [n for n in names if n not in values]
    if missing:
        form = ("" if not set(missing) & {"ki_sample", "kd_sample"} else
                "; the per-sample PID form (pid_form 1) is the default: a file of continuous "
                "gains ki, kd sets pid_form = 0")
        raise GainsFileError(f"gains file '{path}', controller '{controller}': no value for "
                             f"{', '.join(missing)} (every tuned parameter is needed{form})")
    try:
        validate_parameters({"controller": dict(values)}, controller)
    except ParameterError as exc:
        raise GainsFileError(f"gains file '{path}', controller '{controller}': "
                             + "; ".join(exc.problems)) from None
    return dict(values)


def _csv_values(path: Path, table: pd.DataFrame, row: pd.Series,
                controller: str) -> dict[str, float]:
    values = {}
    for name in own_parameters(controller):
        if name not in table.columns or pd.isna(row[name]):
            continue
        value = pd.to_numeric(row[name], errors="coerce")
        if pd.isna(value) or not math.isfinite(float(value)):
            raise GainsFileError(f"gains file '{path}', controller '{controller}': '{name}' = "
                                 f"'{row[name]}' is not a finite number")
        values[name] = float(value)
    return values


def _read_csv(path: Path, controllers: Sequence[str]) -> dict[str, ControllerSetting]:
    try:
        table = pd.read_csv(path)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError,
            pd.errors.EmptyDataError) as exc:
        raise GainsFileError(f"cannot read gains file '{path}' as CSV: "
                             f"{' '.join(str(getattr(exc, 'strerror', None) or exc).split())}"
                             ) from None
    if "controller" not in table.columns:
        raise GainsFileError(f"gains file '{path}' has no 'controller' column (expected the "
                             f"optimum_<controller>.csv written by 'dropfoot optimize')")
    found: dict[str, ControllerSetting] = {}
    names = table["controller"].astype(str).str.strip()
    for controller in controllers:
        rows = table[names == controller]
        if len(rows) > 1:
            raise GainsFileError(f"gains file '{path}' has more than one row for "
                                 f"'{controller}'")
        if rows.empty:
            continue
        row = rows.iloc[0]
        values = _checked(path, controller, _csv_values(path, table, row, controller))
        J = float(row["J"]) if "J" in table.columns and pd.notna(row["J"]) else math.nan
        found[controller] = ControllerSetting(controller, values, f"file {path}", J_tuning=J)
    return found


def _read_ssv(path: Path, controllers: Sequence[str]) -> dict[str, ControllerSetting]:
    try:
        params = read_parameter_set(path)
    except ParameterSetError as exc:
        raise GainsFileError(f"gains file {' '.join(str(exc).split())}") from None
    values = params.values("controller")
    if params.controller is None or not values:
        raise GainsFileError(f"gains file '{path}' carries no controller values (an .ssv "
                             f"given to --gains needs controller.* values and the controller "
                             f"they are for)")
    if params.controller not in controllers:
        return {}
    return {params.controller: ControllerSetting(
        params.controller, _checked(path, params.controller, values), f"file {path}")}


def read_gains_file(path: Path | str, controllers: Sequence[str]) -> dict[str, ControllerSetting]:
    """The gains of ``controllers`` in one file (a CSV or an ``.ssv``; see the module doc).

    Raises
    ------
    dropfoot.errors.GainsFileError
        Naming the file: missing or unreadable, no ``controller`` column, a controller in two
        rows, a missing, non-numeric, out-of-range or inconsistent value, an ``.ssv`` without
        controller values, or no row for any of ``controllers``.
    """
    path = Path(path)
    if not path.is_file():
        raise GainsFileError(f"gains file '{path}' does not exist")
    read = _read_ssv if path.suffix.lower() == ".ssv" else _read_csv
    found = read(path, controllers)
    if not found:
        raise GainsFileError(f"gains file '{path}' has no row for {', '.join(controllers)} "
                             f"(expected the optimum_<controller>.csv or .ssv written by "
                             f"'dropfoot optimize')")
    return found


def read_gains(paths: Iterable[Path | str],
               controllers: Sequence[str]) -> dict[str, ControllerSetting]:
    """The gains of ``controllers`` in several files (:func:`read_gains_file`); controllers in
    none of them are absent from the result (their callers use Table 3 or the optimiser).

    Raises
    ------
    dropfoot.errors.GainsFileError
        A bad file, or one controller in two files (naming both).
    """
    found: dict[str, ControllerSetting] = {}
    for path in paths:
        for name, setting in read_gains_file(path, controllers).items():
            if name in found:
                raise GainsFileError(f"controller '{name}' has gains in both "
                                     f"'{found[name].source[len('file '):]}' and '{path}'")
            found[name] = setting
    return found
