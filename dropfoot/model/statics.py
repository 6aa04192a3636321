"""Static torque balance of the ankle and the PAM sizing check of Section 4.1.

The static balance is eq. (9) at rest: passive elastic moment + foot gravity + PAM torque
(eqs. 2, 3, 10 at zero velocity, so no friction) + any external torque = 0.

Sizing (Section 4.1): "l0 and r0 were calculated to satisfy -15° < θ < 5° for 0 < p < 600 kPa".
With ``l0`` fixed by the attachment geometry at ``theta0``, the radius decides the torque. A PAM
cannot push and its force is proportional to pressure, so at p = 0 the foot hangs where the
patient's passive moment and gravity put it, whatever the radius. We read the requirement as:
every angle of the band [-15°, 5°] is a static equilibrium for some pressure in [0, p_max], i.e.
``θ_eq(0) <= -15°`` (the drop-foot ankle hangs below the band unassisted) and
``θ_eq(p_max) >= 5°`` (full pressure lifts the foot to the top of the band), with the PAM still
contracting (``ε < ε_max``) at 5°. ``θ_eq(p)`` rises monotonically with ``p`` and ``r0``.

The narrower reading, that the whole pressure range maps inside the band, agrees with this one
only at its edges. With the default (knee-flexed) ankle, ``θ_eq(0)`` = -17.5° is the patient's
and no PAM changes it; the PAM geometry is chosen so that ``θ_eq(p_max)`` = +5.0°, the band's
top and no further, which makes the paper's 4.5 mm the minimal radius
(``tests/model/test_plausible_plant.py``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable

import numpy as np
from scipy.optimize import brentq

from dropfoot.model.backend import MATH
from dropfoot.model.equations import ankle, pam
from dropfoot.model.parameters import ANKLE, PAM_VALVE, PRESSURE_LIMITS_PA, make_params

__all__ = ["static_equilibrium", "pam_static_torque", "SizingCheck", "check_pam_size",
           "minimal_pam_radius", "equilibrium_curve", "BAND_LOW", "BAND_HIGH", "P_MAX"]

BAND_LOW = math.radians(-15.0)
"""Lower edge of the §4.1 angle band [rad]."""
BAND_HIGH = math.radians(5.0)
"""Upper edge of the §4.1 angle band [rad]."""
P_MAX = PRESSURE_LIMITS_PA[1]
"""Pressure limit of eq. (18) and §4.1 [Pa, gauge]."""
_SEARCH = (math.radians(-80.0), math.radians(60.0))
"""Bracket for equilibrium angles: well inside the anatomical range."""


def static_equilibrium(p_ankle: SimpleNamespace,
                       torque: Callable[[float], float] = lambda theta: 0.0) -> float:
    """Ankle angle [rad] where passive + gravity + ``torque(theta)`` moments balance.

    The passive moment is strictly decreasing and dominates at the bracket ends, so the root is
    bracketed and unique for the torques met here (PAM torque decreases with dorsiflexion).

    Raises
    ------
    ValueError
        If the net moment does not change sign over -80..60 deg (no equilibrium in range).
    """
    def total(theta: float) -> float:
        return (ankle.passive_moment(theta, p_ankle, MATH)
                + ankle.gravity_moment(theta, p_ankle, MATH)
                + torque(theta))

    try:
        low, high = total(_SEARCH[0]), total(_SEARCH[1])
    except OverflowError:
        raise ValueError("the ankle's moments overflow within -80..60 deg (check the passive "
                         "moment parameters)") from None
    if not (low > 0.0 > high):
        raise ValueError(
            f"no static equilibrium between {math.degrees(_SEARCH[0]):.0f} and "
            f"{math.degrees(_SEARCH[1]):.0f} deg: the net moment is {low:.3g} N.m at the lower "
            f"and {high:.3g} N.m at the upper end (check the ankle parameters)")
    return brentq(total, *_SEARCH, xtol=1e-12)


def pam_static_torque(theta: float, pressure: float, p_pam: SimpleNamespace) -> float:
    """PAM torque at rest [N.m]: eq. (2) force at the eq. (3) strain times the eq. (10) arm."""
    eps = pam.strain(theta, p_pam, MATH)
    force = pam.pam_force(eps, 0.0, pressure, p_pam, MATH)
    return force * pam.moment_arm(theta, p_pam, MATH)


def _pam_torque_at(pressure: float, p_pam: SimpleNamespace) -> Callable[[float], float]:
    """``theta -> pam_static_torque(theta, pressure, p_pam)``."""
    def torque(theta: float) -> float:
        return pam_static_torque(theta, pressure, p_pam)

    return torque


@dataclass(frozen=True)
class SizingCheck:
    """Outcome of the §4.1 check for one PAM radius."""

    r0: float
    theta_unassisted: float
    """Equilibrium at p = 0 [rad]."""
    theta_full: float
    """Equilibrium at p_max [rad]."""
    strain_at_top: float
    """PAM contraction at the band's top angle [1]."""
    strain_max: float
    """Contraction at which the PAM force vanishes [1]."""

    @property
    def satisfied(self) -> bool:
        """True when the whole band [-15°, 5°] is reachable with 0 <= p <= p_max."""
        return (self.theta_unassisted <= BAND_LOW and self.theta_full >= BAND_HIGH
                and self.strain_at_top < self.strain_max)

    def describe(self) -> str:
        """One line for the CLI."""
        verdict = "satisfies" if self.satisfied else "does NOT satisfy"
        return (f"r0 = {self.r0 * 1e3:.2f} mm {verdict} -15 <= theta <= 5 deg over 0..600 kPa: "
                f"theta_eq(0) = {math.degrees(self.theta_unassisted):.1f} deg, "
                f"theta_eq(600 kPa) = {math.degrees(self.theta_full):.1f} deg, "
                f"strain at 5 deg = {self.strain_at_top:.3f} (max {self.strain_max:.3f})")


