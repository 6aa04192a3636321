"""Closed-loop co-simulation of the orthosis over many gait cycles, with the paper's metrics.

This is the job behind ``dropfoot simulate``: the gait environment, a controller FMU and the
plant FMUs are wired by :func:`dropfoot.system.orthosis.orthosis_system` and run by
:class:`cosim.master.Master`; the recorded signals are then cut into gait cycles and scored with
the measures of §4.3 of the paper:

* tracking accuracy, eq. (23), over the swing samples of each cycle, with ``theta_base`` the
  ankle angle at the first swing sample (Fig. 8);
* fatigue ``1 - fitness`` at the end of each cycle (Fig. 9);
* the cost ``J`` of eq. (20) per cycle (θ in deg, p in kPa, t in s; weights ``w1``, ``w2``);
* the constraints of eq. (18): pulse width in ``[0, 300] us``, pressure in ``[0, 600] kPa``
  gauge.

The reference used by every metric is the gait environment's ``gait.theta_ref`` (the normative
curve of Fig. 6, evaluated at every recorded sample), which is the same for every controller;
our controllers track exactly that curve (their ``theta_ref`` output is its sample-and-hold).

Usage::

    run = run_simulation(SimulationSettings("hybrid", cycles=60), ensure_fmus("build/fmus"))
    write_outputs(run, "out/hybrid")     # timeseries.csv, cycles.csv, summary.json, figures
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time as _time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable
from xml.etree import ElementTree as ET

import numpy as np
import pandas as pd

from dropfoot._version import __version__
from dropfoot.errors import SettingsError
from dropfoot.fmi.build import DEFAULT_MACRO_STEP
from dropfoot.sim.metrics import W1, W2, cycle_cost, tracking_accuracy
from dropfoot.system.scenario import COMPONENTS, CONTROLLER_NAMES, validate_parameters
from dropfoot.system.scenario import parse_assignments as parse_settings

__all__ = [
    "COMPONENTS",
    "CONTROLLER_NAMES",
    "REQUIRED_FMUS",
    "SettingsError",
    "SimulationSettings",
    "SimulationRun",
    "ensure_fmus",
    "fmu_build_commit",
    "parse_settings",
    "validate_parameters",
    "resolve_controller",
    "controller_sample_period",
    "run_simulation",
    "cycle_metrics",
    "summary",
    "write_outputs",
]

REQUIRED_FMUS = ("muscle", "pam_valve", "ankle", "gait",
                 *(f"controller_{n}" for n in CONTROLLER_NAMES))
"""Stems of the FMUs :func:`ensure_fmus` keeps up to date."""

DEFAULT_SAMPLE_PERIOD = 0.025
"""Controller period assumed for a foreign controller FMU without ``sample_period`` [s]."""
PULSE_LIMITS_US = (0.0, 300.0)
"""Eq. (18): allowed stimulation pulse width [us]."""
PRESSURE_LIMITS_PA = (0.0, 600e3)
"""Eq. (18): allowed PAM gauge pressure [Pa]."""
_PULSE_TOL_US = 1e-9
_PRESSURE_TOL_PA = 1e-3
"""Round-off allowed at the bounds of eq. (18) before a sample counts as a violation."""
_GRID_TOL = 1e-9

TIMESERIES_CSV = "timeseries.csv"
CYCLES_CSV = "cycles.csv"
SUMMARY_JSON = "summary.json"
SYSTEM_SSD = "SystemStructure.ssd"
"""The wiring of the run as SSP 1.0, readable by other SSP tools and by ``cosim.read_ssd``."""


# ------------------------------------------------------------------------------------- FMUs
def fmu_build_commit(fmu: Path | str) -> str | None:
    """The commit stamped by ``dropfoot build`` in an FMU's modelDescription, if any.

    Parameters
    ----------
    fmu
        Path of the ``.fmu``.

    Returns
    -------
    str or None
        ``VendorAnnotations/Tool[@name="dropfoot"]/Build/@commit``; None when the file is not a
        readable FMU or carries no such stamp.
    """
    try:
        with zipfile.ZipFile(fmu) as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None
    for tool in root.iterfind("VendorAnnotations/Tool"):
        if tool.get("name") == "dropfoot":
            build = tool.find("Build")
            if build is not None:
                return build.get("commit")
    return None


def ensure_fmus(fmu_dir: Path | str, announce: Callable[[str], None] | None = None) -> Path:
    """Make sure ``fmu_dir`` holds every FMU of this checkout; build them if not.

    The FMUs are (re)built with :func:`dropfoot.fmi.build.build_all` when any of
    :data:`REQUIRED_FMUS` is missing or carries a build commit other than
    :func:`~dropfoot.fmi.build.source_commit`. A work tree with uncommitted changes is stamped
    ``<commit>-dirty`` whatever the changes, so edits made after a build in a dirty tree are not
    detected: rebuild with ``dropfoot build`` then.

    Parameters
    ----------
    fmu_dir
        Folder of the FMUs (created if needed).
    announce
        Called with a one-line message before a build (builds take a while).

    Returns
    -------
    Path
        ``fmu_dir``.
    """
    from dropfoot.fmi.build import build_all, source_commit

    fmu_dir = Path(fmu_dir)
    commit = source_commit()
    stale = [name for name in REQUIRED_FMUS
             if fmu_build_commit(fmu_dir / f"{name}.fmu") != commit]
    if stale:
        try:
            fmu_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SettingsError(f"cannot create FMU folder '{fmu_dir}': {exc.strerror}") from None
        if announce is not None:
            announce(f"building the FMUs into {fmu_dir} ({', '.join(stale)} missing or built "
                     f"from another commit than {commit})")
        build_all(fmu_dir)
    return fmu_dir





def resolve_controller(controller: str, fmu_dir: Path | str) -> Path:
    """The controller FMU: ``fmu_dir/controller_<name>.fmu`` for our names, else a path.

    Raises
    ------
    SettingsError
        If the FMU file does not exist, naming the path.
    """
    if controller in CONTROLLER_NAMES:
        path = Path(fmu_dir) / f"controller_{controller}.fmu"
    else:
        path = Path(controller).expanduser()
        if path.suffix.lower() != ".fmu":
            raise SettingsError(f"controller '{controller}' is neither one of "
                                f"{', '.join(CONTROLLER_NAMES)} nor a path to an .fmu file")
    if not path.is_file():
        raise SettingsError(f"controller FMU '{path}' does not exist")
    return path


def controller_sample_period(fmu: Path | str) -> float | None:
    """Start value of the FMU's ``sample_period`` parameter [s]; None when it has none.

    Raises
    ------
    SettingsError
        When the file is not a readable FMU.
    """
    from fmpy import read_model_description

    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # fmpy raises plain Exceptions for broken archives/XML
        raise SettingsError(f"cannot read controller FMU '{fmu}': {exc}") from None
    for variable in md.modelVariables:
        if variable.name == "sample_period" and variable.start is not None:
            return float(variable.start)
    return None


@dataclass
class SimulationSettings:
    """What to simulate.

    Attributes
    ----------
    controller
        ``hybrid``, ``fes``, ``pam``, ``none`` or the path of any controller FMU.
    cycles
        Number of gait cycles (positive integer); ``t_end = cycles * gait.cycle_period``.
    base_step
        Macro step of the master [s].
    record_interval
        Recording interval [s], a multiple of ``base_step``.
    algorithm
        ``jacobi`` or ``gauss-seidel``.
    parameters
        ``{component: {parameter: value}}`` overrides in SI units (see :func:`parse_settings`).
    w1, w2
        Weights of eq. (20) (§4.3 defaults).
    """

    controller: str = "hybrid"
    cycles: int = 60
    base_step: float = DEFAULT_MACRO_STEP
    record_interval: float = 5e-3
    algorithm: str = "jacobi"
    parameters: dict[str, dict[str, float]] = field(default_factory=dict)
    w1: float = W1
    w2: float = W2


@dataclass
class SimulationRun:
    """Result of :func:`run_simulation`.

    Attributes
    ----------
    timeseries
        ``time`` and ``<component>.<variable>`` columns; ``attrs["units"]`` holds the units.
    cycles
        One row per gait cycle (:func:`cycle_metrics`).
    summary
        Scalar results and the settings used (:func:`summary`).
    settings
        The settings of the run.
    system
        The wired system that ran (written as ``SystemStructure.ssd``).
    """

    timeseries: pd.DataFrame
    cycles: pd.DataFrame
    summary: dict[str, Any]
    settings: SimulationSettings
    system: Any = None


# ------------------------------------------------------------------------------------- run
def _grid_multiple(value: float, step: float, what: str, step_what: str = "base step") -> int:
    n = round(value / step)
    if n < 1 or abs(n * step - value) > _GRID_TOL * max(1.0, abs(value)):
        raise SettingsError(f"{what} {value:g} s is not a multiple of the {step_what} "
                            f"{step:g} s")
    return int(n)


def check_settings(settings: SimulationSettings) -> None:
    """Refuse bad cycles, steps, algorithm or recording grid (:class:`SettingsError`)."""
    from cosim.master import ALGORITHMS

    cycles = settings.cycles
    if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or cycles < 1:
        raise SettingsError(f"cycles must be a positive whole number, got {cycles!r}")
    for name in ("base_step", "record_interval"):
        value = getattr(settings, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise SettingsError(f"{name.replace('_', ' ')} must be a positive number of "
                                f"seconds, got {value!r}")
    if settings.algorithm not in ALGORITHMS:
        raise SettingsError(f"unknown algorithm '{settings.algorithm}' "
                            f"(known: {', '.join(ALGORITHMS)})")
    try:
        _grid_multiple(settings.record_interval, settings.base_step, "the record interval")
    except SettingsError as exc:
        raise SettingsError(f"{exc}: choose a base step that divides "
                            f"{settings.record_interval:g} s") from None


def sample_period_of(settings: SimulationSettings, fmu: Path) -> tuple[float, str]:
    """The controller's sample period [s] and where it came from (override, FMU, assumed)."""
    own = settings.parameters.get("controller", {})
    if "sample_period" in own:
        return float(own["sample_period"]), "set by controller.sample_period"
    start = controller_sample_period(fmu)
    if start is not None:
        return start, "start value of the controller FMU's sample_period"
    return DEFAULT_SAMPLE_PERIOD, (f"assumed {DEFAULT_SAMPLE_PERIOD:g} s: the controller FMU "
                                   f"has no sample_period parameter")


