"""Pneumatic artificial muscle mechanics: eqs. (2)-(6), (10)-(11) with their corrections.

Geometry (Fig. 1b): the PAM runs from a shank anchor at ``l_s`` above the ankle axis to a foot
anchor at ``l_f`` in front of it. With dorsiflexion ``theta`` the shank-foot angle is 90° - theta,
so by the law of cosines the anchor distance is ``x(theta) = sqrt(l_s² + l_f² - 2 l_s l_f sin θ)``.
An anterior PAM therefore shortens in dorsiflexion: eq. (3)'s minus sign is right and eq. (11)'s
plus is a misprint (we use one ``x(theta)`` for both).

Corrections (documented in ``docs/equations.md``):

* (5) as printed, ``sqrt(1 - cos²α0)`` is ``sin α0`` and cancels the numerator. The contact
  surface of Tondu & Lopez (2000) is
  ``S = 2π r0 l0 (1 - kε) sqrt(1 - cos²α0 (1 - kε)²) / sin α0``.
* (6) as printed the friction factor grows without bound with velocity. A Stribeck law decays from
  the static to the kinetic coefficient: ``f = f_k + (f_s - f_k) exp(-|ż| / ż_s)``, ``f_s >= f_k``.
* (13) uses ``sgn(z)``: friction opposes motion, so it is ``sgn(ż)``, and the pressure multiplies
  both the static and the friction term, as in (4).
* The PAM cannot push: its net force is clamped at 0 (beyond ``ε_max`` the braid goes slack).
"""
from __future__ import annotations

import math
from typing import Any

from dropfoot.model.backend import Ops
from dropfoot.model.equations.smooth import smooth_pos, smooth_sign

__all__ = [
    "anchor_distance",
    "strain",
    "strain_rate",
    "moment_arm",
    "max_strain",
    "static_force",
    "contact_surface",
    "friction_coefficient",
    "pam_force",
]

SQRT3 = math.sqrt(3.0)


def anchor_distance(theta: Any, p: Any, ops: Ops) -> Any:
    """Distance between the PAM's anchors ``x(theta)`` [m].

    Eq. 3's square roots, eq. 11 corrected.
    """
    return ops.sqrt(p.l_s * p.l_s + p.l_f * p.l_f - 2.0 * p.l_s * p.l_f * ops.sin(theta))


def strain(theta: Any, p: Any, ops: Ops) -> Any:
    """Contraction ratio ``ε`` of eq. (3): positive when the PAM is shorter than at ``theta0``."""
    return (anchor_distance(p.theta0, p, ops) - anchor_distance(theta, p, ops)) / p.l0


def strain_rate(theta: Any, theta_dot: Any, p: Any, ops: Ops) -> Any:
    """Time derivative of eq. (3): ``dε/dt = (l_s l_f cos θ / x) θ̇ / l0`` [1/s]."""
    return p.l_s * p.l_f * ops.cos(theta) / anchor_distance(theta, p, ops) * theta_dot / p.l0


def moment_arm(theta: Any, p: Any, ops: Ops) -> Any:
    """PAM moment arm about the ankle, eq. (10) with ``x(theta)`` from eq. (3) [m].

    ``l_s sin(arccos((l_s² + x² - l_f²) / (2 l_s x)))``, written as in (10) without the
    trigonometric round trip. It equals ``-dx/dθ`` (virtual work), which the tests check.
    """
    x = anchor_distance(theta, p, ops)
    c = (p.l_s * p.l_s + x * x - p.l_f * p.l_f) / (2.0 * x)
    return ops.sqrt(ops.fmax(p.l_s * p.l_s - c * c, 0.0 * c))


def max_strain(p: Any, ops: Ops) -> Any:
    """Contraction at which eq. (2) vanishes: ``ε_max = (1 - 1/(√3 cos α0)) / k``."""
    return (1.0 - 1.0 / (SQRT3 * ops.cos(p.alpha0))) / p.k_shape


def static_force(eps: Any, pressure: Any, p: Any, ops: Ops) -> Any:
    """Static PAM force, eq. (2) [N]; ``pressure`` is gauge [Pa]. Negative beyond ``ε_max``."""
    c = 1.0 - p.k_shape * eps
    tan_a = ops.tan(p.alpha0)
    sin_a = ops.sin(p.alpha0)
    return math.pi * p.r0 * p.r0 * pressure * (3.0 * c * c / (tan_a * tan_a)
                                               - 1.0 / (sin_a * sin_a))


def contact_surface(eps: Any, p: Any, ops: Ops) -> Any:
    """Thread contact surface ``S_contact`` [m²], eq. (5) corrected (Tondu & Lopez 2000)."""
    c = 1.0 - p.k_shape * eps
    cos_a = ops.cos(p.alpha0)
    inner = ops.fmax(1.0 - cos_a * cos_a * c * c, 0.0 * c)
    return 2.0 * math.pi * p.r0 * p.l0 * c * ops.sqrt(inner) / ops.sin(p.alpha0)


def friction_coefficient(z_dot: Any, p: Any, ops: Ops) -> Any:
    """Stribeck friction factor, eq. (6) corrected: decays from ``f_s`` to ``f_k`` with ``|ż|``.

    ``|ż|`` is taken as ``ż tanh(ż / zdot_eps)``, smooth and even.
    """
    speed = z_dot * smooth_sign(z_dot, p.zdot_eps, ops)
    return p.f_k + (p.f_s - p.f_k) * ops.exp(-speed / p.zdot_s)


def pam_force(eps: Any, z_dot: Any, pressure: Any, p: Any, ops: Ops) -> Any:
    """Dynamic PAM force, eq. (4) with (5)-(6) corrected, clamped at 0 (cannot push) [N].

    ``pressure`` is gauge [Pa]; ``z_dot = l0 dε/dt`` is the contraction velocity [m/s].
    """
    friction = (friction_coefficient(z_dot, p, ops) * p.contact_fraction
                * contact_surface(eps, p, ops) * pressure * smooth_sign(z_dot, p.zdot_eps, ops))
    return smooth_pos(static_force(eps, pressure, p, ops) - friction, p.force_corner, ops)
