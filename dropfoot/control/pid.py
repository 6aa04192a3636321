"""The structured control laws of Section 3.2 (eq. 21), written once.

They are shared by the controller FMUs and by the monolithic reference running "the same control
law", so a co-simulation can be checked against the ground truth.

* FES: a PID on the tracking error ``theta_ref - theta`` (gains in µs per degree, as the paper's
  Table 3), clamped to the stimulator's range 0..300 µs with anti-windup, and applied only in the
  first ``fes_window`` = 0.5 s of swing. Eq. (21) as printed allows FES from t = 0; §3.2 says
  "limiting FES to only be applied for the first 0.5 s of swing phase", which we follow.
* PAM: inflated once and exhausted once per cycle. Eq. (21): exhaust on ``[0, t_pc)``, inflate on
  ``[t_pc, t_pr)``, exhaust on ``[t_pr, T)``. A switching time inside a control period becomes a
  fractional duty cycle for that period, so the cost is continuous in ``t_pc`` and ``t_pr``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dropfoot.model.parameters import PULSE_WIDTH_LIMITS_US

__all__ = ["PidGains", "PidState", "pid_step", "fes_active", "valve_duties"]


@dataclass(frozen=True)
class PidGains:
    """PID gains on the error in degrees.

    ``kp`` [µs/deg], ``ki`` [µs/(deg.s)], ``kd`` [µs.s/deg].
    """

    kp: float
    ki: float
    kd: float


@dataclass(frozen=True)
class PidState:
    """Integral of the error [deg.s] and the previous error [deg] (None before the first step)."""

    integral: float = 0.0
    previous_error: float | None = None


def pid_step(error_deg: float, dt: float, gains: PidGains, state: PidState,
             u_min: float = PULSE_WIDTH_LIMITS_US[0],
             u_max: float = PULSE_WIDTH_LIMITS_US[1]) -> tuple[float, PidState]:
    """One sample of a clamped PID with conditional-integration anti-windup.

    Parameters
    ----------
    error_deg
        Tracking error ``theta_ref - theta`` [deg].
    dt
        Sample period [s].
    gains, state
        Gains and the state carried from the previous sample.
    u_min, u_max
        Actuator range [µs] (stimulator: 0..300 µs).

    Returns
    -------
    (float, PidState)
        The command, clamped to ``[u_min, u_max]``, and the next state. The integral is not
        advanced on a sample where the output saturates and the error would push it further.
    """
    derivative = 0.0 if state.previous_error is None else (error_deg - state.previous_error) / dt
    trial_integral = state.integral + error_deg * dt
    unclamped = gains.kp * error_deg + gains.ki * trial_integral + gains.kd * derivative
    u = min(max(unclamped, u_min), u_max)
    winding_up = (unclamped > u_max and error_deg > 0) or (unclamped < u_min and error_deg < 0)
    integral = state.integral if winding_up else trial_integral
    return u, PidState(integral, error_deg)


def fes_active(cycle_time: float, t_swing: float, fes_window: float = 0.5,
               cycle_period: float = math.inf) -> bool:
    """True while FES may be applied: the first ``fes_window`` seconds of swing (§3.2), and
    never at or beyond the end of the cycle (between triggered cycles ``cycle_time`` rests at
    ``cycle_period``)."""
    return t_swing <= cycle_time < min(t_swing + fes_window, cycle_period)


def valve_duties(t_start: float, t_end: float, t_pc: float, t_pr: float) -> tuple[float, float]:
    """Duty cycles ``(inflate, exhaust)`` over the control period ``[t_start, t_end)``.

    The inflate duty is the fraction of the period that lies in ``[t_pc, t_pr)`` (eq. 21); the
    exhaust valve is open for the rest, so exactly one valve is energised at any instant as §2.1.2
    requires for the fastest response. ``t_pc >= t_pr`` means no inflation.
    """
    period = t_end - t_start
    if not period > 0:
        raise ValueError(f"control period must be positive, got [{t_start}, {t_end})")
    overlap = max(0.0, min(t_end, t_pr) - max(t_start, t_pc))
    inflate = min(1.0, overlap / period)
    return inflate, 1.0 - inflate
