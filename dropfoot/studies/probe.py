"""The fatigue probe of §4.5, and the plant state handed from one phase of an experiment to the
next (see :mod:`dropfoot.studies.experiments` for the whole protocol)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
import pandas as pd

from cosim.master import Master
from dropfoot.errors import ExperimentError
from dropfoot.model.parameters import PAM_VALVE, PULSE_WIDTH_LIMITS_US, make_params
from dropfoot.model.statics import pam_static_torque, static_equilibrium
from dropfoot.model.timegrid import steps_in
from dropfoot.sim.reference import PlantControl, plant_params, simulate_plant
from dropfoot.system.plant import plant_system

__all__ = ["PlantState", "ProbeSettings", "ProbeResult", "rest_state", "settle_time",
           "run_probe", "merge_overrides", "plant_namespaces"]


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


def merge_overrides(*layers: Mapping[str, Mapping[str, float]] | None
                    ) -> dict[str, dict[str, float]]:
    """``{component: {name: value}}`` layers merged, later layers winning."""
    merged: dict[str, dict[str, float]] = {}
    for layer in layers:
        for component, values in (layer or {}).items():
            merged.setdefault(component, {}).update(values)
    return merged


def plant_namespaces(plant: Mapping[str, Mapping[str, float]] | None):

    return plant_params({k: v for k, v in (plant or {}).items()
                         if k in ("muscle", "pam_valve", "ankle")})


def rest_state(plant: Mapping[str, Mapping[str, float]] | None = None) -> PlantState:
    """A rested muscle (``fitness_start`` of the plant, 1 by default) and the foot hanging at its
    static equilibrium with the PAM vented (passive moment + gravity + PAM at 0 kPa)."""

    p = plant_namespaces(plant)
    theta = static_equilibrium(p["ankle"],
                               lambda th: pam_static_torque(th, 0.0, p["pam_valve"]))
    return PlantState(p["muscle"].fitness_start, theta)


@dataclass(frozen=True)
class ProbeSettings:
    """The fatigue probe: at least ``rest_before`` s at rest and until the foot has settled
    within ``settle_deg`` of its resting angle (:func:`settle_time`), then ``pulse_width`` us
    for ``duration`` s, then ``rest_after`` s at rest; PAM vented, no ground contact (§4.5)."""

    pulse_width: float = PULSE_WIDTH_LIMITS_US[1]
    duration: float = 1.0
    rest_before: float = 2.0
    rest_after: float = 1.0
    settle_deg: float = 0.01
    """The pulse starts only once the foot stays within this of its resting angle [deg]:
    ``dtheta`` is measured from the angle just before the pulse, so a foot still sinking there
    starts higher and rises less (pre and post probes then compare different starts). 0.01 deg
    is a thousandth of the 10-40 deg ``dtheta``."""
    settle_horizon: float = 30.0
    """Longest rest before the pulse [s]: a foot not settled by then is an error."""


def settle_time(start: PlantState, plant: Mapping[str, Mapping[str, float]] | None = None,
                tolerance_deg: float = ProbeSettings.settle_deg,
                horizon: float = ProbeSettings.settle_horizon) -> float:
    """Time [s] after which the resting foot stays within ``tolerance_deg`` of its resting angle
    (:func:`rest_state`), starting from ``start``: no FES, PAM vented, no ground contact, on the
    monolithic reference at a 10 ms resolution (rounded up to it); 0 for a foot already there.

    Near rest the foot creeps: its slow time constant is ``(damping + friction_static /
    omega_eps) / k`` with ``k`` the stiffness of the passive and gravity moments at the resting
    angle (the regularised static friction acts as a viscous damping at such low speeds). That
    is 0.77 s with the default knee-flexed ankle (k = 3.7 N.m/rad), 0.54 s with the knee extended.

    Raises
    ------
    ExperimentError
        If the foot has not settled within ``horizon`` s.
    """
    rest = rest_state(plant).theta
    tolerance = math.radians(tolerance_deg)
    if abs(start.theta - rest) <= tolerance and start.theta_dot == 0.0 and start.pressure == 0.0:
        return 0.0  # at rest already: nothing moves it (the pre probe's start)
    p = plant_namespaces(merge_overrides(plant, start.overrides()))
    span = 4.0
    while True:
        span = min(span, horizon)
        result = simulate_plant(span, lambda t, s: PlantControl(0.0, 0.0, 1.0), params=p,
                                output_interval=1e-2, rtol=1e-6, atol=1e-8)
        outside = np.flatnonzero(np.abs(result["ankle.theta"] - rest) > tolerance)
        if not outside.size:
            return 0.0
        if outside[-1] < len(result.time) - 1:  # inside from the next sample to the end
            return float(result.time[outside[-1] + 1])
        if span >= horizon:
            raise ExperimentError(
                f"the foot has not settled within {tolerance_deg:g} deg of its resting angle "
                f"{math.degrees(rest):.2f} deg after {horizon:g} s at rest (from "
                f"{math.degrees(start.theta):.2f} deg): the probe cannot start")
        span *= 2.0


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
        Pulse start and end [s]: ``t_on`` is the rest before the pulse, ``rest_before`` or
        longer when the foot needed longer to settle.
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
        Pulse and rests; the rest before the pulse lasts until the foot has settled
        (:func:`settle_time`), and at least ``probe.rest_before``.
    base_step
        Macro step [s]; the rests and the pulse must be multiples of it.
    progress
        Called with the simulated time after every recorded row.
    """

    n_on = _on_grid(probe.rest_before, base_step, "the probe's rest before the pulse")
    # The pulse waits until the foot has settled (ProbeSettings.settle_deg), on the grid.
    n_settle = math.ceil(settle_time(start, plant, probe.settle_deg, probe.settle_horizon)
                         / base_step - 1e-9)
    n_on = max(n_on, n_settle)
    n_off = n_on + _on_grid(probe.duration, base_step, "the probe's duration")
    if n_off == n_on:
        raise ExperimentError("the probe's duration must be positive")
    n_end = n_off + _on_grid(probe.rest_after, base_step, "the probe's rest after the pulse")
    t_on, t_off, t_end = n_on * base_step, n_off * base_step, n_end * base_step
    width = float(probe.pulse_width)

    def pulse(t: float) -> float:  # evaluated at the start of each step, held over it
        k = round(t / base_step)
        return width if n_on <= k < n_off else 0.0

    system = plant_system(fmu_dir, merge_overrides(plant, start.overrides()), name="probe")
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