@dataclass
class PreparedRun:
    """The checked system of a run and its timing (see :func:`prepare_run`)."""

    system: Any
    controller_fmu: Path
    gait: Any
    t_end: float
    sample_period: float
    sample_period_source: str
    controller_multiple: int


def prepare_run(settings: SimulationSettings, fmu_dir: Path | str) -> PreparedRun:
    """Check ``settings`` and wire the orthosis, before anything is instantiated.

    The one set of checks of a run (``dropfoot simulate`` and ``dropfoot export-ssp``): cycles,
    steps, algorithm, the controller FMU, parameter overrides, and that the gait cycle, the end
    time and the controller's sample period lie on the base-step and recording grids.

    Raises
    ------
    SettingsError, dropfoot.model.parameters.ParameterError, cosim.errors.WiringError
        As :func:`run_simulation`.
    """
    from dropfoot.model.parameters import GAIT, make_params
    from dropfoot.system.orthosis import orthosis_system

    check_settings(settings)
    fmu = resolve_controller(settings.controller, fmu_dir)
    named = settings.controller if settings.controller in CONTROLLER_NAMES else None
    validate_parameters(settings.parameters, named)
    gait = make_params(GAIT, settings.parameters.get("gait"))
    _grid_multiple(gait.cycle_period, settings.record_interval, "gait.cycle_period",
                   "record interval")  # every cycle starts and ends on a recorded sample
    t_end = settings.cycles * gait.cycle_period
    period, period_source = sample_period_of(settings, fmu)
    multiple = _grid_multiple(period, settings.base_step, "the controller's sample period")
    _grid_multiple(t_end, settings.base_step,
                   f"the end time {settings.cycles} x cycle_period =")
    system = orthosis_system(fmu_dir, fmu, settings.parameters)
    return PreparedRun(system, fmu, gait, t_end, period, period_source, multiple)


