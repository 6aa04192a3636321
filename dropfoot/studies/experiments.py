"""The experiments of §4.4-4.5 in simulation: triggered gait cycles and the fatigue probe.

``dropfoot experiment --cycles 60`` runs, for each controller (FES only and hybrid by default),
one *session*, as the participants of the paper did:

1. **pre probe** (§4.5): seated, PAM vented, no ground contact; the foot rests (2 s, and
   until it has settled), then one stimulation pulse train of 300 us for 1 s; ``dtheta_pre``
   is the change in ankle angle from the angle just before the pulse to the peak during it;
   then the foot rests again;
2. **run** (§4.4): threshold-triggered gait cycles (gait with ``triggered = 1``): a cycle
   starts at swing onset when the falling foot passes ``trigger_angle``, the controller tracks
   the swing, then a pause lets the foot drop; repeated until ``cycles`` cycles have completed,
   followed by the pause after the last one;
3. **post probe**: the same pulse on the muscle as the run left it: ``dtheta_post``.

Engines (``ExperimentSettings.engine``, recorded in ``experiment.csv``)
    The run goes on the compiled closed loop by default
    (:mod:`dropfoot.sim.compiled_triggered`: the generated plant and law, the gait FMU's own
    trigger logic at every macro step), or on the FMU co-simulation (``cosim``), or on the
    compiled engine's scipy reference (``reference``). The compiled run is the closer to the
    ground truth: within 2e-4 deg of the reference over 60 cycles, while the co-simulation at
    the 1 ms macro step carries its first-order coupling error (the same trigger instants,
    mean accuracy within 0.12 points; docs/engines.md, "Triggered cycles"). The probes always
    run on the plant FMUs: they are open loop (a commanded pulse, which the generated loop has
    no input for), 8 s of simulated time per session whatever the number of cycles (a few
    more when the foot needs longer to settle before the post probe's pulse),
    and the hand-over through the FMUs' start parameters is what they exercise.

Carry-over between the phases (the choice, and why)
    The phases are three simulations of the same plant (the probe wires the plant FMUs
    alone, :func:`dropfoot.system.plant.plant_system`, with the commands as the master's
    inputs; the run is :func:`dropfoot.system.orthosis.orthosis_system` or its compiled
    equivalent). Each phase starts from the state the previous one ended in, passed through
    the plant's start parameters: ``muscle.fitness_start`` (the
    fatigue state f_it of eq. 1), ``ankle.theta_start``, ``ankle.theta_dot_start`` and
    ``pam_valve.pressure_start``. So the post probe sees the fatigued muscle exactly as the run
    left it, at the end of the pause after the last cycle. The muscle's activation (a state of
    G(s) with no start parameter) is not transferred: every hand-over is placed after at least
    0.5 s without stimulation (the pause, or the probe's rest), in which the critically damped
    G(s) (omega_n = 16.8 rad/s) lets it decay to about 0.1 % of full activation; what is left
    at the run's hand-over is reported (``activation_handover``). This keeps the controller
    FMUs and the gait FMU unchanged; a single co-simulation would need a controller that
    switches to a constant 300 us after the last cycle.

    The probe's rest before the pulse lets the foot settle where it hangs, so that pre and
    post start from the same angle: a foot still sinking starts higher and rises less, which
    alone lowers ``dtheta``. The rest is not a fixed time: it lasts at least ``rest_before``
    (2 s) and until the foot stays within ``settle_deg`` (0.01 deg) of its resting angle,
    predicted on the monolithic reference from the hand-over state
    (:func:`dropfoot.studies.probe.settle_time`). Near rest the foot creeps with the time
    constant ``(damping + friction_static / omega_eps) / k`` (the regularised static friction
    is a viscous damping at such speeds), 0.77 s with the default knee-flexed ankle
    (k = 3.7 N.m/rad); after a 3-cycle FES run the post probe's foot starts 2.4 deg above rest
    and was still 0.14 deg above it after a fixed 2 s; it now waits 4.0 s. The pre probe
    starts at rest and waits the 2 s. The muscle recovers a little during the rest
    (``d f / d t = (1 - f) / tau_rec``: 4 % of the fatigue ``1 - f`` over 2 s at the
    defaults), as a participant's does between the last cycle and the probe.

Run length
    The compiled engine stops on the gait's events (the gait armed again after cycle ``N``).
    The master cannot stop on an event, so the co-simulation's end time is estimated:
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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from dropfoot.errors import ExperimentError
from dropfoot.io.outputs import write_provenance
from dropfoot.io.plots import new_figure, per_cycle_figure, place_legend, save_figure
from dropfoot.model.fatigue import fatigue_fixed_point
from dropfoot.studies.probe import (
    ProbeResult,
    rest_state,
    run_probe,
)
from dropfoot.studies.triggered import ExperimentSettings, TriggeredRun, run_triggered

__all__ = ["EXPERIMENT_CONTROLLERS", "ControllerSession", "run_session", "session_task",
           "session_provenance",
           "experiment_table",
           "probe_table", "cycles_table", "accuracy_figure", "probe_figure", "write_experiment"]

EXPERIMENT_CONTROLLERS = ("fes", "hybrid", "pam", "none")
"""Controllers an experiment can run (the paper's §4.4 used FES only and hybrid)."""


# --------------------------------------------------------------------------------------------
# The probe of §4.5
# --------------------------------------------------------------------------------------------
# Triggered cycles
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


def session_task(task: tuple[ExperimentSettings, str]) -> ControllerSession:
    """Executor entry point (top level, picklable): one session."""
    settings, fmu_dir = task
    return run_session(settings, fmu_dir)


# --------------------------------------------------------------------------------------------
# Tables and figures
# --------------------------------------------------------------------------------------------
def experiment_table(sessions: Sequence[ControllerSession]) -> pd.DataFrame:
    """Table 6 analogue: one row per controller, the engine of its triggered run, the tracking
    accuracy of eq. (23) over the swing of the triggered cycles (mean, sd, first, last, min,
    max, and the number of cycles where it is undefined), the fatigue at the end of the run and
    its fixed point under the last cycle's stimulation
    (:func:`dropfoot.model.fatigue.fatigue_fixed_point`), peaks, and the parameters used
    (``controller.<name>``)."""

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
            "engine": s.settings.engine,
            "cycles": len(c),
            **_accuracy_statistics(acc),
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


def _accuracy_statistics(acc: np.ndarray) -> dict[str, float]:
    """Mean, sd, first, last, min, max of per-cycle accuracies; the statistics over cycles skip
    the cycles where eq. (23) is undefined (NaN: the foot did not swing, metrics.
    MIN_SWING_EXCURSION), NaN when no cycle has an accuracy."""
    defined = acc[np.isfinite(acc)]

    def over(f) -> float:
        return float(f(defined)) if defined.size else math.nan
    return {"accuracy_mean": over(np.mean),
            "accuracy_sd": float(np.std(defined, ddof=1)) if defined.size > 1 else math.nan,
            "accuracy_first": float(acc[0]), "accuracy_last": float(acc[-1]),
            "accuracy_min": over(np.min), "accuracy_max": over(np.max),
            "accuracy_undefined_cycles": int(acc.size - defined.size)}


def accuracy_figure(sessions: Sequence[ControllerSession], path: Path | str) -> Path:
    """Tracking accuracy per triggered cycle, one line per controller (as the paper's Fig. 10)."""
    series = {f"{s.settings.controller} (mean {s.run.cycles['accuracy'].mean():.1f} %)":
              s.run.cycles.set_index("cycle")["accuracy"] for s in sessions}
    fig = per_cycle_figure(series, "tracking accuracy (eq. 23) [%]",
                           title="Triggered cycles (§4.4 in simulation): accuracy per cycle",
                           xlabel="triggered gait cycle (0 = first)")
    path = Path(path)
    return save_figure(fig, path.parent, path.name)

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
                   label=f"{s.settings.probe.pulse_width:g} µs pulse")
        ax.set_title(f"Probe before and after the run: {s.settings.controller}")
        ax.set_ylabel("ankle angle [deg]")
        ax.grid(True, alpha=0.3)
        place_legend(ax)
    axes[-1].set_xlabel("time from the pulse onset [s]")
    path = Path(path)
    return save_figure(fig, path.parent, path.name)


