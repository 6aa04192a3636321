"""The ankle angle from the two IMUs, and the gait cycle from the measured angle or a
footswitch.

Angle
    The board reports the pitch of the shank IMU and of the foot IMU and their rates. The ankle
    angle (dorsiflexion positive, Fig. 1 of the paper: the foot's angle relative to the shank)
    is ``theta = (foot_pitch - shank_pitch) - offset``, where ``offset`` is the mean of
    ``foot_pitch - shank_pitch`` over a standing calibration (N samples with the foot flat and
    the shank upright, ``theta = standing_angle``, 0 by default): it removes how each IMU sits
    on its segment. ``theta_dot`` is ``foot_rate - shank_rate`` from the gyros, or the backward
    difference of ``theta`` when the rates are not used.

Cycle
    * :class:`TriggeredCycles`, the experiment of §4.4 (seated): the SAME rule as the gait
      environment's triggered mode, run by its own function
      (:func:`dropfoot.model.gait_environment.gait_advance`, parameters ``trigger_angle``,
      ``pause``, ``cycle_period``, ``t_swing`` of :data:`dropfoot.model.parameters.GAIT`).
      Armed from the start, a cycle starts when the measured angle falls to ``trigger_angle``,
      at ``cycle_time = t_swing`` (swing onset), runs to ``cycle_period``, pauses ``pause``
      seconds (``cycle_time`` rests at ``cycle_period``), then re-arms. The only difference
      with the FMU is when the angle is read: the FMU holds the angle set at the start of its
      step and triggers at the step's end; here each measurement is applied at its own time, so
      the cycle starts at the first sample at or below the threshold.
    * :class:`FootswitchCycles`, walking: a cycle starts at heel strike (``cycle_time = 0``, as
      the periodic gait), the rising edge of the footswitch; an edge sooner than ``refractory``
      after the last cycle start is switch bounce and ignored. Past ``cycle_period`` the cycle
      time rests at ``cycle_period`` until the next heel strike (no controller of eq. 21
      stimulates there).

    Before the first cycle both report ``cycle_time = cycle_period`` and ``cycle_index = -1``
    (:attr:`CyclePosition.started` is False): what the gait FMU gives a controller before its
    first trigger; the supervisor is passed ``None`` (:attr:`CyclePosition.supervisor_time`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from dropfoot.errors import ParameterError
from dropfoot.model.gait_environment import (
    GAIT_SPEC,
    gait_advance,
    gait_consistency,
    gait_initial_state,
    gait_outputs,
)
from dropfoot.model.parameters import GAIT, make_params

__all__ = ["relative_pitch", "standing_offset", "StandingCalibration", "AnkleAngle",
           "CyclePosition", "TriggeredCycles", "FootswitchCycles", "gait_parameters"]

_OUT = {s.name: i for i, s in enumerate(GAIT_SPEC.outputs)}
_STATE = {s.name: i for i, s in enumerate(GAIT_SPEC.states)}


def relative_pitch(foot_pitch: float, shank_pitch: float) -> float:
    """``foot_pitch - shank_pitch`` [rad], wrapped to [-pi, pi] (IMU pitches wrap at ±pi)."""
    return math.remainder(foot_pitch - shank_pitch, 2.0 * math.pi)


def standing_offset(shank_pitches: Iterable[float], foot_pitches: Iterable[float],
                    standing_angle: float = 0.0) -> float:
    """The mount offset from a standing calibration: mean ``foot - shank`` pitch minus the
    ankle angle while standing.

    Parameters
    ----------
    shank_pitches, foot_pitches
        Simultaneous IMU pitches [rad] while the patient stands still (at least one each).
    standing_angle
        The ankle angle while standing [rad] (0: neutral).

    Raises
    ------
    ValueError
        No samples, unequal counts, or a non-finite sample.
    """
    shank, foot = list(shank_pitches), list(foot_pitches)
    if not shank or len(shank) != len(foot):
        raise ValueError(f"standing calibration: {len(shank)} shank and {len(foot)} foot "
                         f"samples; allowed the same number, at least 1")
    relative = [relative_pitch(f, s) for s, f in zip(shank, foot)]
    if not all(math.isfinite(r) for r in relative):
        raise ValueError("standing calibration: a non-finite IMU sample")
    return math.fsum(relative) / len(relative) - standing_angle


class StandingCalibration:
    """Collects ``n_samples`` standing samples, then gives the offset (:func:`standing_offset`).

    Parameters
    ----------
    n_samples
        Samples to average (at 100 Hz, 100 samples is one second).
    standing_angle
        The ankle angle while standing [rad].
    """

    def __init__(self, n_samples: int = 100, standing_angle: float = 0.0) -> None:
        if int(n_samples) < 1:
            raise ValueError(f"standing calibration: n_samples = {n_samples!r}; allowed >= 1")
        self.n_samples = int(n_samples)
        self.standing_angle = float(standing_angle)
        self._shank: list[float] = []
        self._foot: list[float] = []

    def add(self, shank_pitch: float, foot_pitch: float) -> bool:
        """Add one sample (ignored once done); return True when enough have been added."""
        if not self.done:
            self._shank.append(float(shank_pitch))
            self._foot.append(float(foot_pitch))
        return self.done

    @property
    def done(self) -> bool:
        """True once ``n_samples`` samples are in."""
        return len(self._shank) >= self.n_samples

    @property
    def offset(self) -> float:
        """The mount offset [rad]. Raises ValueError before :attr:`done`."""
        if not self.done:
            raise ValueError(f"standing calibration: {len(self._shank)} of {self.n_samples} "
                             f"samples")
        return standing_offset(self._shank, self._foot, self.standing_angle)


class AnkleAngle:
    """``theta`` and ``theta_dot`` from IMU samples (see the module docstring).

    Parameters
    ----------
    offset
        The mount offset [rad] (:func:`standing_offset`).
    rate
        ``"gyro"``: ``theta_dot = foot_rate - shank_rate``; ``"difference"``: the backward
        difference of ``theta`` (0 at the first sample).
    """

    def __init__(self, offset: float, rate: str = "gyro") -> None:
        if rate not in ("gyro", "difference"):
            raise ValueError(f"rate = {rate!r}; allowed 'gyro' or 'difference'")
        self.offset = float(offset)
        self.rate = rate
        self._last: tuple[float, float] | None = None

    def update(self, t: float, shank_pitch: float, foot_pitch: float,
               shank_rate: float = 0.0, foot_rate: float = 0.0) -> tuple[float, float]:
        """``(theta [rad], theta_dot [rad/s])`` of the sample taken at ``t`` [s]."""
        theta = relative_pitch(foot_pitch, shank_pitch) - self.offset
        if self.rate == "gyro":
            theta_dot = foot_rate - shank_rate
        elif self._last is None or not t > self._last[0]:
            theta_dot = 0.0
        else:
            theta_dot = (theta - self._last[1]) / (t - self._last[0])
        self._last = (t, theta)
        return theta, theta_dot


@dataclass(frozen=True)
class CyclePosition:
    """Where the gait is at one sample."""

    cycle_time: float
    """Time into the cycle [s], the controller's ``cycle_time`` input."""
    cycle_index: int
    """Number of the cycle, from 0; -1 before the first."""
    started: bool
    """True on the sample that started a new cycle."""

    @property
    def supervisor_time(self) -> float | None:
        """``cycle_time``, or None before the first cycle (what the supervisor takes)."""
        return self.cycle_time if self.cycle_index >= 0 else None


