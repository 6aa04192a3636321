"""The gait environment: the one source of gait timing, the reference and ground contact.

Two modes (parameter ``triggered``):

* **periodic** (0): cycles of period ``cycle_period`` start at heel strike at t = 0, T, 2T, ...;
  in stance the ground holds the foot on the normative stance curve, in swing the foot is free;
* **triggered** (1), the experiment of §4.4: no ground (seated: zero contact stiffness and
  damping); a cycle
  starts at swing onset (``cycle_time = t_swing``) when the measured angle falls to
  ``trigger_angle``, runs to ``cycle_period``, then pauses for ``pause`` seconds before the
  trigger is armed again. Between cycles ``cycle_time`` stays at ``cycle_period`` and
  ``in_swing`` is 0: no controller of eq. (21) stimulates there (the FES window ends with the
  cycle) and every one exhausts the PAM.

The gait does not compute the ground's moment: it outputs what the contact law
(:func:`dropfoot.model.gait.contact_law`) needs, the reference angle and its slope and the
stiffness and damping acting now (:func:`dropfoot.model.gait.contact_inputs`), and the ankle
evaluates the law inside its integration, against its own angle at every RK4 stage. Held over a
communication step as a moment computed at its start, the stiff contact lagged the ankle and
cost most of the co-simulation error at 5 ms steps (docs/cosimulation.md).

The measured angle carries optional uniform IMU noise (±``noise_amplitude``, seeded).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

from dropfoot.model.gait import contact_inputs, imu_noise
from dropfoot.model.parameters import GAIT, Parameter
from dropfoot.model.subsystems import Signal

__all__ = ["GAIT_SPEC", "GaitSpec", "periodic_position", "gait_initial_state", "gait_outputs",
           "gait_advance", "gait_consistency", "RUNNING", "PAUSED", "ARMED"]

RUNNING, PAUSED, ARMED = 0.0, 1.0, 2.0
"""Phases of the triggered mode (the periodic mode is always RUNNING)."""


@dataclass(frozen=True)
class GaitSpec:
    """Interface of the gait environment FMU (same attributes as a Subsystem)."""

    name: str
    description: str
    parameters: tuple[Parameter, ...]
    inputs: tuple[Signal, ...]
    outputs: tuple[Signal, ...]
    states: tuple[Signal, ...]

    def direct_dependencies(self) -> dict[str, tuple[str, ...]]:
        """Only the measured angle depends directly on an input (the ankle's angle)."""
        deps: dict[str, tuple[str, ...]] = {s.name: () for s in self.outputs}
        deps.update(theta_measured=("theta",))
        return deps


GAIT_SPEC = GaitSpec(
    name="gait",
    description="Gait environment: cycle timing, normative reference, ground contact, IMU noise",
    parameters=GAIT,
    inputs=(
        Signal("theta", "rad", "Ankle angle from the ankle", display_unit="deg"),
    ),
    outputs=(
        Signal("cycle_time", "s", "Time since the current gait cycle began"),
        Signal("theta_ref", "rad", "Normative ankle angle at cycle_time", display_unit="deg"),
        Signal("theta_ref_rate", "rad/s", "Slope of the normative curve at cycle_time (of the "
                                          "segment that starts there at a node)",
               display_unit="deg/s"),
        Signal("ground_stiffness", "N.m/rad", "Stiffness of the ground's hold on the foot now: "
                                              "contact_stiffness in stance, 0 in swing and in "
                                              "triggered mode", display_unit="N.m/deg"),
        Signal("ground_damping", "N.m.s/rad", "Damping of the ground's hold on the foot now: "
                                              "contact_damping in stance, 0 in swing and in "
                                              "triggered mode", display_unit="N.m.s/deg"),
        Signal("theta_measured", "rad", "Angle as the IMU reports it (with noise)",
               display_unit="deg"),
        Signal("cycle_index", "1", "Number of the current cycle, from 0"),
        Signal("in_swing", "1", "1 in swing (cycle_time >= t_swing), else 0"),
    ),
    states=(
        Signal("time", "s", "Simulation time at the end of the last step"),
        Signal("cycle_start", "s", "Time at which cycle_time was 0"),
        Signal("phase", "1", "0 running, 1 paused, 2 armed (triggered mode)"),
        Signal("phase_start", "s", "Time the current phase began"),
        Signal("cycle_index", "1", "Current cycle number"),
        Signal("sample", "1", "IMU noise sample counter"),
    ),
)

_TIME, _START, _PHASE, _PHASE_START, _INDEX, _SAMPLE = range(6)


def gait_initial_state(p: Any) -> list[float]:
    """Periodic mode starts a cycle at t = 0; triggered mode starts armed, before any cycle."""
    if p.triggered:
        return [0.0, -p.cycle_period, ARMED, 0.0, -1.0, 0.0]
    return [0.0, 0.0, RUNNING, 0.0, 0.0, 0.0]


_EDGE = 1e-9
"""Relative tolerance at cycle boundaries: a time within round-off of k T starts cycle k."""
_DIGITS = 9
"""Cycle times are reported to the nanosecond (far below any step or sample period)."""


def periodic_position(time: float, cycle_period: float) -> tuple[int, float]:
    """Cycle index and time into the cycle at ``time`` for periodic cycles from t = 0.

    A time within round-off of ``k T`` belongs to cycle ``k`` (``t % T`` would give ``T - ε``
    there and put the instant in the previous cycle's swing).
    """
    index = math.floor(time / cycle_period + _EDGE)
    # Rounded to the nanosecond: t = k h carries round-off, and 0.6599999999999999 instead of
    # 0.66 would start swing (and release the ground contact) one sample late.
    return index, round(max(0.0, time - index * cycle_period), _DIGITS)


def _cycle_time(x: Sequence[float], p: Any) -> float:
    if p.triggered:
        if x[_PHASE] != RUNNING:
            return p.cycle_period
        # A triggered cycle starts at t_swing; the max() keeps round-off in now - start from
        # putting the trigger instant just before swing onset.
        return round(min(max(x[_TIME] - x[_START], p.t_swing), p.cycle_period), _DIGITS)
    return periodic_position(x[_TIME], p.cycle_period)[1]


def gait_outputs(x: Sequence[float], theta: float, p: Any) -> list[float]:
    """Outputs at the state's time for the current ankle angle (see :data:`GAIT_SPEC`)."""
    cycle_time = _cycle_time(x, p)
    theta_ref, rate, stiffness, damping = contact_inputs(cycle_time, p)
    if p.triggered:  # seated: the foot never touches the ground
        stiffness = damping = 0.0
    measured = theta + imu_noise(int(p.noise_seed), int(x[_SAMPLE]), p.noise_amplitude)
    index = x[_INDEX] if p.triggered else float(periodic_position(x[_TIME], p.cycle_period)[0])
    between_cycles = p.triggered and (x[_PHASE] != RUNNING or cycle_time >= p.cycle_period)
    swing = cycle_time >= p.t_swing and not between_cycles
    return [cycle_time, theta_ref, rate, stiffness, damping, measured, index,
            1.0 if swing else 0.0]


def gait_advance(x: Sequence[float], theta: float, start: float, step: float,
                 p: Any) -> list[float]:
    """State at the end of the step ``[start, start + step]``; triggered-mode transitions use the
    angle held over the step. Time is the master's, not an accumulated sum of steps."""
    y = list(x)
    y[_TIME] = start + step
    y[_SAMPLE] = x[_SAMPLE] + 1.0
    if not p.triggered:
        return y
    now = y[_TIME]
    measured = theta + imu_noise(int(p.noise_seed), int(x[_SAMPLE]), p.noise_amplitude)
    if y[_PHASE] == RUNNING and now - y[_START] >= p.cycle_period:
        y[_PHASE], y[_PHASE_START] = PAUSED, now
    if y[_PHASE] == PAUSED and now - y[_PHASE_START] >= p.pause:
        y[_PHASE], y[_PHASE_START] = ARMED, now
    if y[_PHASE] == ARMED and measured <= p.trigger_angle:
        y[_PHASE], y[_PHASE_START] = RUNNING, now
        y[_START] = now - p.t_swing
        y[_INDEX] = x[_INDEX] + 1.0
    return y


def gait_consistency(p: Any) -> list[str]:
    """``t_swing`` inside the cycle and ``triggered`` exactly 0 or 1."""
    problems = []
    if not p.t_swing < p.cycle_period:
        problems.append(f"parameter 't_swing' = {p.t_swing!r} s: allowed 0 < t_swing < "
                        f"cycle_period ({p.cycle_period!r} s)")
    if p.triggered not in (0.0, 1.0):
        problems.append(f"parameter 'triggered' = {p.triggered!r}: allowed 0 (periodic) or 1")
    if p.noise_seed != int(p.noise_seed):
        problems.append(f"parameter 'noise_seed' = {p.noise_seed!r}: allowed an integer")
    return problems