def run_simulation(settings: SimulationSettings, fmu_dir: Path | str,
                   progress: Callable[[float], None] | None = None) -> SimulationRun:
    """Co-simulate ``settings.cycles`` gait cycles of the orthosis and score them.

    Parameters
    ----------
    settings
        Controller, cycles, steps, algorithm and parameter overrides.
    fmu_dir
        Folder with the plant, gait and controller FMUs (see :func:`ensure_fmus`).
    progress
        Called with the simulated time [s] after every recorded sample.

    Returns
    -------
    SimulationRun

    Raises
    ------
    SettingsError
        Bad settings: cycles, steps or algorithm, a missing controller FMU, a sample period or
        end time off the base-step grid, a gait cycle period off the recording grid.
    dropfoot.model.parameters.ParameterError
        Unknown or out-of-range parameter overrides.
    cosim.errors.WiringError
        The FMUs do not match the orthosis wiring (e.g. a foreign controller FMU).
    cosim.errors.CosimError
        An FMU call failed during the run.
    """
    from cosim.master import Master

    run = prepare_run(settings, fmu_dir)
    started = _time.perf_counter()
    with Master(run.system, settings.base_step,
                multiples={"controller": run.controller_multiple},
                algorithm=settings.algorithm, record_interval=settings.record_interval) as master:
        df = master.run(run.t_end, progress=progress)
    wall = _time.perf_counter() - started
    cycles = cycle_metrics(df, run.gait, settings.w1, settings.w2)
    info = summary(cycles, settings, wall_time_s=wall, simulated_time_s=run.t_end,
                   controller_fmu=run.controller_fmu, sample_period=run.sample_period,
                   sample_period_source=run.sample_period_source, fmu_dir=fmu_dir)
    return SimulationRun(df, cycles, info, settings, run.system)