def gait_parameters(values: Mapping[str, float] | None = None, triggered: bool = True) -> Any:
    """The gait environment's parameters (:data:`~dropfoot.model.parameters.GAIT`) for a
    detector: the defaults, replaced by ``values``, without IMU noise (the real IMUs have their
    own).

    Raises
    ------
    ParameterError
        An unknown name, a value out of range or ``t_swing >= cycle_period``.
    """
    fixed = {"triggered": 1.0 if triggered else 0.0, "noise_amplitude": 0.0}
    p = make_params(GAIT, {**dict(values or {}), **fixed})
    problems = gait_consistency(p)
    if problems:
        raise ParameterError(problems)
    return p


class TriggeredCycles:
    """The §4.4 triggered cycle from the measured angle: the gait environment's rule.

    Parameters
    ----------
    parameters
        Gait parameters by name (``cycle_period``, ``t_swing``, ``trigger_angle``, ``pause``);
        the others keep the gait table's defaults.
    """

    def __init__(self, parameters: Mapping[str, float] | None = None) -> None:
        self.p = gait_parameters(parameters, triggered=True)
        self._x: list[float] | None = None

    def update(self, now: float, theta: float) -> CyclePosition:
        """Apply the measurement ``theta`` [rad] taken at ``now`` [s] (monotonic,
        non-decreasing) and return the cycle position at ``now``."""
        if self._x is None:
            self._x = gait_initial_state(self.p)
            self._x[_STATE["time"]] = now
        before = self._x[_STATE["cycle_index"]]
        last = self._x[_STATE["time"]]
        self._x = gait_advance(self._x, theta, last, max(now - last, 0.0), self.p)
        self._x[_STATE["time"]] = max(now, last)  # the caller's clock, not a sum of steps
        out = gait_outputs(self._x, theta, self.p)
        index = int(out[_OUT["cycle_index"]])
        return CyclePosition(out[_OUT["cycle_time"]], index, index != before)


class FootswitchCycles:
    """Cycles from heel strikes (the footswitch's rising edges).

    Parameters
    ----------
    cycle_period
        The gait cycle [s]: the cycle time rests there after it.
    refractory
        Edges sooner than this after a cycle start are ignored [s]; default half a cycle.
    """

    def __init__(self, cycle_period: float | None = None,
                 refractory: float | None = None) -> None:
        p = gait_parameters({} if cycle_period is None else {"cycle_period": cycle_period},
                            triggered=False)
        self.cycle_period = float(p.cycle_period)
        self.refractory = self.cycle_period / 2 if refractory is None else float(refractory)
        if not self.refractory >= 0.0:
            raise ValueError(f"refractory = {refractory!r} s; allowed >= 0")
        self._contact: bool | None = None
        self._start: float | None = None
        self._index = -1

    def update(self, now: float, contact: bool) -> CyclePosition:
        """Apply the footswitch state at ``now`` [s]; return the cycle position at ``now``."""
        contact = bool(contact)
        rising = self._contact is False and contact
        self._contact = contact
        started = rising and (self._start is None or now - self._start >= self.refractory)
        if started:
            self._start, self._index = now, self._index + 1
        if self._start is None:
            return CyclePosition(self.cycle_period, -1, False)
        cycle_time = round(min(max(now - self._start, 0.0), self.cycle_period), 9)
        return CyclePosition(cycle_time, self._index, started)