def check_pam_size(r0: float | None = None, pam_overrides: dict | None = None,
                   ankle_overrides: dict | None = None, p_max: float = P_MAX) -> SizingCheck:
    """Check the §4.1 requirement for a PAM radius (default: the parameter table's ``r0``).

    Parameters
    ----------
    r0
        PAM radius [m]; ``None`` keeps the default or the value in ``pam_overrides``.
    pam_overrides, ankle_overrides
        Parameter overrides of the PAM and the patient's ankle.
    p_max
        Highest gauge pressure allowed [Pa].
    """
    overrides = dict(pam_overrides or {})
    if r0 is not None:
        overrides["r0"] = r0
    p_pam = make_params(PAM_VALVE, overrides)
    p_ankle = make_params(ANKLE, ankle_overrides)
    return SizingCheck(
        r0=p_pam.r0,
        theta_unassisted=static_equilibrium(p_ankle),
        theta_full=static_equilibrium(p_ankle, lambda th: pam_static_torque(th, p_max, p_pam)),
        strain_at_top=pam.strain(BAND_HIGH, p_pam, MATH),
        strain_max=pam.max_strain(p_pam, MATH),
    )


def minimal_pam_radius(pam_overrides: dict | None = None, ankle_overrides: dict | None = None,
                       p_max: float = P_MAX, r_range: tuple[float, float] = (1e-3, 2e-2)) -> float:
    """Smallest radius [m] that satisfies :func:`check_pam_size` (bisection on ``θ_eq(p_max)``).

    Raises
    ------
    ValueError
        If even the largest radius of ``r_range`` cannot lift the foot to 5°, or the band's
        lower edge is not met unassisted (no radius changes that).
    """
    def lift(r: float) -> float:
        return check_pam_size(r, pam_overrides, ankle_overrides, p_max).theta_full - BAND_HIGH

    top = check_pam_size(r_range[1], pam_overrides, ankle_overrides, p_max)
    if not top.satisfied:
        raise ValueError(f"no radius up to {r_range[1] * 1e3:g} mm satisfies the band: "
                         + top.describe())
    if lift(r_range[0]) >= 0:
        return r_range[0]
    return brentq(lift, *r_range, xtol=1e-7)


def equilibrium_curve(pressures: np.ndarray, pam_overrides: dict | None = None,
                      ankle_overrides: dict | None = None) -> np.ndarray:
    """Static equilibrium angle [rad] for each gauge pressure [Pa] (for plots and tests)."""
    p_pam = make_params(PAM_VALVE, pam_overrides)
    p_ankle = make_params(ANKLE, ankle_overrides)
    return np.array([static_equilibrium(p_ankle, _pam_torque_at(pr, p_pam))
                     for pr in pressures])
