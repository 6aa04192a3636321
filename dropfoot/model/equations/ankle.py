"""Ankle rigid-body dynamics: eq. (9) with ``q = theta`` (dorsiflexion positive).

``I θ̈ = τ_fes + τ_pam + τ_ext + M_passive(θ) + M_gravity(θ) - b θ̇ - F_s sgn(θ̇)``

* ``B(q) = I``, no Coriolis term for one degree of freedom; ``J(q) h = τ_ext``.
* ``g_FL``: passive elastic moment of Riener & Edrich (1999) in its dorsiflexion-positive form,
  ``exp(a1 - b1 θ + k1 φK) - exp(a2 + b2 θ - k2 φK) + c`` (θ and the constant knee flexion φK
  in rad; the published slopes are per degree).
* ``g(q)``: gravity of the foot with the shank vertical (as in swing; assumed for all uses),
  ``-m g d cos θ`` (plantarflexing).
* ``g_FV`` and ``F_d``: viscous damping ``b θ̇``; ``F_s sgn(θ̇)`` regularised with tanh.

A drop-foot patient has no volitional dorsiflexion, so no muscle torque appears besides FES.
"""
from __future__ import annotations

from typing import Any

from dropfoot.model.backend import Ops
from dropfoot.model.equations.smooth import smooth_sign

__all__ = ["passive_moment", "gravity_moment", "dissipative_moment", "angular_acceleration"]


def passive_moment(theta: Any, p: Any, ops: Ops) -> Any:
    """Passive elastic moment of the ankle [N.m], positive dorsiflexing.

    ``exp(a1 - b1 θ + k1 φK) - exp(a2 + b2 θ - k2 φK) + c`` with the knee flexion
    ``φK = p.knee_flexion`` [rad]: flexing the knee slackens the gastrocnemius, which crosses
    both joints, so the dorsiflexion-resisting term shrinks (Riener & Edrich 1999). With
    ``knee_flexion = 0`` this is exactly the knee-extended law.
    """
    knee = p.knee_flexion
    return ops.exp(p.passive_a1 - p.passive_b1 * theta + p.passive_k1 * knee) - ops.exp(
        p.passive_a2 + p.passive_b2 * theta - p.passive_k2 * knee) + p.passive_c


def gravity_moment(theta: Any, p: Any, ops: Ops) -> Any:
    """Moment of the foot's weight about the ankle with a vertical shank [N.m]."""
    return -p.foot_mass * p.gravity * p.com_distance * ops.cos(theta)


def dissipative_moment(theta_dot: Any, p: Any, ops: Ops) -> Any:
    """Viscous damping plus regularised static friction [N.m], opposing ``theta_dot``."""
    return -p.damping * theta_dot - p.friction_static * smooth_sign(theta_dot, p.omega_eps, ops)


def angular_acceleration(theta: Any, theta_dot: Any, torque_applied: Any, p: Any,
                         ops: Ops) -> Any:
    """``θ̈`` of eq. (9) [rad/s²] for the sum of FES, PAM and external torques [N.m]."""
    total = (torque_applied + passive_moment(theta, p, ops) + gravity_moment(theta, p, ops)
             + dissipative_moment(theta_dot, p, ops))
    return total / p.inertia
