"""The structured control laws of Section 3.2 (eq. 21), written once.

They are shared by the controller FMUs and by the monolithic reference running "the same control
law", so a co-simulation can be checked against the ground truth.

* FES: a PID on the tracking error ``theta_ref - theta`` (gains in µs per degree, as the paper's
  Table 3) in one of two forms (``pid_form``, :func:`continuous_gains`): continuous, or discrete
  per sample at the stimulation rate. It is clamped to the stimulator's range 0..300 µs with
  anti-windup, and applied only in the first ``fes_window`` = 0.5 s of swing. Eq. (21) as
  printed allows FES from t = 0; §3.2 says "limiting FES to only be applied for the first 0.5 s
  of swing phase", which we follow.
* PAM: inflated once and exhausted once per cycle. Eq. (21): exhaust on ``[0, t_pc)``, inflate on
  ``[t_pc, t_pr)``, exhaust on ``[t_pr, T)``. A switching time inside a control period becomes a
  fractional duty cycle for that period, so the cost is continuous in ``t_pc`` and ``t_pr``.
  The times are counted from the cycle start (eq. 21 as printed) or from toe-off
  (``valve_origin``, :func:`valve_inflate_duty`).

Both options are readings of the paper, argued in ``docs/equations.md`` ("Readings of the
paper"). They are numbers (0 or 1), not Python branches, so the compiled engine takes them as
symbolic inputs like every other controller parameter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from dropfoot.model.backend import MATH, Ops
from dropfoot.model.parameters import PULSE_WIDTH_LIMITS_US

__all__ = ["PidGains", "PidState", "pid_step", "pid_update", "continuous_gains", "fes_active",
           "fes_window_flag", "valve_duties", "inflate_duty", "valve_inflate_duty"]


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
    has_previous = state.previous_error is not None
    u, integral = pid_update(error_deg, dt, gains.kp, gains.ki, gains.kd, state.integral,
                             state.previous_error if has_previous else 0.0, has_previous,
                             u_min, u_max, MATH)
    return u, PidState(integral, error_deg)


def pid_update(error: Any, dt: Any, kp: Any, ki: Any, kd: Any, integral: Any,
               previous_error: Any, has_previous: Any, u_min: Any, u_max: Any,
               ops: Ops = MATH) -> tuple[Any, Any]:
    """The PID of :func:`pid_step` over any numeric backend (floats, numpy, casadi symbols).

    Parameters
    ----------
    error, dt, kp, ki, kd
        Error [deg], sample period [s] and gains, as in :func:`pid_step`.
    integral, previous_error, has_previous
        The state: integral [deg.s], previous error [deg] and whether there is one (a truth
        value; without one the derivative term is 0).
    u_min, u_max
        Actuator range [µs].
    ops
        The backend (:mod:`dropfoot.model.backend`).

    Returns
    -------
    (command, next integral)
        The next previous error is ``error``.
    """
    derivative = ops.if_else(has_previous, (error - previous_error) / dt, 0.0)
    trial_integral = integral + error * dt
    unclamped = kp * error + ki * trial_integral + kd * derivative
    u = ops.fmin(ops.fmax(unclamped, u_min), u_max)
    # Conditional integration: hold the integral while the output saturates and the error
    # pushes it further into saturation.
    next_integral = ops.if_else(unclamped > u_max,
                                ops.if_else(error > 0, integral, trial_integral),
                                ops.if_else(unclamped < u_min,
                                            ops.if_else(error < 0, integral, trial_integral),
                                            trial_integral))
    return u, next_integral


def continuous_gains(pid_form: Any, ki: Any, kd: Any, ki_sample: Any, kd_sample: Any, dt: Any,
                     ops: Ops = MATH) -> tuple[Any, Any]:
    """The continuous integral and derivative gains of either PID form, for :func:`pid_update`.

    The discrete per-sample PID ``kp e_k + ki_sample sum_j e_j + kd_sample (e_k - e_{k-1})``
    is the sampled continuous one (integral ``sum_j e_j dt``, derivative
    ``(e_k - e_{k-1}) / dt``) with ``ki = ki_sample / dt`` and ``kd = kd_sample dt``, so one
    PID (with its anti-windup and clamp) serves both and its integral state stays in deg.s.

    Parameters
    ----------
    pid_form
        0: continuous, the law uses ``ki`` [µs/(deg.s)] and ``kd`` [µs.s/deg]; 1: discrete,
        it uses ``ki_sample`` and ``kd_sample`` [µs/deg, per sample].
    ki, kd, ki_sample, kd_sample
        The gains of both forms; those of the other form are ignored.
    dt
        Sample period [s] (the stimulation period).
    ops
        The backend (:mod:`dropfoot.model.backend`).

    Returns
    -------
    (ki, kd)
        Continuous gains [µs/(deg.s)], [µs.s/deg].
    """
    return (ops.if_else(pid_form, ki_sample / dt, ki), ops.if_else(pid_form, kd_sample * dt, kd))


def fes_active(cycle_time: float, t_swing: float, fes_window: float = 0.5,
               cycle_period: float = math.inf) -> bool:
    """True while FES may be applied: the first ``fes_window`` seconds of swing (§3.2), and
    never at or beyond the end of the cycle (between triggered cycles ``cycle_time`` rests at
    ``cycle_period``)."""
    return bool(fes_window_flag(cycle_time, t_swing, fes_window, cycle_period, MATH))


def fes_window_flag(cycle_time: Any, t_swing: Any, fes_window: Any, cycle_period: Any,
                    ops: Ops = MATH) -> Any:
    """:func:`fes_active` over any backend: 1 inside the FES window, else 0."""
    end = ops.fmin(t_swing + fes_window, cycle_period)
    return ops.if_else(cycle_time >= t_swing, ops.if_else(cycle_time < end, 1.0, 0.0), 0.0)


def valve_duties(t_start: float, t_end: float, t_pc: float, t_pr: float) -> tuple[float, float]:
    """Duty cycles ``(inflate, exhaust)`` over the control period ``[t_start, t_end)``.

    The inflate duty is the fraction of the period that lies in ``[t_pc, t_pr)`` (eq. 21); the
    exhaust valve is open for the rest, so exactly one valve is energised at any instant as §2.1.2
    requires for the fastest response. ``t_pc >= t_pr`` means no inflation.
    """
    period = t_end - t_start
    if not period > 0:
        raise ValueError(f"control period must be positive, got [{t_start}, {t_end})")
    inflate = inflate_duty(t_start, t_end, t_pc, t_pr, MATH)
    return inflate, 1.0 - inflate


def inflate_duty(t_start: Any, t_end: Any, t_pc: Any, t_pr: Any, ops: Ops = MATH) -> Any:
    """The inflate duty of :func:`valve_duties` over any backend (no check of the period)."""
    overlap = ops.fmax(0.0, ops.fmin(t_end, t_pr) - ops.fmax(t_start, t_pc))
    return ops.fmin(1.0, overlap / (t_end - t_start))


def valve_inflate_duty(t_start: Any, t_end: Any, t_pc: Any, t_pr: Any, valve_origin: Any,
                       t_swing: Any, cycle_period: Any, ops: Ops = MATH) -> Any:
    """The inflate duty over ``[t_start, t_end)`` (cycle time) with the valve times counted
    from either origin.

    Parameters
    ----------
    t_start, t_end
        The control period, in cycle time [s].
    t_pc, t_pr
        Inflation and exhaust times [s] from the origin (``t_pc >= t_pr``: no inflation).
    valve_origin
        0: the cycle start, eq. (21) as printed: inflate on ``[t_pc, t_pr)`` of the cycle
        (nothing past the cycle end). 1: toe-off: inflate on
        ``[t_swing + t_pc, t_swing + t_pr)``, the gait being periodic: a window that starts
        at or past the cycle end is moved back by ``cycle_period``, and the part of a window
        past the cycle end falls at the start of the cycle (an inflation begun in swing
        lasts into the next stance). Between triggered cycles (``cycle_time`` resting at
        ``cycle_period``) the valve is then exhausted. Needs ``t_pr - t_pc <= cycle_period``
        and ``t_pc <= cycle_period`` (:func:`~dropfoot.control.laws.controller_consistency`).
    t_swing, cycle_period
        Toe-off (swing onset) from the cycle start, and the cycle period [s].
    ops
        The backend (:mod:`dropfoot.model.backend`).
    """
    shift = valve_origin * t_swing  # exactly 0 from the cycle start: eq. (21) unchanged
    back = ops.if_else(t_pc + shift >= cycle_period, valve_origin * cycle_period, 0.0)
    start, end = t_pc + shift - back, t_pr + shift - back
    in_cycle = inflate_duty(t_start, t_end, start,
                            ops.if_else(valve_origin, ops.fmin(end, cycle_period), end), ops)
    wrapped = inflate_duty(t_start, t_end, start - cycle_period, end - cycle_period, ops)
    return ops.fmin(1.0, in_cycle + ops.if_else(valve_origin, wrapped, 0.0))
