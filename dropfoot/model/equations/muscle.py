"""Electrically stimulated tibialis anterior: Hammerstein model with fatigue (Section 2.1.1).

Signal path (Fig. 3 of the paper): pulse width ``u`` -> recruitment ``w = h_IRC(u)`` ->
fatigued recruitment ``w_f = f_it * w`` -> linear activation dynamics ``G(s)`` -> activation ``a``
-> force ``F_max a f_FL(theta) f_FV(theta_dot)`` -> torque through the constant moment arm.

Correction of eq. (1) (and of its rearrangement (16)): as printed the recovery term carries a minus
sign, so fitness could never recover; Riener & Fuhr (1998), the model's source, has a plus::

    df/dt = (f_min - f) lambda w / tau_fat + (1 - f)(1 - lambda w) / tau_rec

Eq. (16) divides by ``w`` (singular at ``w = 0``); we integrate ``f`` directly and never form it.
"""
from __future__ import annotations

from typing import Any

from dropfoot.model.backend import Ops
from dropfoot.model.equations.smooth import smooth_ramp01

__all__ = [
    "recruitment",
    "fatigue_rate",
    "fatigue_steady_state",
    "fatigue_decay",
    "fatigue_drive",
    "activation_acceleration",
    "force_length_factor",
    "force_velocity_factor",
    "fes_torque",
]


def recruitment(u: Any, p: Any, ops: Ops) -> Any:
    """Isometric recruitment curve ``h_IRC(u)`` in [0, 1].

    Piecewise linear between ``u_threshold`` and ``u_saturation`` [us], with C1 corners of width
    ``u_corner`` inside that range: exactly 0 below threshold (no spurious fatigue without
    stimulation) and exactly 1 above saturation.
    """
    span = p.u_saturation - p.u_threshold
    return smooth_ramp01((u - p.u_threshold) / span, p.u_corner / span, ops)


def fatigue_rate(fitness: Any, w: Any, p: Any) -> Any:
    """Rate of change of fitness ``f_it``, eq. (1) with the recovery sign corrected [1/s]."""
    drive = p.lambda_f * w
    return (p.f_min - fitness) * drive / p.tau_fat + (1.0 - fitness) * (1.0 - drive) / p.tau_rec


def fatigue_decay(w: Any, p: Any) -> Any:
    """Eq. (1) under constant recruitment ``w`` is linear in the fitness,
    ``df/dt = fatigue_drive(w, p) - fatigue_decay(w, p) * f``: this is the coefficient of ``f``,
    ``lambda w / tau_fat + (1 - lambda w) / tau_rec`` [1/s] (the terms of :func:`fatigue_rate`).
    """
    return p.lambda_f * w / p.tau_fat + (1.0 - p.lambda_f * w) / p.tau_rec


def fatigue_drive(w: Any, p: Any) -> Any:
    """The constant term of eq. (1)'s linear form (see :func:`fatigue_decay`),
    ``f_min lambda w / tau_fat + (1 - lambda w) / tau_rec`` [1/s]."""
    return p.f_min * (p.lambda_f * w / p.tau_fat) + (1.0 - p.lambda_f * w) / p.tau_rec


def fatigue_steady_state(w: Any, p: Any) -> Any:
    """Fitness at which eq. (1) is stationary under constant recruitment ``w`` (closed form)."""
    return fatigue_drive(w, p) / fatigue_decay(w, p)


def activation_acceleration(a: Any, a_rate: Any, w_f: Any, p: Any) -> Any:
    """Second derivative of activation: ``G(s) = omega_n² / (s² + 2 zeta omega_n s + omega_n²)``."""
    wn = p.omega_n
    return wn * wn * (w_f - a) - 2.0 * p.zeta * wn * a_rate


def force_length_factor(theta: Any, p: Any, ops: Ops) -> Any:
    """Force-length factor ``f_FL(theta)``: ``1 - fl_weight (1 - exp(-((theta - opt)/width)²))``.

    Identity when ``fl_weight = 0`` (the default, following Section 4.2).
    """
    x = (theta - p.fl_theta_opt) / p.fl_width
    return 1.0 - p.fl_weight * (1.0 - ops.exp(-x * x))


def force_velocity_factor(theta_dot: Any, p: Any, ops: Ops) -> Any:
    """Force-velocity factor ``f_FV(theta_dot)``: ``1 - fv_weight tanh(theta_dot / fv_omega)``.

    Dorsiflexion (``theta_dot > 0``) shortens the TA, which lowers its force (Hill); lengthening
    raises it. Identity when ``fv_weight = 0`` (the default, Section 4.2).
    """
    return 1.0 - p.fv_weight * ops.tanh(theta_dot / p.fv_omega)


def fes_torque(activation: Any, theta: Any, theta_dot: Any, p: Any, ops: Ops) -> Any:
    """Dorsiflexing FES torque ``M_u f_u`` [N.m] (eq. 14 times the activation)."""
    return (p.moment_arm * p.force_max * activation * force_length_factor(theta, p, ops)
            * force_velocity_factor(theta_dot, p, ops))
