"""Static torque balance and the Section 4.1 PAM sizing check (dropfoot.model.statics).

Numbers used here come from the paper (9 mm PAM diameter, the -15..5 deg band, 600 kPa) or from
the parameter tables; every other expectation is a physical property (monotonicity, balance,
proportionality) that the code could violate.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from dropfoot.model.backend import MATH
from dropfoot.model.equations import ankle, pam
from dropfoot.model.parameters import (
    ANKLE,
    PAM_VALVE,
    ParameterError,
    defaults,
    make_params,
)
from dropfoot.model.statics import (
    BAND_HIGH,
    BAND_LOW,
    P_MAX,
    check_pam_size,
    equilibrium_curve,
    minimal_pam_radius,
    pam_static_torque,
    static_equilibrium,
)

BAND_ANGLES = np.radians(np.linspace(-15.0, 5.0, 41))


@pytest.fixture(scope="module")
def p_ankle():
    return make_params(ANKLE)


@pytest.fixture(scope="module")
def p_pam():
    return make_params(PAM_VALVE)


def passive_plus_gravity(theta, p):
    return ankle.passive_moment(theta, p, MATH) + ankle.gravity_moment(theta, p, MATH)


# ------------------------------------------------------------------------------ paper constants
def test_band_and_pressure_limit_are_those_of_section_4_1():
    assert BAND_LOW == pytest.approx(math.radians(-15.0))
    assert BAND_HIGH == pytest.approx(math.radians(5.0))
    assert P_MAX == pytest.approx(600e3)


def test_default_radius_is_the_papers_9_mm_diameter():
    assert defaults(PAM_VALVE)["r0"] == pytest.approx(9e-3 / 2)
    assert check_pam_size().r0 == pytest.approx(9e-3 / 2)


# ------------------------------------------------------------------------------- sizing check
def test_default_radius_satisfies_the_band():
    check = check_pam_size()
    assert check.satisfied, check.describe()
    assert check.theta_unassisted <= BAND_LOW
    assert check.theta_full >= BAND_HIGH
    assert check.strain_at_top < check.strain_max
    assert "satisfies" in check.describe() and "NOT" not in check.describe()


def test_default_radius_reaches_every_band_angle_with_some_pressure(p_ankle, p_pam):
    """Independent of static_equilibrium: at each band angle the moment balance changes sign
    between p = 0 and p = p_max, so (torque increasing in p) some pressure in [0, p_max] holds
    the foot there."""
    for theta in BAND_ANGLES:
        unassisted = passive_plus_gravity(theta, p_ankle)
        full = unassisted + pam_static_torque(theta, P_MAX, p_pam)
        assert unassisted <= 0.0, f"foot would rise unaided at {math.degrees(theta):.1f} deg"
        assert full >= 0.0, f"600 kPa cannot hold {math.degrees(theta):.1f} deg"


def test_undersized_radius_fails_the_band(p_ankle):
    check = check_pam_size(2e-3)
    assert not check.satisfied
    assert check.theta_full < BAND_HIGH
    assert "does NOT satisfy" in check.describe()
    # ... and independently: 600 kPa cannot hold the foot at the top of the band.
    p_small = make_params(PAM_VALVE, {"r0": 2e-3})
    assert passive_plus_gravity(BAND_HIGH, p_ankle) + pam_static_torque(BAND_HIGH, P_MAX,
                                                                       p_small) < 0.0


def test_unassisted_angle_does_not_depend_on_radius():
    """At p = 0 a PAM exerts no force, so the hanging angle is the same for any radius."""
    hanging = [check_pam_size(r).theta_unassisted for r in (2e-3, 4.5e-3, 10e-3)]
    assert hanging == pytest.approx([hanging[0]] * 3, abs=1e-12)


def test_minimal_radius_lies_between_undersized_and_default_and_is_tight():
    r_min = minimal_pam_radius()
    assert 2e-3 < r_min <= 4.5e-3
    assert check_pam_size(r_min * 1.001).satisfied
    assert not check_pam_size(r_min * 0.99).satisfied
    # At the minimal radius full pressure lifts the foot exactly to the top of the band.
    assert check_pam_size(r_min).theta_full == pytest.approx(BAND_HIGH, abs=1e-5)


def test_heavier_foot_needs_a_larger_pam():
    light = minimal_pam_radius()
    heavy = minimal_pam_radius(ankle_overrides={"foot_mass": 1.5 * defaults(ANKLE)["foot_mass"]})
    assert heavy > light


def test_minimal_radius_raises_when_no_radius_can_meet_the_lower_edge(p_ankle):
    """If the unassisted foot already hangs above -15 deg, no radius changes that (p = 0)."""
    # passive_c shifts the passive moment uniformly: pick it so the balance at -15 deg is positive.
    c_needed = p_ankle.passive_c - passive_plus_gravity(BAND_LOW, p_ankle)
    overrides = {"passive_c": c_needed + 1.0}
    assert check_pam_size(ankle_overrides=overrides).theta_unassisted > BAND_LOW
    assert not check_pam_size(20e-3, ankle_overrides=overrides).satisfied
    with pytest.raises(ValueError):
        minimal_pam_radius(ankle_overrides=overrides)


def test_check_rejects_out_of_range_radius():
    with pytest.raises(ParameterError, match="r0"):
        check_pam_size(-1e-3)
    with pytest.raises(ParameterError, match="nope"):
        check_pam_size(pam_overrides={"nope": 1.0})


# ------------------------------------------------------------------------- equilibrium curves
def test_equilibrium_rises_monotonically_with_pressure():
    pressures = np.linspace(0.0, P_MAX, 13)
    curve = equilibrium_curve(pressures)
    assert np.all(np.diff(curve) > 0.0), np.degrees(curve)
    check = check_pam_size()
    assert curve[0] == pytest.approx(check.theta_unassisted, abs=1e-10)
    assert curve[-1] == pytest.approx(check.theta_full, abs=1e-10)


def test_equilibrium_rises_monotonically_with_radius():
    radii = np.array([2.0, 3.0, 4.0, 4.5, 6.0, 8.0, 12.0]) * 1e-3
    full = [check_pam_size(r).theta_full for r in radii]
    assert np.all(np.diff(full) > 0.0), np.degrees(full)
    at_half = [equilibrium_curve(np.array([P_MAX / 2]), {"r0": r})[0] for r in radii]
    assert np.all(np.diff(at_half) > 0.0)


@pytest.mark.parametrize("extra", [0.0, 2.0, -1.0, "pam300", "pam600"])
def test_static_equilibrium_zeroes_the_moment_balance(p_ankle, p_pam, extra):
    if extra == "pam300":
        torque = lambda th: pam_static_torque(th, 300e3, p_pam)  # noqa: E731
    elif extra == "pam600":
        torque = lambda th: pam_static_torque(th, 600e3, p_pam)  # noqa: E731
    else:
        torque = lambda th, c=extra: c  # noqa: E731
    theta = static_equilibrium(p_ankle, torque)

    def total(th):
        return passive_plus_gravity(th, p_ankle) + torque(th)

    assert abs(total(theta)) < 1e-8
    # A stable equilibrium: the net moment pushes back from either side.
    assert total(theta - 1e-3) > 0.0 > total(theta + 1e-3)
    assert math.radians(-80) < theta < math.radians(60)


def test_external_dorsiflexing_torque_raises_the_equilibrium(p_ankle):
    angles = [static_equilibrium(p_ankle, lambda th, c=c: c) for c in (-1.0, 0.0, 1.0, 3.0)]
    assert np.all(np.diff(angles) > 0.0)


# --------------------------------------------------------------------------------- PAM torque
@pytest.mark.parametrize("theta", BAND_ANGLES[::5])
def test_pam_torque_is_zero_without_pressure(p_pam, theta):
    assert pam_static_torque(theta, 0.0, p_pam) == 0.0


def test_pam_torque_is_proportional_to_pressure_above_force_corner(p_pam):
    checked = 0
    for theta in np.radians(np.linspace(-25.0, 20.0, 19)):
        eps = pam.strain(theta, p_pam, MATH)
        p1 = 100e3
        if pam.pam_force(eps, 0.0, p1, p_pam, MATH) <= p_pam.force_corner:
            continue
        t1 = pam_static_torque(theta, p1, p_pam)
        assert t1 > 0.0
        for k in (1.5, 3.0, 6.0):
            assert pam_static_torque(theta, k * p1, p_pam) == pytest.approx(k * t1, rel=1e-12)
        checked += 1
    assert checked >= 10, "too few angles with the force above force_corner"


def test_pam_torque_scales_with_radius_squared(p_pam):
    """Eq. (2): force (hence torque at fixed angle) is proportional to r0^2."""
    p_big = make_params(PAM_VALVE, {"r0": 2 * p_pam.r0})
    for theta in BAND_ANGLES[::8]:
        assert pam_static_torque(theta, P_MAX, p_big) == pytest.approx(
            4.0 * pam_static_torque(theta, P_MAX, p_pam), rel=1e-12)


def test_pam_never_pushes(p_pam):
    """Torque >= 0 at every angle, and exactly 0 beyond the maximal contraction."""
    thetas = np.radians(np.linspace(-80.0, 60.0, 141))
    torques = [pam_static_torque(th, P_MAX, p_pam) for th in thetas]
    assert min(torques) >= 0.0
    eps_max = pam.max_strain(p_pam, MATH)
    beyond = [th for th in thetas if pam.strain(th, p_pam, MATH) > eps_max + 1e-3]
    assert beyond, "grid never passes the maximal contraction"
    assert all(pam_static_torque(th, P_MAX, p_pam) == 0.0 for th in beyond)


# ---------------------------------------------------------------------------- patient's ankle
def test_heavier_foot_hangs_lower():
    m = defaults(ANKLE)["foot_mass"]
    hanging = [check_pam_size(ankle_overrides={"foot_mass": f * m}).theta_unassisted
               for f in (0.5, 1.0, 1.5, 2.0)]
    assert np.all(np.diff(hanging) < 0.0), np.degrees(hanging)


def test_longer_lever_hangs_lower():
    d = defaults(ANKLE)["com_distance"]
    assert (check_pam_size(ankle_overrides={"com_distance": 1.3 * d}).theta_unassisted
            < check_pam_size().theta_unassisted)


def test_larger_passive_offset_hangs_higher():
    c = defaults(ANKLE)["passive_c"]
    assert (check_pam_size(ankle_overrides={"passive_c": c + 1.0}).theta_unassisted
            > check_pam_size().theta_unassisted)


@pytest.mark.parametrize("override", [{"foot_mass": 0.0}, {"gravity": 0.0}])
def test_weightless_foot_rests_where_the_passive_moment_vanishes(override):
    p = make_params(ANKLE, override)
    theta = check_pam_size(ankle_overrides=override).theta_unassisted
    expected = brentq(lambda th: ankle.passive_moment(th, p, MATH), -1.3, 1.0, xtol=1e-13)
    assert theta == pytest.approx(expected, abs=1e-9)
    # Gravity plantarflexes, so the real foot hangs below this.
    assert check_pam_size().theta_unassisted < theta
