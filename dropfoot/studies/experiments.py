"""The experiments of §4.4-4.5 in simulation: triggered gait cycles and the fatigue probe.

``dropfoot experiment --cycles 60`` runs, for each controller (FES only and hybrid by default),
one *session* through the FMU co-simulation, as the participants of the paper did:

1. **pre probe** (§4.5): seated, PAM vented, no ground contact; the foot rests (2 s), then
   one stimulation pulse train of 300 us for 1 s; ``dtheta_pre`` is the change in ankle angle from
   the angle just before the pulse to the peak during it; then the foot rests again;
2. **run** (§4.4): threshold-triggered gait cycles (gait FMU with ``triggered = 1``): a cycle
   starts at swing onset when the falling foot passes ``trigger_angle``, the controller tracks
   the swing, then a pause lets the foot drop; repeated until ``cycles`` cycles have completed,
   followed by the pause after the last one;
3. **post probe**: the same pulse on the muscle as the run left it: ``dtheta_post``.

Carry-over between the phases (the choice, and why)
    The phases are three co-simulations of the same plant FMUs (the probe wires the plant
    alone, :func:`dropfoot.system.plant.plant_system`, with the commands as the master's inputs; the run
    is :func:`dropfoot.system.orthosis.orthosis_system`). Each phase starts from the state the previous
    one ended in, passed through the FMUs' start parameters: ``muscle.fitness_start`` (the
    fatigue state f_it of eq. 1), ``ankle.theta_start``, ``ankle.theta_dot_start`` and
    ``pam_valve.pressure_start``. So the post probe sees the fatigued muscle exactly as the run
    left it, at the end of the pause after the last cycle. The muscle's activation (a state of
    G(s) with no start parameter) is not transferred: every hand-over is placed after at least
    0.5 s without stimulation (the pause, or the probe's rest), in which the critically damped
    G(s) (omega_n = 16.8 rad/s) lets it decay to about 0.1 % of full activation; what is left
    at the run's hand-over is reported (``activation_handover``). This keeps the controller
    FMUs and the gait FMU unchanged; a single co-simulation would need a controller that
    switches to a constant 300 us after the last cycle.

    The probe's rest before the pulse (2 s) lets the foot settle where it hangs, so that pre
    and post start from nearly the same angle (within 0.05 deg after a 3-cycle FES run; after
    1 s it was still 0.3 deg higher, which alone lowers ``dtheta``). The muscle recovers a
    little during it (``d f / d t = (1 - f) / tau_rec``: 4 % of the fatigue ``1 - f`` over 2 s
    at the defaults), as a participant's does between the last cycle and the probe.

Run length
    The master cannot stop on an event, so the run's end time is estimated:
    ``N (cycle_period - t_swing + pause + drop)`` plus the drop to the first trigger and a
    margin, where ``drop`` is the time the unassisted foot takes to fall from the end-of-swing
    reference angle to the trigger angle beyond the pause (monolithic reference, vented PAM).
    If the run ends before ``N`` cycles and the last pause are complete, it is repeated longer
    (at most :data:`MAX_ATTEMPTS` times). The table is then cut at the hand-over: the end of
    the pause after cycle ``N``; later cycles are discarded. A foot whose resting angle is
    above the trigger angle can never trigger a cycle: refused before anything runs.

Metrics per triggered cycle (:func:`triggered_cycle_metrics`)
    Eq. (23) over the cycle's swing samples (``t_swing <= cycle_time < cycle_period`` from the
    trigger on, ``theta_base`` the angle at swing onset), as
    :func:`dropfoot.sim.metrics.cycle_metrics` does for periodic cycles. That function cannot be
    used as it is: in triggered mode a cycle's end row is the next trigger, after the pause,
    which would extend its swing integral over the pause. Here the swing is closed by the row
    at which ``cycle_time`` reaches ``cycle_period``.

What to expect
    A triggered cycle is the swing only: it starts at ``cycle_time = t_swing``. Valve timings
    made for periodic cycles from heel strike (Table 3 hybrid: inflate on [0.06, 0.69) s) then
    inflate the PAM only on [t_swing, t_pr) = [0.66, 0.69) s, one or two 25 ms samples
    depending on where the trigger falls: the hybrid's PAM barely acts in this experiment.
    And the 300 us probe saturates recruitment and drives the foot into the steep end of the
    passive moment (``exp(a2 + b2 theta)``, 0.08 per degree), so ``dtheta`` falls only about
    ``12.5 deg x ln(f_post / f_pre)``: a few degrees unless the fitness falls a lot.
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from dropfoot.errors import ExperimentError
from dropfoot.io.plots import new_figure
from dropfoot.model.timegrid import steps_in
from dropfoot.sim.metrics import tracking_accuracy

__all__ = [
    "EXPERIMENT_CONTROLLERS",
    "MAX_ATTEMPTS",
    "ExperimentError",
    "ProbeSettings",
    "PlantState",
    "ProbeResult",
    "TriggeredRun",
    "ExperimentSettings",
    "ControllerSession",
    "rest_state",
    "run_probe",
    "drop_time",
    "estimate_run_time",
    "triggered_cycle_metrics",
    "run_triggered",
    "run_session",
    "experiment_table",
    "probe_table",
    "cycles_table",
    "accuracy_figure",
    "probe_figure",
    "write_experiment",
]

EXPERIMENT_CONTROLLERS = ("fes", "hybrid", "pam", "none")
"""Controllers an experiment can run (the paper's §4.4 used FES only and hybrid)."""
MAX_ATTEMPTS = 3
"""Runs tried before giving up when the estimated run was too short for the cycles asked."""


# --------------------------------------------------------------------------------------------
# The state handed from one phase to the next
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlantState:
    """Plant state at a hand-over between phases.

    Attributes
    ----------
    fitness
        Muscle fitness f_it of eq. (1) [1].
    theta, theta_dot
        Ankle angle [rad] and velocity [rad/s].
    pressure
        PAM gauge pressure [Pa].
    activation
        Muscle activation [1]: not transferable (no start parameter), recorded to show that it
        has decayed at the hand-over.
    """

    fitness: float
    theta: float
    theta_dot: float = 0.0
    pressure: float = 0.0
    activation: float = 0.0

    def overrides(self) -> dict[str, dict[str, float]]:
        """The FMU start parameters that resume this state, clipped to their allowed ranges
        (round-off can put a pressure a few mPa below 0)."""
        from dropfoot.model.parameters import PAM_VALVE, make_params

        supply = make_params(PAM_VALVE).p_supply
        return {"muscle": {"fitness_start": min(max(self.fitness, 0.0), 1.0)},
                "ankle": {"theta_start": self.theta,
                          "theta_dot_start": min(max(self.theta_dot, -50.0), 50.0)},
                "pam_valve": {"pressure_start": min(max(self.pressure, 0.0), supply)}}

    @classmethod
    def from_row(cls, row: Mapping[str, float]) -> "PlantState":
        """The state in one recorded row of the master's table."""
        return cls(float(row["muscle.fitness"]), float(row["ankle.theta"]),
                   float(row["ankle.theta_dot"]), float(row["pam_valve.pressure"]),
                   float(row["muscle.activation"]))


def _merge(*layers: Mapping[str, Mapping[str, float]] | None) -> dict[str, dict[str, float]]:
    merged: dict[str, dict[str, float]] = {}
    for layer in layers:
        for component, values in (layer or {}).items():
            merged.setdefault(component, {}).update(values)
    return merged


def _plant_namespaces(plant: Mapping[str, Mapping[str, float]] | None):
    from dropfoot.sim.reference import plant_params

    return plant_params({k: v for k, v in (plant or {}).items()
                         if k in ("muscle", "pam_valve", "ankle")})


def rest_state(plant: Mapping[str, Mapping[str, float]] | None = None) -> PlantState:
    """A rested muscle (``fitness_start`` of the plant, 1 by default) and the foot hanging at its
    static equilibrium with the PAM vented (passive moment + gravity + PAM at 0 kPa)."""
    from dropfoot.model.statics import pam_static_torque, static_equilibrium

    p = _plant_namespaces(plant)
    theta = static_equilibrium(p["ankle"],
                               lambda th: pam_static_torque(th, 0.0, p["pam_valve"]))
    return PlantState(p["muscle"].fitness_start, theta)


# --------------------------------------------------------------------------------------------
# The probe of §4.5
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ProbeSettings:
    """The fatigue probe: ``rest_before`` s at rest, ``pulse_width`` us for ``duration`` s,
    then ``rest_after`` s at rest; PAM vented, no ground contact (§4.5)."""

    pulse_width: float = 300.0
    duration: float = 1.0
    rest_before: float = 2.0
    rest_after: float = 1.0


@dataclass
class ProbeResult:
    """One probe.

    Attributes
    ----------
    dtheta_deg
        Peak angle during the pulse minus the angle just before it [deg].
    theta_before_deg, theta_peak_deg
        Those two angles [deg].
    fitness_at_pulse
        Muscle fitness when the pulse starts.
    start, end
        State the probe started from and ended in.
    timeseries
        The master's table (time from 0 at the probe's start).
    t_on, t_off
        Pulse start and end [s].
    """

    dtheta_deg: float
    theta_before_deg: float
    theta_peak_deg: float
    fitness_at_pulse: float
    start: PlantState
    end: PlantState
    timeseries: pd.DataFrame
    t_on: float
    t_off: float


def _on_grid(value: float, step: float, what: str) -> int:
    n = steps_in(value, step)
    if n is None or n < 0:
        raise ExperimentError(f"{what} = {value:g} s is not a multiple of the base step "
                              f"{step:g} s")
    return int(n)


def run_probe(fmu_dir: Path | str, start: PlantState, *,
              plant: Mapping[str, Mapping[str, float]] | None = None,
              probe: ProbeSettings = ProbeSettings(), base_step: float = 1e-3,
              progress: Callable[[float], None] | None = None) -> ProbeResult:
    """Co-simulate the probe on the plant FMUs from ``start``.

    Parameters
    ----------
    fmu_dir
        Folder with ``muscle.fmu``, ``pam_valve.fmu``, ``ankle.fmu``.
    start
        State to start from (e.g. :func:`rest_state`, or the end of a run).
    plant
        The patient's plant parameter overrides (start parameters are set from ``start``).
    probe
        Pulse and rests.
    base_step
        Macro step [s]; the rests and the pulse must be multiples of it.
    progress
        Called with the simulated time after every recorded row.
    """
    from cosim.master import Master
    from dropfoot.system.plant import plant_system

    n_on = _on_grid(probe.rest_before, base_step, "the probe's rest before the pulse")
    n_off = n_on + _on_grid(probe.duration, base_step, "the probe's duration")
    if n_off == n_on:
        raise ExperimentError("the probe's duration must be positive")
    n_end = n_off + _on_grid(probe.rest_after, base_step, "the probe's rest after the pulse")
    t_on, t_off, t_end = n_on * base_step, n_off * base_step, n_end * base_step
    width = float(probe.pulse_width)

    def pulse(t: float) -> float:  # evaluated at the start of each step, held over it
        k = round(t / base_step)
        return width if n_on <= k < n_off else 0.0

    system = plant_system(fmu_dir, _merge(plant, start.overrides()), name="probe")
    inputs = {"muscle.pulse_width": pulse, "pam_valve.valve_inflate": 0.0,
              "pam_valve.valve_exhaust": 1.0, "ankle.torque_ext": 0.0}
    with Master(system, base_step, inputs=inputs) as master:
        df = master.run(t_end, progress=progress)
    step = np.rint(df["time"].to_numpy() / base_step).astype(int)
    theta = df["ankle.theta"].to_numpy()
    before = int(np.flatnonzero(step == n_on)[0])
    during = (step > n_on) & (step <= n_off)
    peak = float(theta[during].max())
    return ProbeResult(math.degrees(peak - theta[before]), math.degrees(theta[before]),
                       math.degrees(peak), float(df["muscle.fitness"].iloc[before]), start,
                       PlantState.from_row(df.iloc[-1]), df, t_on, t_off)


# --------------------------------------------------------------------------------------------
# Triggered cycles
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExperimentSettings:
    """One controller's session.

    Attributes
    ----------
    controller
        ``fes``, ``hybrid``, ``pam`` or ``none`` (the FMU ``controller_<name>.fmu``).
    cycles
        Triggered cycles to complete.
    controller_params
        The controller's own parameters (Table 3 by default); not ``cycle_period``/``t_swing``.
    plant
        ``{"muscle"|"pam_valve"|"ankle": {parameter: value}}`` (a patient); the start
        parameters are set by the hand-overs.
    gait
        Gait parameters; ``triggered`` is always 1.
    base_step
        Macro step [s]; the controller steps every ``sample_period``.
    probe
        The §4.5 probe.
    """

    controller: str
    cycles: int = 60
    controller_params: Mapping[str, float] = field(default_factory=dict)
    plant: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    gait: Mapping[str, float] = field(default_factory=dict)
    base_step: float = 1e-3
    probe: ProbeSettings = ProbeSettings()

    def gait_parameters(self) -> dict[str, float]:
        """The gait overrides with ``triggered = 1``."""
        return {**dict(self.gait), "triggered": 1.0}


def _gait_params(settings: ExperimentSettings):
    from dropfoot.model.parameters import GAIT, make_params

    return make_params(GAIT, settings.gait_parameters())


def drop_time(theta_from: float, theta_to: float,
              plant: Mapping[str, Mapping[str, float]] | None = None,
              horizon: float = 8.0) -> float:
    """Time [s] the unassisted foot (no FES, PAM vented, no ground) takes to fall from
    ``theta_from`` (at rest) to ``theta_to`` [rad], on the monolithic reference at a 10 ms
    resolution (an estimate); 0 when it is already there, ``inf`` when it does not get there
    within ``horizon`` s."""
    from dropfoot.sim.reference import PlantControl, simulate_plant

    if theta_from <= theta_to:
        return 0.0
    p = _plant_namespaces(_merge(plant, {"ankle": {"theta_start": theta_from,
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
    from dropfoot.model.gait import reference_angle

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


_EDGE = 1e-9
"""Round-off tolerance on cycle_time at swing onset [s]."""


def triggered_cycle_metrics(df: pd.DataFrame, gait_params: Any,
                            cycles: int | None = None) -> pd.DataFrame:
    """Per-cycle metrics of a triggered run (see the module docstring).

    Parameters
    ----------
    df
        Master table of the run (``gait.*``, ``ankle.theta``, ``muscle.fitness``,
        ``pam_valve.pressure``, ``controller.pulse_width``), recorded at every base step.
    gait_params
        Gait parameters (``cycle_period``).
    cycles
        Keep at most this many completed cycles.

    Returns
    -------
    pandas.DataFrame
        One row per completed cycle: ``cycle``, ``t_start`` (trigger), ``t_swing_end``,
        ``t_next`` (next trigger or the table's end), ``theta_onset_deg``, ``accuracy`` (eq. 23,
        %), ``J_tracking`` (integral over the swing of the error squared, deg² s),
        ``fatigue`` (``1 - fitness`` at ``t_next``), ``peak_pulse_width_us``,
        ``peak_pressure_kPa``, ``violations`` (eq. 18). A cycle without the row at which its
        swing ends is not completed.
    """
    from dropfoot.sim.metrics import count_violations, reference_column

    T = gait_params.cycle_period
    t = df["time"].to_numpy()
    index = df["gait.cycle_index"].to_numpy()
    ct = df["gait.cycle_time"].to_numpy()
    # The gait FMU's in_swing can miss the trigger instant itself: there cycle_time is
    # t - (t - t_swing), which round-off may put just below t_swing. A cycle is running from
    # t_swing (within round-off) to cycle_period; between cycles cycle_time rests at T.
    swing = (ct >= gait_params.t_swing - _EDGE) & (ct < T) & (index >= 0)
    theta = df["ankle.theta"].to_numpy()
    ref = df[reference_column(df)].to_numpy()
    fitness = df["muscle.fitness"].to_numpy()
    pressure = df["pam_valve.pressure"].to_numpy()
    pulse = df["controller.pulse_width"].to_numpy()
    rows = []
    for c in range(int(max(index.max(), -1)) + 1):
        own = np.flatnonzero(index == c)
        run = own[swing[own]]
        if run.size == 0:
            break
        ended = own[(own > run[-1]) & (ct[own] >= T)]
        if ended.size == 0:
            break
        closed = np.append(run, ended[0])
        last = own[-1]
        nxt = last + 1 if last + 1 < len(t) else last
        error_deg = np.degrees(ref[closed] - theta[closed])
        rows.append({
            "cycle": c,
            "t_start": float(t[run[0]]),
            "t_swing_end": float(t[ended[0]]),
            "t_next": float(t[nxt]),
            "theta_onset_deg": math.degrees(theta[run[0]]),
            "accuracy": tracking_accuracy(theta[run], ref[run], float(theta[run[0]])),
            "J_tracking": float(np.trapezoid(error_deg ** 2, t[closed])),
            "fatigue": float(1.0 - fitness[nxt]),
            "peak_pulse_width_us": float(np.max(pulse[own])),
            "peak_pressure_kPa": float(np.max(pressure[own]) / 1e3),
            "violations": count_violations(pulse[own], pressure[own]),
        })
        if cycles is not None and len(rows) >= cycles:
            break
    return pd.DataFrame(rows, columns=["cycle", "t_start", "t_swing_end", "t_next",
                                       "theta_onset_deg", "accuracy", "J_tracking", "fatigue",
                                       "peak_pulse_width_us", "peak_pressure_kPa",
                                       "violations"])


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


def _controller_fmu(fmu_dir: Path | str, controller: str) -> Path:
    path = Path(fmu_dir) / f"controller_{controller}.fmu"
    if not path.is_file():
        raise ExperimentError(f"controller FMU '{path}' does not exist")
    return path


def run_triggered(fmu_dir: Path | str, settings: ExperimentSettings, start: PlantState,
                  progress: Callable[[float], None] | None = None) -> TriggeredRun:
    """Co-simulate ``settings.cycles`` threshold-triggered cycles from ``start``.

    Raises
    ------
    ExperimentError
        No trigger possible, or fewer cycles than asked after :data:`MAX_ATTEMPTS` runs.
    """
    from cosim.master import Master
    from dropfoot.control.laws import CONTROLLER_LAWS
    from dropfoot.model.parameters import make_params
    from dropfoot.system.orthosis import controller_multiple, orthosis_system

    g = _gait_params(settings)
    law = CONTROLLER_LAWS[settings.controller]
    own = make_params(law.parameters, {**dict(settings.controller_params),
                                       "cycle_period": g.cycle_period, "t_swing": g.t_swing})
    try:
        multiple = controller_multiple(own.sample_period, settings.base_step)
    except ValueError as exc:
        raise ExperimentError(str(exc)) from None
    parameters = _merge(settings.plant, start.overrides(), {"gait": settings.gait_parameters()},
                        {"controller": dict(settings.controller_params)})
    system = orthosis_system(fmu_dir, _controller_fmu(fmu_dir, settings.controller), parameters)
    t_end = estimate_run_time(settings, start)
    pause_steps = round(g.pause / settings.base_step)
    for attempt in range(1, MAX_ATTEMPTS + 1):
        with Master(system, settings.base_step, multiples={"controller": multiple}) as master:
            df = master.run(t_end, progress=progress)
        cycles = triggered_cycle_metrics(df, g, settings.cycles)
        if len(cycles) == settings.cycles:
            k_end = int(np.flatnonzero(df["time"].to_numpy()
                                       >= cycles["t_swing_end"].iloc[-1] - 1e-12)[0])
            k_hand = k_end + pause_steps
            if k_hand < len(df):
                df = df.iloc[: k_hand + 1].reset_index(drop=True)
                cycles = triggered_cycle_metrics(df, g, settings.cycles)
                return TriggeredRun(df, cycles, start, PlantState.from_row(df.iloc[-1]),
                                    t_end, attempt)
        if len(cycles) == 0:
            raise ExperimentError(f"no triggered cycle completed in {t_end:.2f} s: the foot "
                                  f"did not fall to the trigger angle "
                                  f"{math.degrees(g.trigger_angle):.2f} deg")
        per_cycle = (cycles["t_swing_end"].iloc[-1] - cycles["t_start"].iloc[0]
                     + g.pause) / len(cycles)
        needed = cycles["t_start"].iloc[0] + settings.cycles * per_cycle + g.pause
        t_end = math.ceil(max(1.25 * needed, t_end * 1.25) / settings.base_step) \
            * settings.base_step
    raise ExperimentError(f"only {len(cycles)} of {settings.cycles} triggered cycles completed "
                          f"in {t_end:.2f} s after {MAX_ATTEMPTS} runs")


# --------------------------------------------------------------------------------------------
# A whole session: pre probe, run, post probe
# --------------------------------------------------------------------------------------------
@dataclass
class ControllerSession:
    """Pre probe, triggered run and post probe of one controller, and the wall time."""

    settings: ExperimentSettings
    pre: ProbeResult
    run: TriggeredRun
    post: ProbeResult
    wall_time_s: float


def run_session(settings: ExperimentSettings, fmu_dir: Path | str,
                progress: Callable[[float], None] | None = None) -> ControllerSession:
    """Pre probe on the rested muscle, the triggered run from where it ended, and the post
    probe from where the run ended (see the module docstring).

    Parameters
    ----------
    settings
        The session.
    fmu_dir
        Folder with the plant, gait and controller FMUs (:func:`dropfoot.fmi.library.ensure_fmus`).
    progress
        Called with the session's simulated time [s] (cumulative over the phases).
    """
    if settings.controller not in EXPERIMENT_CONTROLLERS:
        raise ExperimentError(f"unknown controller '{settings.controller}' "
                              f"(known: {', '.join(EXPERIMENT_CONTROLLERS)})")
    if isinstance(settings.cycles, bool) or not isinstance(settings.cycles, (int, np.integer)) \
            or settings.cycles < 1:
        raise ExperimentError(f"cycles must be a positive whole number, got "
                              f"{settings.cycles!r}")
    started = _time.perf_counter()
    offset = [0.0]

    def shifted(t: float) -> None:
        if progress is not None:
            progress(offset[0] + t)

    pre = run_probe(fmu_dir, rest_state(settings.plant), plant=settings.plant,
                    probe=settings.probe, base_step=settings.base_step, progress=shifted)
    offset[0] += float(pre.timeseries["time"].iloc[-1])
    run = run_triggered(fmu_dir, settings, pre.end, progress=shifted)
    offset[0] += run.simulated
    post = run_probe(fmu_dir, run.end, plant=settings.plant, probe=settings.probe,
                     base_step=settings.base_step, progress=shifted)
    return ControllerSession(settings, pre, run, post, _time.perf_counter() - started)


def _session_task(task: tuple[ExperimentSettings, str]) -> ControllerSession:
    """Executor entry point (top level, picklable): one session."""
    settings, fmu_dir = task
    return run_session(settings, fmu_dir)


# --------------------------------------------------------------------------------------------
# Tables and figures
# --------------------------------------------------------------------------------------------
def experiment_table(sessions: Sequence[ControllerSession]) -> pd.DataFrame:
    """Table 6 analogue: one row per controller, the tracking accuracy of eq. (23) over the
    swing of the triggered cycles (mean, sd, first, last, min, max), the fatigue at the end of
    the run and its fixed point under the last cycle's stimulation
    (:func:`dropfoot.model.fatigue.fatigue_fixed_point`), peaks, and the parameters used
    (``controller.<name>``)."""
    from dropfoot.model.fatigue import fatigue_fixed_point

    rows = []
    for s in sessions:
        c = s.run.cycles
        ts = s.run.timeseries
        t_all = ts["time"].to_numpy()
        last = (t_all >= c["t_start"].iloc[-1] - 1e-12) & (t_all <= c["t_next"].iloc[-1] + 1e-12)
        # The master records each command with the step it starts: interval i has row i's.
        fixed = fatigue_fixed_point(np.diff(t_all[last]),
                                    ts["controller.pulse_width"].to_numpy()[last][:-1],
                                    (s.settings.plant or {}).get("muscle"))
        acc = c["accuracy"].to_numpy(float)
        rows.append({
            "controller": s.settings.controller,
            "cycles": len(c),
            "accuracy_mean": float(np.mean(acc)),
            "accuracy_sd": float(np.std(acc, ddof=1)) if len(acc) > 1 else math.nan,
            "accuracy_first": float(acc[0]),
            "accuracy_last": float(acc[-1]),
            "accuracy_min": float(np.min(acc)),
            "accuracy_max": float(np.max(acc)),
            "J_tracking_mean": float(c["J_tracking"].mean()),
            "fatigue_final": float(c["fatigue"].iloc[-1]),
            "fatigue_fixed_point": fixed,
            "peak_pulse_width_us": float(c["peak_pulse_width_us"].max()),
            "peak_pressure_kPa": float(c["peak_pressure_kPa"].max()),
            "violations": int(c["violations"].sum()),
            "run_duration_s": float(s.run.timeseries["time"].iloc[-1]),
            "wall_time_s": s.wall_time_s,
            **{f"controller.{k}": v for k, v in sorted(s.settings.controller_params.items())},
        })
    return pd.DataFrame(rows)


def probe_table(sessions: Sequence[ControllerSession]) -> pd.DataFrame:
    """Table 7 analogue: one row per controller, ``dtheta_pre_deg`` and ``dtheta_post_deg``
    (§4.5), the angle before each pulse, the fitness at each pulse and the activation left at
    the run's hand-over to the post probe."""
    rows = []
    for s in sessions:
        rows.append({
            "controller": s.settings.controller,
            "dtheta_pre_deg": s.pre.dtheta_deg,
            "dtheta_post_deg": s.post.dtheta_deg,
            "theta_before_pre_deg": s.pre.theta_before_deg,
            "theta_before_post_deg": s.post.theta_before_deg,
            "fitness_pre": s.pre.fitness_at_pulse,
            "fitness_post": s.post.fitness_at_pulse,
            "fitness_run_start": s.run.start.fitness,
            "fitness_run_end": s.run.end.fitness,
            "activation_handover": s.run.end.activation,
        })
    return pd.DataFrame(rows)


def cycles_table(sessions: Sequence[ControllerSession]) -> pd.DataFrame:
    """Every triggered cycle of every controller (``controller`` first)."""
    parts = [s.run.cycles.assign(controller=s.settings.controller) for s in sessions]
    table = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    return table[["controller", *[c for c in table.columns if c != "controller"]]]


def accuracy_figure(sessions: Sequence[ControllerSession], path: Path | str) -> Path:
    """Tracking accuracy per triggered cycle, one line per controller (as the paper's Fig. 10)."""
    from matplotlib.ticker import MaxNLocator

    fig, (ax,) = new_figure(1, (7.0, 4.2))
    for s in sessions:
        c = s.run.cycles
        ax.plot(c["cycle"] + 1, c["accuracy"], "o-", ms=3, lw=1.2,
                label=f"{s.settings.controller} (mean {c['accuracy'].mean():.1f} %)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("triggered gait cycle")
    ax.set_ylabel("tracking accuracy (eq. 23) [%]")
    ax.set_title("Triggered cycles (§4.4 in simulation): accuracy per cycle")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


def probe_figure(sessions: Sequence[ControllerSession], path: Path | str) -> Path:
    """Ankle angle during the pre and post probes of each controller (§4.5)."""
    fig, axes = new_figure(len(sessions), (7.0, 2.8 * max(1, len(sessions))))
    for ax, s in zip(axes, sessions):
        for label, probe in (("pre", s.pre), ("post", s.post)):
            ts = probe.timeseries
            ax.plot(ts["time"] - probe.t_on, np.degrees(ts["ankle.theta"]), lw=1.3,
                    label=f"{label}: dtheta {probe.dtheta_deg:.2f} deg "
                          f"(fitness {probe.fitness_at_pulse:.3f})")
        ax.axvspan(0.0, s.pre.t_off - s.pre.t_on, color="0.9", zorder=0,
                   label=f"{s.settings.probe.pulse_width:g} us pulse")
        ax.set_title(f"Probe before and after the run: {s.settings.controller}")
        ax.set_ylabel("ankle angle [deg]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time from the pulse onset [s]")
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


EXPERIMENT_CSV = "experiment.csv"
CYCLES_CSV = "experiment_cycles.csv"
PROBE_CSV = "probe.csv"
ACCURACY_PNG = "experiment_accuracy.png"
PROBE_PNG = "probe.png"


def write_experiment(sessions: Sequence[ControllerSession], out_dir: Path | str) -> list[Path]:
    """Write ``experiment.csv`` (Table 6 analogue), ``experiment_cycles.csv``, ``probe.csv``
    (Table 7 analogue), ``experiment_accuracy.png`` and ``probe.png`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, table in ((EXPERIMENT_CSV, experiment_table(sessions)),
                        (CYCLES_CSV, cycles_table(sessions)),
                        (PROBE_CSV, probe_table(sessions))):
        table.to_csv(out / name, index=False)
        paths.append(out / name)
    paths.append(accuracy_figure(sessions, out / ACCURACY_PNG))
    paths.append(probe_figure(sessions, out / PROBE_PNG))
    return paths