# --------------------------------------------------------------------------------- metrics
def reference_column(df: pd.DataFrame) -> str:
    """The reference used by the metrics: ``gait.theta_ref``, else ``controller.theta_ref``."""
    for name in ("gait.theta_ref", "controller.theta_ref"):
        if name in df.columns:
            return name
    raise KeyError("the table has neither gait.theta_ref nor controller.theta_ref")


def cycle_segments(df: pd.DataFrame) -> list[tuple[int, np.ndarray]]:
    """Row indices of each complete gait cycle, the row at the cycle's end included.

    Cycle ``c`` is the rows with ``gait.cycle_index == c`` plus the first row of the next cycle
    (time ``(c + 1) T`` when the cycle period is on the recording grid), which closes the
    integrals at ``T``. A cycle without that end row (the row at ``t_end`` that opens a cycle
    never simulated) is left out.

    Returns
    -------
    list of (cycle, positional row indices)
    """
    index = df["gait.cycle_index"].to_numpy()
    segments = []
    for c in np.unique(index[index >= 0]):
        rows = np.flatnonzero(index == c)
        after = np.flatnonzero(index > c)
        if after.size == 0:
            continue
        segments.append((int(round(c)), np.append(rows, after[0])))
    return segments


def swing_mask(segment: pd.DataFrame, cycle_period: float) -> np.ndarray:
    """Swing samples of one cycle segment (as from :func:`cycle_segments`), end row excluded.

    A sample is in swing when ``gait.in_swing == 1`` and ``gait.cycle_time < cycle_period``.
    """
    in_swing = segment["gait.in_swing"].to_numpy() == 1.0
    inside = segment["gait.cycle_time"].to_numpy() < cycle_period
    mask = in_swing & inside
    mask[-1] = False
    return mask


