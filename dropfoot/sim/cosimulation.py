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

import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from cosim.interface import read_interface
from cosim.master import ALGORITHMS, Master
from cosim.results import CsvWriter, read_csv
from dropfoot.control.mpc.spec import MPC_MODEL_IDENTIFIER, MPC_SPEC
from dropfoot.errors import SettingsError
from dropfoot.fmi.build import DEFAULT_MACRO_STEP
from dropfoot.fmi.library import (
    DEFAULT_SAMPLE_PERIOD,
    controller_sample_period,
    resolve_controller,
)
from dropfoot.io.outputs import TIMESERIES_CSV
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.model.timegrid import steps_in
from dropfoot.sim.metrics import (
    DEFAULT_J_HORIZON,
    W1,
    W2,
    CycleScorer,
    check_horizon,
    cycle_metrics,
)
from dropfoot.sim.summary import summary
from dropfoot.system.orthosis import orthosis_system
from dropfoot.system.parameter_files import system_annotation
from dropfoot.system.scenario import CONTROLLER_NAMES, Scenario, validate_parameters

__all__ = ["SimulationSettings", "SimulationRun", "PreparedRun", "check_settings",
           "prepare_run", "run_simulation"]


# ------------------------------------------------------------------------------------- FMUs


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
    parameter_set
        The provenance of the parameter set the overrides came from
        (:meth:`dropfoot.model.parameter_sets.ParameterSet.provenance`), or None.
    w1, w2
        Weights of eq. (20) (§4.3 defaults).
    J_horizon
        How the per-cycle costs make the run's J in ``summary.json``: ``"mean"`` (default),
        ``"first"`` or ``"sum"`` (:data:`~dropfoot.sim.metrics.J_HORIZONS`).
    """

    controller: str = "hybrid"
    cycles: int = 60
    base_step: float = DEFAULT_MACRO_STEP
    record_interval: float = 5e-3
    algorithm: str = "jacobi"
    parameters: dict[str, dict[str, float]] = field(default_factory=dict)
    w1: float = W1
    w2: float = W2
    parameter_set: dict[str, Any] | None = None
    J_horizon: str = DEFAULT_J_HORIZON

    def __post_init__(self) -> None:
        check_horizon(self.J_horizon)

    @classmethod
    def from_scenario(cls, scenario: Scenario, **numerics: Any) -> "SimulationSettings":
        """The settings that run ``scenario``; ``numerics`` are the engine's own (``base_step``,
        ``record_interval``, ``algorithm``, ``w1``, ``w2``, ``J_horizon``)."""
        return cls(scenario.controller, scenario.cycles, parameters=scenario.overrides(),
                   parameter_set=scenario.parameter_set.provenance(), **numerics)


@dataclass
class SimulationRun:
    """Result of :func:`run_simulation`.

    Attributes
    ----------
    frame
        The recorded time series in memory, or None when it was streamed to
        :attr:`timeseries_file`.
    cycles
        One row per gait cycle (:func:`~dropfoot.sim.metrics.cycle_metrics`).
    summary
        Scalar results and the settings used (:func:`~dropfoot.sim.summary.summary`).
    settings
        The settings of the run.
    system
        The wired system that ran (written as ``SystemStructure.ssd``).
    timeseries_file
        Where a streamed run wrote its time series (``timeseries.csv`` and its units sidecar).
    preview_frame
        Of a streamed run: the rows of its first and last cycles, what the figures draw.
    """

    frame: pd.DataFrame | None
    cycles: pd.DataFrame
    summary: dict[str, Any]
    settings: SimulationSettings
    system: Any = None
    timeseries_file: Path | None = None
    preview_frame: pd.DataFrame | None = None

    @property
    def timeseries(self) -> pd.DataFrame:
        """``time`` and ``<component>.<variable>`` columns; ``attrs["units"]`` holds the
        units. A streamed run reads its file at each access (it is not kept in memory)."""
        if self.frame is not None:
            return self.frame
        assert self.timeseries_file is not None
        return read_csv(self.timeseries_file)

    @property
    def preview(self) -> pd.DataFrame:
        """The rows the figures draw: the whole time series, or a streamed run's first and
        last cycles."""
        return self.preview_frame if self.frame is None and self.preview_frame is not None \
            else self.timeseries


# ------------------------------------------------------------------------------------- run
def _grid_multiple(value: float, step: float, what: str, step_what: str = "base step") -> int:
    n = steps_in(value, step)
    if n is None or n < 1:
        raise SettingsError(f"{what} {value:g} s is not a multiple of the {step_what} "
                            f"{step:g} s")
    return int(n)


def check_settings(settings: SimulationSettings) -> None:
    """Refuse bad cycles, steps, algorithm or recording grid (:class:`SettingsError`)."""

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


def _checked_as(controller: str, fmu: Path) -> str | None:
    """Whose table checks ``controller.*`` before a run: a named controller's, our MPC FMU's
    (recognised by its model identifier), else none (a foreign FMU checks its own)."""
    if controller in CONTROLLER_NAMES:
        return controller
    try:
        identifier = read_interface(fmu).model_identifier
    except (OSError, ValueError):   # not readable: resolve/wiring report that
        return None
    return MPC_SPEC.name if identifier == MPC_MODEL_IDENTIFIER else None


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

    check_settings(settings)
    fmu = resolve_controller(settings.controller, fmu_dir)
    validate_parameters(settings.parameters, _checked_as(settings.controller, fmu))
    gait = make_params(GAIT, settings.parameters.get("gait"))
    _grid_multiple(gait.cycle_period, settings.record_interval, "gait.cycle_period",
                   "record interval")  # every cycle starts and ends on a recorded sample
    t_end = settings.cycles * gait.cycle_period
    period, period_source = sample_period_of(settings, fmu)
    multiple = _grid_multiple(period, settings.base_step, "the controller's sample period")
    _grid_multiple(t_end, settings.base_step,
                   f"the end time {settings.cycles} x cycle_period =")
    system = orthosis_system(fmu_dir, fmu, settings.parameters)
    if settings.parameter_set is not None:  # the .ssd says which set its bindings came from
        system.annotations.append(system_annotation(settings.parameter_set))
    return PreparedRun(system, fmu, gait, t_end, period, period_source, multiple)


def run_simulation(settings: SimulationSettings, fmu_dir: Path | str,
                   progress: Callable[[float], None] | None = None, *,
                   stream_to: Path | str | None = None) -> SimulationRun:
    """Co-simulate ``settings.cycles`` gait cycles of the orthosis and score them.

    Parameters
    ----------
    settings
        Controller, cycles, steps, algorithm and parameter overrides.
    fmu_dir
        Folder with the plant, gait and controller FMUs (see :func:`ensure_fmus`).
    progress
        Called with the simulated time [s] after every recorded sample.
    stream_to
        A folder: the time series is written there (``timeseries.csv`` and its units) while
        the run goes on, and the cycles are scored as they complete, so memory stays bounded
        however many cycles run. None keeps the time series in memory.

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

    run = prepare_run(settings, fmu_dir)
    started = _time.perf_counter()
    with Master(run.system, settings.base_step,
                multiples={"controller": run.controller_multiple},
                algorithm=settings.algorithm, record_interval=settings.record_interval) as master:
        if stream_to is None:
            df = master.run(run.t_end, progress=progress)
            cycles = cycle_metrics(df, run.gait, settings.w1, settings.w2)
            streamed = preview = None
        else:
            streamed = Path(stream_to) / TIMESERIES_CSV
            scorer = CycleScorer(run.gait, settings.w1, settings.w2)
            with CsvWriter(streamed, master.units()) as writer:
                def sink(chunk: pd.DataFrame) -> None:
                    writer.append(chunk)
                    scorer.feed(chunk)

                master.run(run.t_end, progress=progress, sink=sink)
            df, cycles, preview = None, scorer.finish(), scorer.preview
    wall = _time.perf_counter() - started
    info = summary(cycles, settings, wall_time_s=wall, simulated_time_s=run.t_end,
                   controller_fmu=run.controller_fmu, sample_period=run.sample_period,
                   sample_period_source=run.sample_period_source, fmu_dir=fmu_dir)
    return SimulationRun(df, cycles, info, settings, run.system, streamed, preview)
