"""The controllers of Section 3.2, one law shared by the controller FMUs and the reference.

Interface (every controller FMU, ours or another tool's): inputs ``theta`` [rad], ``theta_dot``
[rad/s], ``cycle_time`` [s], ``pressure`` [Pa]; outputs ``pulse_width`` [us], ``valve_inflate``
[1], ``valve_exhaust`` [1], ``theta_ref`` [rad]; parameters ``cycle_period`` and ``t_swing`` [s]
bound to the gait environment's values, plus each controller's own.

* ``hybrid``: PID on the tracking error (FES, first 0.5 s of swing) and one PAM inflation per
  cycle on ``[t_pc, t_pr)`` (eq. 21), both in the form ``pid_form`` and from the origin
  ``valve_origin`` select (:mod:`dropfoot.control.pid`);
* ``fes``: the PID only, PAM vented;
* ``pam``: the valve timing only, no FES;
* ``none``: no assistance, PAM vented: the drop-foot baseline.

A sample covers ``[t, t + period)``: its commands are computed from the inputs at ``t``; the PID
state advances once per sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from dropfoot.control.pid import (
    PidState,
    continuous_gains,
    fes_window_flag,
    pid_update,
    valve_inflate_duty,
)
from dropfoot.model.backend import MATH, Ops
from dropfoot.model.gait import reference_angle
from dropfoot.model.parameters import CONTROLLERS, Parameter
from dropfoot.model.subsystems import Signal

__all__ = ["ControllerLaw", "CONTROLLER_LAWS", "CONTROLLER_INPUTS", "CONTROLLER_OUTPUTS",
           "HOST_TIMING_INPUTS", "GAIT_MODE_PARAMETER",
           "Commands", "controller_sample", "law_sample", "controller_consistency",
           "ControllerSpec", "CONTROLLER_SPECS", "HYBRID_SPEC", "FES_SPEC", "PAM_SPEC", "NONE_SPEC"]

CONTROLLER_INPUTS: tuple[Signal, ...] = (
    Signal("theta", "rad", "Measured ankle angle, dorsiflexion positive", display_unit="deg"),
    Signal("theta_dot", "rad/s", "Measured ankle angular velocity", display_unit="deg/s"),
    Signal("cycle_time", "s", "Time since the current gait cycle began"),
    Signal("pressure", "Pa", "Measured PAM pressure, gauge", display_unit="kPa"),
)
HOST_TIMING_INPUTS: tuple[Signal, ...] = (
    Signal("sensor_age", "s", "Optional: age of the measurement at the sample instant, set by a "
                              "host that measures it (the device runtime); 0 (unset) in "
                              "co-simulation"),
    Signal("last_send_delay", "s", "Optional: how long after its sample instant the last "
                                   "sample's commands were sent, set by a host that measures "
                                   "it; 0 (unset) in co-simulation"),
)
"""Inputs beyond the interface a device host sets when a controller declares them (one that
models its loop's latency: the MPC); never required, 0 where no host sets them."""
GAIT_MODE_PARAMETER = "triggered"
"""A controller parameter beyond the interface that a system sets from the gait when the FMU
declares it and it is not set: 1 for the seated, threshold-triggered cycles of §4.4, 0 for the
periodic gait (the orthosis from ``gait.triggered``, the device runtime from its cycle
source). A controller with a model of the gait (the MPC) needs to know which."""
CONTROLLER_OUTPUTS: tuple[Signal, ...] = (
    Signal("pulse_width", "us", "Stimulation pulse width command, 0..u_max"),
    Signal("valve_inflate", "1", "Duty cycle of the inflate valve over the control period"),
    Signal("valve_exhaust", "1", "Duty cycle of the exhaust valve over the control period", 1.0),
    Signal("theta_ref", "rad", "Reference ankle angle being tracked", display_unit="deg"),
)


@dataclass(frozen=True)
class ControllerLaw:
    """A controller: its parameter table and which actuators it drives."""

    name: str
    description: str
    parameters: tuple[Parameter, ...]
    uses_fes: bool
    uses_pam: bool


CONTROLLER_LAWS: dict[str, ControllerLaw] = {
    "hybrid": ControllerLaw("hybrid",
                            "Hybrid FES + PAM controller of eq. (21) (PID + valve timing)",
                            CONTROLLERS["hybrid"], True, True),
    "fes": ControllerLaw("fes", "FES-only PID controller (first 0.5 s of swing)",
                         CONTROLLERS["fes"], True, False),
    "pam": ControllerLaw("pam", "PAM-only controller: one inflation per cycle on [t_pc, t_pr)",
                         CONTROLLERS["pam"], False, True),
    "none": ControllerLaw("none", "No assistance (drop-foot baseline), PAM vented",
                          CONTROLLERS["none"], False, False),
}


CONTROLLER_NAMES: tuple[str, ...] = tuple(CONTROLLER_LAWS)
"""Our controllers, in the one order every listing uses (hybrid, fes, pam, none); the FMU of
each is ``controller_<name>.fmu``."""


@dataclass(frozen=True)
class Commands:
    """One sample's commands (the controller outputs)."""

    pulse_width: float
    valve_inflate: float
    valve_exhaust: float
    theta_ref: float


def controller_sample(law: ControllerLaw, p: Any, pid: PidState, theta: float,
                      cycle_time: float, period: float) -> tuple[Commands, PidState]:
    """Commands for the sample ``[cycle_time, cycle_time + period)`` and the next PID state.

    Outside the FES window the PID state is reset, so each swing starts without memory of the
    previous one (and without a derivative kick). The law is :func:`law_sample` on floats.
    """
    theta_ref = reference_angle(cycle_time, p.cycle_period)
    has_previous = pid.previous_error is not None
    state = (pid.integral, pid.previous_error if has_previous else 0.0, has_previous)
    (pulse, inflate, exhaust), (integral, previous, active) = law_sample(
        law, p, state, theta, theta_ref, cycle_time, period, MATH)
    next_pid = PidState(integral, previous) if active else PidState()
    return Commands(pulse, inflate, exhaust, theta_ref), next_pid


def law_sample(law: ControllerLaw, p: Any, pid: tuple, theta: Any, theta_ref: Any,
               cycle_time: Any, period: Any, ops: Ops = MATH) -> tuple[tuple, tuple]:
    """One sample of the law over any numeric backend (floats, numpy, casadi symbols).

    Parameters
    ----------
    law
        Which actuators the controller drives (structural: not a symbol).
    p
        The controller's parameters (attributes ``t_swing``, ``fes_window``, ``cycle_period``,
        ``u_max``, ``pid_form``, ``kp``, ``ki``, ``kd``, ``ki_sample``, ``kd_sample``,
        ``valve_origin``, ``t_pc``, ``t_pr`` as the law needs them).
    pid
        ``(integral, previous_error, has_previous)``, see :func:`~dropfoot.control.pid.pid_update`.
    theta, theta_ref, cycle_time, period
        Measured and reference angle [rad] at the sample, its time in the cycle and the sample
        period [s].

    Returns
    -------
    ((pulse_width, valve_inflate, valve_exhaust), next pid)
        The next PID state is reset (zeros, no previous) outside the FES window.
    """
    pulse: Any = 0.0
    next_pid: tuple = (0.0, 0.0, 0.0)
    if law.uses_fes:
        active = fes_window_flag(cycle_time, p.t_swing, p.fes_window, p.cycle_period, ops)
        error_deg = (theta_ref - theta) * (180.0 / math.pi)
        ki, kd = continuous_gains(p.pid_form, p.ki, p.kd, p.ki_sample, p.kd_sample, period, ops)
        u, integral = pid_update(error_deg, period, p.kp, ki, kd, pid[0], pid[1], pid[2],
                                 0.0, p.u_max, ops)
        pulse = ops.if_else(active, u, 0.0)
        next_pid = (ops.if_else(active, integral, 0.0), ops.if_else(active, error_deg, 0.0),
                    active)
    inflate: Any
    exhaust: Any
    if law.uses_pam:
        inflate = valve_inflate_duty(cycle_time, cycle_time + period, p.t_pc, p.t_pr,
                                     p.valve_origin, p.t_swing, p.cycle_period, ops)
        exhaust = 1.0 - inflate
    else:
        inflate, exhaust = 0.0, 1.0
    return (pulse, inflate, exhaust), next_pid


def controller_consistency(p: Any) -> list[str]:
    """Problems between controller parameters that single ranges cannot express."""
    problems = []
    if not p.t_swing < p.cycle_period:
        problems.append(f"parameter 't_swing' = {p.t_swing!r} s: allowed 0 < t_swing < "
                        f"cycle_period ({p.cycle_period!r} s)")
    t_pc, t_pr = getattr(p, "t_pc", None), getattr(p, "t_pr", None)
    if t_pc is not None and t_pr is not None and t_pc > t_pr:
        # Table 5's N/A cells: exhausting before inflating is not a valve timing of eq. (21).
        problems.append(f"parameter 't_pc' = {t_pc!r} s is after 't_pr' = {t_pr!r} s: allowed "
                        f"t_pc <= t_pr (the PAM inflates before it exhausts; equal: no "
                        f"inflation)")
    if t_pc is not None and t_pr is not None and getattr(p, "valve_origin", 0.0) == 1.0:
        # From toe-off the window wraps the cycle once: it must fit in one cycle.
        if not t_pr - t_pc <= p.cycle_period:
            problems.append(f"parameters 't_pr' - 't_pc' = {t_pr - t_pc!r} s with "
                            f"'valve_origin' = 1: allowed t_pr - t_pc <= cycle_period "
                            f"({p.cycle_period!r} s; inflation within one cycle)")
        if not t_pc <= p.cycle_period:
            problems.append(f"parameter 't_pc' = {t_pc!r} s with 'valve_origin' = 1: allowed "
                            f"t_pc <= cycle_period ({p.cycle_period!r} s)")
    return problems


@dataclass(frozen=True)
class ControllerSpec:
    """FMI interface of one controller FMU (same attributes as a Subsystem)."""

    law: ControllerLaw
    inputs: tuple[Signal, ...] = CONTROLLER_INPUTS
    outputs: tuple[Signal, ...] = CONTROLLER_OUTPUTS
    states: tuple[Signal, ...] = (
        Signal("pid_integral", "1", "Integral of the tracking error [deg.s]"),
        Signal("pid_previous_error", "1", "Tracking error at the previous sample [deg]"),
        Signal("pid_has_previous", "1", "1 once the PID has a previous sample in this window"),
        Signal("time", "s", "FMU time: end of the last step (the start time before any step)"),
        Signal("last_sample", "1", "Index k of the last sample taken, at t = k sample_period"),
        Signal("held_pulse_width", "us", "Pulse width of the last sample taken (held)"),
        Signal("held_valve_inflate", "1", "Inflate duty of the last sample taken (held)"),
        Signal("held_valve_exhaust", "1", "Exhaust duty of the last sample taken (held)", 1.0),
        Signal("held_theta_ref", "rad", "Reference angle of the last sample taken (held)",
               display_unit="deg"),
    )

    @property
    def name(self) -> str:
        return f"controller_{self.law.name}"

    @property
    def description(self) -> str:
        return self.law.description

    @property
    def parameters(self) -> tuple[Parameter, ...]:
        return self.law.parameters

    def direct_dependencies(self) -> dict[str, tuple[str, ...]]:
        """Commands follow the inputs of the sample: every output depends on them all."""
        every = tuple(s.name for s in self.inputs)
        return {s.name: every for s in self.outputs}


CONTROLLER_SPECS: dict[str, ControllerSpec] = {n: ControllerSpec(law)
                                               for n, law in CONTROLLER_LAWS.items()}
HYBRID_SPEC, FES_SPEC, PAM_SPEC, NONE_SPEC = (CONTROLLER_SPECS[n] for n in
                                              ("hybrid", "fes", "pam", "none"))