def cost_swing_mask(segment: pd.DataFrame, cycle_period: float) -> np.ndarray:
    """Swing mask for the tracking integral of eq. (20): :func:`swing_mask` plus the end row,
    so that the integral over ``[t_swing, T]`` is closed at ``T``."""
    mask = swing_mask(segment, cycle_period)
    mask[-1] = bool(mask.any())
    return mask


def count_violations(pulse_width_us: np.ndarray, pressure_pa: np.ndarray) -> int:
    """Samples outside the constraints of eq. (18) (pulse width 0..300 us, pressure 0..600 kPa
    gauge), a round-off tolerance allowed at the bounds."""
    u = np.asarray(pulse_width_us, float)
    p = np.asarray(pressure_pa, float)
    bad_u = (u < PULSE_LIMITS_US[0] - _PULSE_TOL_US) | (u > PULSE_LIMITS_US[1] + _PULSE_TOL_US)
    bad_p = ((p < PRESSURE_LIMITS_PA[0] - _PRESSURE_TOL_PA)
             | (p > PRESSURE_LIMITS_PA[1] + _PRESSURE_TOL_PA))
    return int(np.count_nonzero(bad_u | bad_p | ~np.isfinite(u) | ~np.isfinite(p)))


def _one_cycle(segment: pd.DataFrame, cycle: int, cycle_period: float, reference: str,
               w1: float, w2: float, last_row_of_run: bool) -> dict[str, float]:
    t = segment["time"].to_numpy()
    theta = segment["ankle.theta"].to_numpy()
    ref = segment[reference].to_numpy()
    swing = swing_mask(segment, cycle_period)
    if swing.any():
        accuracy = tracking_accuracy(theta[swing], ref[swing], float(theta[swing][0]))
    else:
        accuracy = float("nan")
    fitness = segment["muscle.fitness"].to_numpy()
    pressure = segment["pam_valve.pressure"].to_numpy()
    pulse = segment["controller.pulse_width"].to_numpy()
    terms = cycle_cost(t, theta, ref, fitness, pressure, cost_swing_mask(segment, cycle_period),
                       w1, w2)
    own = slice(None) if last_row_of_run else slice(None, -1)  # every row counted once
    return {
        "cycle": cycle,
        "t_start": float(t[0]),
        "accuracy": accuracy,
        "fatigue": float(1.0 - fitness[-1]),
        "J": terms.total,
        "J_tracking": terms.tracking,
        "J_fatigue": terms.fatigue,
        "J_pressure": terms.pressure,
        "peak_pulse_width_us": float(np.max(pulse[own])),
        "peak_pressure_kPa": float(np.max(pressure[own]) / 1e3),
        "violations": count_violations(pulse[own], pressure[own]),
    }


CYCLE_COLUMNS = ("cycle", "t_start", "accuracy", "fatigue", "J", "J_tracking", "J_fatigue",
                 "J_pressure", "peak_pulse_width_us", "peak_pressure_kPa", "violations")


