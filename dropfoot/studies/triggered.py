"""Triggered gait cycles (§4.4): the settings, the run (compiled closed loop or FMUs), and the
metrics of cycles that start at the trigger (see :mod:`dropfoot.studies.experiments` for the
whole protocol)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

from cosim.master import Master
from dropfoot.control.laws import CONTROLLER_LAWS
from dropfoot.errors import ExperimentError
from dropfoot.fmi.library import resolve_controller
from dropfoot.model.gait import reference_angle
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim.compiled_triggered import TRIGGERED_ENGINES, run_compiled_triggered
from dropfoot.sim.reference import PlantControl, simulate_plant
from dropfoot.sim.triggered_metrics import triggered_cycle_metrics
from dropfoot.studies.probe import (
    PlantState,
    ProbeSettings,
    merge_overrides,
    plant_namespaces,
    rest_state,
)
from dropfoot.system.orthosis import controller_multiple, orthosis_system
from dropfoot.system.parameter_files import ParamsSpec
from dropfoot.system.scenario import Scenario

__all__ = ["MAX_ATTEMPTS", "RUN_ENGINES", "ExperimentSettings", "TriggeredRun", "drop_time",
           "estimate_run_time", "triggered_cycle_metrics", "run_triggered"]

MAX_ATTEMPTS = 3
"""Runs tried before giving up when the estimated run was too short for the cycles asked."""
_GROWTH = 1.25
"""Each further co-simulation attempt runs this much longer."""

RUN_ENGINES = (*TRIGGERED_ENGINES, "cosim")
"""Where the triggered run goes: the compiled closed loop (default), its scipy reference, or the
FMU co-simulation (:func:`run_triggered`)."""


@dataclass(frozen=True)
class ExperimentSettings:
    """One controller's session: a scenario walked in triggered cycles, with its probes.

    Attributes
    ----------
    scenario
        The controller (``fes``, ``hybrid``, ``pam`` or ``none``: the FMU
        ``controller_<name>.fmu``), the patient (plant overrides; the start parameters are set
        by the hand-overs), the gait timing and the number of triggered cycles to complete.
        Validated once, as every run's; the experiment sets ``gait.triggered = 1`` itself.
    base_step
        Macro step [s]; the controller steps every ``sample_period``. The compiled engine
        checks the trigger at every one, as the gait FMU does.
    probe
        The §4.5 probe.
    engine
        Where the triggered run goes, one of :data:`RUN_ENGINES`: ``compiled`` (the closed loop
        generated from the equations, :mod:`dropfoot.sim.compiled_triggered`), ``reference``
        (the same driver on scipy) or ``cosim`` (the FMUs). The probes run on the plant FMUs.

    Raises
    ------
    ExperimentError
        An unknown engine, IMU noise on an engine without it, or a base step that does not
        divide the controller's sample period.
    """

    scenario: Scenario
    base_step: float = 1e-3
    probe: ProbeSettings = ProbeSettings()
    engine: str = "compiled"

    def __post_init__(self) -> None:
        if self.engine not in RUN_ENGINES:
            raise ExperimentError(f"unknown engine '{self.engine}' (known: "
                                  f"{', '.join(RUN_ENGINES)})")
        own = self.scenario.controller_parameters  # None for a controller not ours
        try:  # checked here, before any probe runs
            if own is not None:
                controller_multiple(own.sample_period, self.base_step)
        except ValueError as exc:
            raise ExperimentError(str(exc)) from None
        if self.engine != "cosim" and self.scenario.gait.noise_amplitude > 0.0:
            raise ExperimentError(f"gait.noise_amplitude = {self.scenario.gait.noise_amplitude:g} "
                                  f"rad: the {self.engine} engine runs without IMU noise; use "
                                  f"the engine 'cosim'")

    @classmethod
    def of(cls, controller: str, cycles: int = 60,
           controller_params: Mapping[str, float] | None = None,
           plant: Mapping[str, Mapping[str, float]] | None = None,
           gait: Mapping[str, float] | None = None, base_step: float = 1e-3,
           probe: ProbeSettings | None = None, engine: str = "compiled",
           params: ParamsSpec = "physiological") -> "ExperimentSettings":
        """The session of ``controller`` with these overrides on the parameter set ``params``
        (see :class:`Scenario`)."""
        overrides = {**{c: dict(v) for c, v in (plant or {}).items()},
                     "controller": dict(controller_params or {}), "gait": dict(gait or {})}
        return cls(Scenario(controller, overrides, cycles, params), base_step,
                   probe or ProbeSettings(), engine)

    @property
    def controller(self) -> str:
        return self.scenario.controller

    @property
    def cycles(self) -> int:
        return self.scenario.cycles

    @property
    def controller_params(self) -> dict[str, float]:
        """The controller's own parameters (Table 3 where not overridden)."""
        return self.scenario.component("controller")

    @property
    def plant(self) -> dict[str, dict[str, float]]:
        return self.scenario.plant()

    @property
    def gait(self) -> dict[str, float]:
        return self.scenario.component("gait")

    def gait_parameters(self) -> dict[str, float]:
        """The gait overrides with ``triggered = 1``."""
        return {**dict(self.gait), "triggered": 1.0}