EXPERIMENT_CSV = "experiment.csv"
CYCLES_CSV = "experiment_cycles.csv"
PROBE_CSV = "probe.csv"
ACCURACY_PNG = "experiment_accuracy.png"
PROBE_PNG = "probe.png"
EXPERIMENT_JSON = "experiment.json"


def session_provenance(sessions: Sequence[ControllerSession]) -> dict[str, Any]:
    """What ``experiment.json`` records of each session: controller, cycles, base step, probe,
    the values that differ from the defaults and the parameter set they came from."""
    return {s.settings.controller: {
        "cycles": s.settings.cycles, "base_step": s.settings.base_step,
        "probe": asdict(s.settings.probe), "parameters": s.settings.scenario.overrides(),
        "parameter_set": s.settings.scenario.parameter_set.provenance(),
        "wall_time_s": s.wall_time_s} for s in sessions}


def write_experiment(sessions: Sequence[ControllerSession], out_dir: Path | str,
                     provenance: Mapping[str, Any] | None = None) -> list[Path]:
    """Write ``experiment.csv`` (Table 6 analogue), ``experiment_cycles.csv``, ``probe.csv``
    (Table 7 analogue), ``experiment_accuracy.png``, ``probe.png`` and ``experiment.json``
    (each session's settings and parameter set, :func:`session_provenance`, with
    ``provenance`` added: the command's options, say) into ``out_dir``."""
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
    paths.append(write_provenance(out / EXPERIMENT_JSON, {
        **dict(provenance or {}), "sessions": session_provenance(sessions)}))
    return paths