def cycle_metrics(df: pd.DataFrame, gait_params: Any, w1: float = W1, w2: float = W2
                  ) -> pd.DataFrame:
    """Per-cycle metrics of a closed-loop run.

    Parameters
    ----------
    df
        Result of the master (or :func:`cosim.results.read_csv` of it) with ``time``,
        ``gait.cycle_index``, ``gait.cycle_time``, ``gait.in_swing``, ``gait.theta_ref``,
        ``ankle.theta``, ``muscle.fitness``, ``pam_valve.pressure``, ``controller.pulse_width``.
    gait_params
        Gait parameters (``cycle_period``), e.g. ``make_params(GAIT, overrides)``.
    w1, w2
        Weights of eq. (20).

    Returns
    -------
    pandas.DataFrame
        One row per complete cycle, columns :data:`CYCLE_COLUMNS`: ``accuracy`` [%] of eq. (23)
        over the swing samples (``theta_base``: ankle angle at the first of them); ``fatigue``
        ``1 - fitness`` at the cycle's end; ``J`` and its terms of eq. (20) (deg, kPa, s; the
        tracking term over ``[t_swing, T]``); peaks of pulse width [us] and pressure [kPa];
        ``violations``: samples outside eq. (18), each recorded sample counted in one cycle.
    """
    reference = reference_column(df)
    segments = cycle_segments(df)
    last = len(df) - 1
    rows = [_one_cycle(df.iloc[rows].reset_index(drop=True), cycle, gait_params.cycle_period,
                       reference, w1, w2, last_row_of_run=bool(rows[-1] == last))
            for cycle, rows in segments]
    return pd.DataFrame(rows, columns=list(CYCLE_COLUMNS))


# --------------------------------------------------------------------------------- summary
def _mean(values: pd.Series) -> float:
    values = values.to_numpy(float)
    return float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")


def _source_commit() -> str:
    from dropfoot.fmi.build import source_commit

    return source_commit()


def summary(cycles: pd.DataFrame, settings: SimulationSettings, *, wall_time_s: float,
            simulated_time_s: float, controller_fmu: Path | str | None = None,
            sample_period: float | None = None, sample_period_source: str | None = None,
            fmu_dir: Path | str | None = None) -> dict[str, Any]:
    """Scalar results of a run and the settings used (what ``summary.json`` holds).

    ``J`` and its terms are the **mean per cycle** of eq. (20) (``J_definition`` says so), and
    ``J == J_tracking + J_fatigue + J_pressure``. ``real_time_factor`` is simulated time over
    wall time (above 1: faster than real time).
    """
    terms = {k: _mean(cycles[k]) for k in ("J_tracking", "J_fatigue", "J_pressure")}
    notes = []
    if sample_period_source and sample_period_source.startswith("assumed"):
        notes.append(f"controller sample period {sample_period_source}")
    accuracy = cycles["accuracy"]
    fmu_commit = fmu_build_commit(controller_fmu) if controller_fmu else None
    return {
        "J": terms["J_tracking"] + terms["J_fatigue"] + terms["J_pressure"],
        **terms,
        "J_definition": ("mean over the gait cycles of the per-cycle cost of eq. (20): "
                         "integral over swing of (theta_ref - theta)^2 [deg^2 s] + w1 * "
                         "integral of (1 - fitness)^2 [s] + w2 * integral of p^2 [kPa^2 s], "
                         "trapezoidal rule on the recorded samples"),
        "w1": settings.w1,
        "w2": settings.w2,
        "accuracy_mean": _mean(accuracy),
        "accuracy_first": float(accuracy.iloc[0]) if len(accuracy) else float("nan"),
        "accuracy_last": float(accuracy.iloc[-1]) if len(accuracy) else float("nan"),
        "accuracy_definition": "eq. (23) over each cycle's swing samples [%], theta_base = "
                               "ankle angle at the first swing sample, reference gait.theta_ref",
        "fatigue_final": float(cycles["fatigue"].iloc[-1]) if len(cycles) else float("nan"),
        "constraint_violations": int(cycles["violations"].sum()),
        "constraint_definition": "recorded samples with pulse width outside 0..300 us or PAM "
                                 "gauge pressure outside 0..600 kPa (eq. 18)",
        "wall_time_s": wall_time_s,
        "simulated_time_s": simulated_time_s,
        "real_time_factor": simulated_time_s / wall_time_s if wall_time_s > 0 else float("inf"),
        "cycles": len(cycles),
        "controller": settings.controller,
        "controller_fmu": str(controller_fmu) if controller_fmu else None,
        "sample_period_s": sample_period,
        "sample_period_source": sample_period_source,
        "notes": notes,
        "settings": {
            "controller": settings.controller,
            "cycles": settings.cycles,
            "base_step": settings.base_step,
            "record_interval": settings.record_interval,
            "algorithm": settings.algorithm,
            "parameters": settings.parameters,
            "fmu_dir": str(fmu_dir) if fmu_dir is not None else None,
            "commit": _source_commit(),
            "fmu_commit": fmu_commit,
            "version": __version__,
        },
    }