def _gait_params(settings: ExperimentSettings):

    return make_params(GAIT, settings.gait_parameters())


def drop_time(theta_from: float, theta_to: float,
              plant: Mapping[str, Mapping[str, float]] | None = None,
              horizon: float = 8.0) -> float:
    """Time [s] the unassisted foot (no FES, PAM vented, no ground) takes to fall from
    ``theta_from`` (at rest) to ``theta_to`` [rad], on the monolithic reference at a 10 ms
    resolution (an estimate); 0 when it is already there, ``inf`` when it does not get there
    within ``horizon`` s."""

    if theta_from <= theta_to:
        return 0.0
    p = plant_namespaces(merge_overrides(plant, {"ankle": {"theta_start": theta_from,
                                                   "theta_dot_start": 0.0},
                                         "pam_valve": {"pressure_start": 0.0}}))
    span = 0.5
    while True:  # a short look first: the foot usually falls within a few tenths of a second
        span = min(span, horizon)
        result = simulate_plant(span, lambda t, s: PlantControl(0.0, 0.0, 1.0), params=p,
                                output_interval=1e-2, rtol=1e-6, atol=1e-8)
        below = np.flatnonzero(result["ankle.theta"] <= theta_to)
        if below.size:
            return float(result.time[below[0]])
        if span >= horizon:
            return math.inf
        span *= 4.0


def estimate_run_time(settings: ExperimentSettings, start: PlantState) -> float:
    """Estimated time [s] for ``settings.cycles`` triggered cycles and the pause after the last
    (see the module docstring), with a 5 % + 0.2 s margin, on the recording grid.

    Raises
    ------
    ExperimentError
        When the foot at rest hangs above the trigger angle: no cycle would ever start.
    """

    g = _gait_params(settings)
    rest = rest_state(settings.plant)
    if rest.theta > g.trigger_angle:
        raise ExperimentError(
            f"the unassisted foot rests at {math.degrees(rest.theta):.2f} deg, above the "
            f"trigger angle {math.degrees(g.trigger_angle):.2f} deg (gait.trigger_angle): no "
            f"triggered cycle would ever start")
    fall = drop_time(reference_angle(g.cycle_period, g.cycle_period), g.trigger_angle,
                     settings.plant)
    first = drop_time(start.theta, g.trigger_angle, settings.plant)
    if not (math.isfinite(fall) and math.isfinite(first)):
        raise ExperimentError("the unassisted foot does not fall to the trigger angle within "
                              "5 s: no triggered cycle would start")
    per_cycle = (g.cycle_period - g.t_swing) + g.pause + max(0.0, fall - g.pause)
    estimate = first + settings.cycles * per_cycle
    estimate = 1.05 * estimate + 0.2
    n = math.ceil(estimate / settings.base_step - 1e-9)
    return n * settings.base_step


@dataclass
class TriggeredRun:
    """The run of one session, cut at the hand-over.

    Attributes
    ----------
    timeseries
        The master's table up to the hand-over, the end of the pause after cycle ``N``. Its
        last row may already show cycle ``N + 1`` triggered (``cycle_index == N``): when the
        foot hangs below the trigger angle, the next cycle starts the instant the pause ends;
        nothing of it has acted on the plant at that instant.
    cycles
        :func:`triggered_cycle_metrics` of the ``N`` cycles.
    start, end
        State the run started from and the state handed to the post probe.
    simulated
        End time of the (last) run [s]; ``attempts`` runs were needed.
    """

    timeseries: pd.DataFrame
    cycles: pd.DataFrame
    start: PlantState
    end: PlantState
    simulated: float
    attempts: int


def _hand_over(df: pd.DataFrame, g: Any, settings: ExperimentSettings
               ) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """The table cut at the hand-over (the end of the pause after cycle ``N``) and its cycles,
    or None when the table does not reach it."""
    cycles = triggered_cycle_metrics(df, g, settings.cycles)
    if len(cycles) < settings.cycles:
        return None
    k_end = int(np.flatnonzero(df["time"].to_numpy()
                               >= cycles["t_swing_end"].iloc[-1] - 1e-12)[0])
    k_hand = k_end + round(g.pause / settings.base_step)
    if k_hand >= len(df):
        return None
    df = df.iloc[: k_hand + 1].reset_index(drop=True)
    return df, triggered_cycle_metrics(df, g, settings.cycles)