# --------------------------------------------------------------------------------- outputs
def _json_safe(value: Any) -> Any:
    """NaN/inf become None (strict JSON), numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_all(run: SimulationRun, folder: Path) -> list[Path]:
    from cosim.results import units_path, write_csv
    from cosim.ssp import write_ssd
    from dropfoot.io import plots

    timeseries = write_csv(run.timeseries, folder / TIMESERIES_CSV)
    paths = [timeseries, units_path(timeseries)]
    if run.system is not None:
        paths.append(write_ssd(run.system, folder / SYSTEM_SSD))
    run.cycles.to_csv(folder / CYCLES_CSV, index=False)
    paths.append(folder / CYCLES_CSV)
    text = json.dumps(_json_safe(run.summary), indent=2, allow_nan=False) + "\n"
    (folder / SUMMARY_JSON).write_text(text, encoding="utf-8")
    paths.append(folder / SUMMARY_JSON)
    gait = _gait(run.settings)
    paths += plots.all_figures(run.timeseries, run.cycles, folder,
                               label=_controller_label(run.settings.controller),
                               cycle_period=gait.cycle_period, t_swing=gait.t_swing)
    return paths


def _controller_label(controller: str) -> str:
    return controller if controller in CONTROLLER_NAMES else Path(controller).stem


def _gait(settings: SimulationSettings) -> Any:
    from dropfoot.model.parameters import GAIT, make_params

    return make_params(GAIT, settings.parameters.get("gait"))


def prepare_output_dir(out_dir: Path | str) -> Path:
    """Check early that results can be written to ``out_dir`` (before a long run).

    Creates the parent folder if needed and a scratch folder beside ``out_dir`` (removed).

    Raises
    ------
    SettingsError
        When ``out_dir`` is a file or its parent cannot be created or written.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SettingsError(f"output path '{out_dir}' exists and is not a folder")
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent)).rmdir()
    except OSError as exc:
        raise SettingsError(f"cannot write into '{out_dir.parent}': "
                            f"{exc.strerror or exc}") from None
    return out_dir


def write_outputs(run: SimulationRun, out_dir: Path | str) -> list[Path]:
    """Write ``timeseries.csv``, ``cycles.csv``, ``summary.json``, the figures and the wiring
    (``SystemStructure.ssd``).

    Everything is first written into a temporary sibling folder and then moved into place, so
    a failure leaves nothing half-written. An existing ``out_dir`` keeps its other files; only
    the files written here are replaced.

    Parameters
    ----------
    run
        Result of :func:`run_simulation`.
    out_dir
        Target folder (created with its parents).

    Returns
    -------
    list of Path
        The files written, inside ``out_dir``.

    Raises
    ------
    OSError
        When the folder cannot be written (nothing is left behind but what was there before).
    """
    out_dir = prepare_output_dir(out_dir)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        written = _write_all(run, staging)
        if not out_dir.exists():
            os.rename(staging, out_dir)
        else:
            blocked = [out_dir / p.name for p in written if (out_dir / p.name).is_dir()]
            if blocked:  # checked before anything is replaced
                raise SettingsError(f"cannot replace '{blocked[0]}': it is a folder")
            for path in written:
                os.replace(path, out_dir / path.name)
            staging.rmdir()
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return [out_dir / p.name for p in written]