def _too_few(cycles: int, settings: ExperimentSettings, g: Any, t_end: float,
             attempts: int) -> ExperimentError:
    if cycles == 0:
        return ExperimentError(f"no triggered cycle completed in {t_end:.2f} s: the foot did not "
                               f"fall to the trigger angle {math.degrees(g.trigger_angle):.2f} "
                               f"deg")
    return ExperimentError(f"only {cycles} of {settings.cycles} triggered cycles completed in "
                           f"{t_end:.2f} s after {attempts} run(s)")


def run_triggered(fmu_dir: Path | str | None, settings: ExperimentSettings, start: PlantState,
                  progress: Callable[[float], None] | None = None) -> TriggeredRun:
    """Simulate ``settings.cycles`` threshold-triggered cycles from ``start`` on
    ``settings.engine``, up to the hand-over.

    Parameters
    ----------
    fmu_dir
        Folder with the FMUs (the ``cosim`` engine only).
    settings, start
        The session and the plant state the run starts from.
    progress
        Called with the simulated time.

    Raises
    ------
    ExperimentError
        No trigger possible, or fewer cycles than asked (after :data:`MAX_ATTEMPTS`
        co-simulations, or within as long on the other engines).
    """

    g = _gait_params(settings)
    t_end = estimate_run_time(settings, start)  # refuses a foot that could never trigger
    if settings.engine == "cosim":
        if fmu_dir is None:
            raise ValueError("the cosim engine needs the folder of the FMUs (fmu_dir)")
        return _run_cosim(fmu_dir, settings, start, g, t_end, progress)
    return _run_monolithic(settings, start, g, t_end, progress)


def _run_monolithic(settings: ExperimentSettings, start: PlantState, g: Any, t_end: float,
                    progress: Callable[[float], None] | None) -> TriggeredRun:
    """The run on the compiled loop or its reference: it stops on the gait's events, given up
    at the longest run the co-simulation's attempts would reach."""
    t_max = t_end * _GROWTH ** MAX_ATTEMPTS
    scenario = settings.scenario.with_parameters(**start.overrides())
    df = run_compiled_triggered(scenario, base_step=settings.base_step, t_max=t_max,
                                engine=settings.engine, progress=progress)
    simulated = float(df["time"].iloc[-1])
    done = _hand_over(df, g, settings)
    if done is None:
        raise _too_few(len(triggered_cycle_metrics(df, g, settings.cycles)), settings, g,
                       simulated, 1)
    return TriggeredRun(done[0], done[1], start, PlantState.from_row(done[0].iloc[-1]),
                        simulated, 1)


def _run_cosim(fmu_dir: Path | str, settings: ExperimentSettings, start: PlantState, g: Any,
               t_end: float, progress: Callable[[float], None] | None) -> TriggeredRun:
    """The run on the FMUs: the master cannot stop on an event, so the run is estimated and
    repeated longer when it was too short."""
    law = CONTROLLER_LAWS[settings.controller]
    own = make_params(law.parameters, {**dict(settings.controller_params),
                                       "cycle_period": g.cycle_period, "t_swing": g.t_swing})
    multiple = controller_multiple(own.sample_period, settings.base_step)  # checked by settings
    parameters = merge_overrides(settings.plant, start.overrides(),
                                 {"gait": settings.gait_parameters()},
                                 {"controller": dict(settings.controller_params)})
    system = orthosis_system(fmu_dir, resolve_controller(settings.controller, fmu_dir), parameters)
    for attempt in range(1, MAX_ATTEMPTS + 1):
        with Master(system, settings.base_step, multiples={"controller": multiple}) as master:
            df = master.run(t_end, progress=progress)
        done = _hand_over(df, g, settings)
        if done is not None:
            return TriggeredRun(done[0], done[1], start, PlantState.from_row(done[0].iloc[-1]),
                                t_end, attempt)
        cycles = triggered_cycle_metrics(df, g, settings.cycles)
        if len(cycles) == 0:
            raise _too_few(0, settings, g, t_end, attempt)
        per_cycle = (cycles["t_swing_end"].iloc[-1] - cycles["t_start"].iloc[0]
                     + g.pause) / len(cycles)
        needed = cycles["t_start"].iloc[0] + settings.cycles * per_cycle + g.pause
        t_end = math.ceil(max(_GROWTH * needed, t_end * _GROWTH) / settings.base_step) \
            * settings.base_step
    raise _too_few(len(cycles), settings, g, t_end, MAX_ATTEMPTS)
