"""Property tests of the PAM mechanics (dropfoot.model.equations.pam): eqs. (2)-(6), (10)-(11)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import pam
from dropfoot.model.parameters import PAM_VALVE, make_params

DEG = math.pi / 180.0
THETA = np.linspace(-40.0, 40.0, 81) * DEG
"""Physiological ankle range (dorsiflexion positive) used for the geometry tests."""


@pytest.fixture
def p():
    return make_params(PAM_VALVE)


def _eq2(eps, pressure, p):
    """Eq. (2) written out independently: pi r0² p (3 (1 - k eps)² / tan² a0 - 1 / sin² a0)."""
    return (np.pi * p.r0 ** 2 * pressure
            * (3.0 * (1.0 - p.k_shape * eps) ** 2 / np.tan(p.alpha0) ** 2
               - 1.0 / np.sin(p.alpha0) ** 2))


# ------------------------------------------------------------------------------ static force
def test_max_strain_closed_form(p):
    """max_strain = (1 - 1/(sqrt3 cos a0)) / k, positive for a0 < 54.7 deg."""
    expected = (1.0 - 1.0 / (np.sqrt(3.0) * np.cos(p.alpha0))) / p.k_shape
    assert pam.max_strain(p, MATH) == pytest.approx(expected, rel=1e-14)
    assert 0.0 < pam.max_strain(p, MATH) < 1.0 / p.k_shape


@pytest.mark.parametrize("alpha_deg", [15.0, 25.0, 40.0])
def test_static_force_zero_at_max_strain_sign_around_it(p, alpha_deg):
    """Eq. (2) vanishes at eps_max, is positive below and negative above it."""
    q = make_params(PAM_VALVE, {"alpha0": alpha_deg * DEG})
    e_max = pam.max_strain(q, MATH)
    pressure = 400e3
    scale = np.pi * q.r0 ** 2 * pressure / np.sin(q.alpha0) ** 2
    assert abs(pam.static_force(e_max, pressure, q, MATH)) < 1e-12 * scale
    below = np.linspace(-0.1, e_max, 200, endpoint=False)
    above = np.linspace(e_max, 1.0 / q.k_shape, 200)[1:]
    assert np.all(pam.static_force(below, pressure, q, NUMPY) > 0.0)
    assert np.all(pam.static_force(above, pressure, q, NUMPY) < 0.0)


def test_static_force_matches_eq2(p):
    """static_force equals eq. (2) evaluated independently with numpy."""
    eps = np.linspace(-0.05, 0.4, 46)[:, None]
    pressure = np.array([0.0, 50e3, 300e3, 600e3])[None, :]
    np.testing.assert_allclose(pam.static_force(eps, pressure, p, NUMPY), _eq2(eps, pressure, p),
                               rtol=1e-12, atol=1e-12 * float(_eq2(0.0, 600e3, p)))


def test_static_force_proportional_to_pressure(p):
    """F(eps, c p) = c F(eps, p) and F(eps, 0) = 0."""
    eps = np.linspace(0.0, 0.35, 36)
    f1 = pam.static_force(eps, 100e3, p, NUMPY)
    for c in (0.5, 2.0, 6.0):
        np.testing.assert_allclose(pam.static_force(eps, c * 100e3, p, NUMPY), c * f1,
                                   rtol=1e-13, atol=1e-13 * abs(f1).max())
    assert np.all(pam.static_force(eps, 0.0, p, NUMPY) == 0.0)


def test_static_force_decreases_with_contraction(p):
    """Below eps_max the PAM's pull falls as it contracts (dF/deps < 0)."""
    eps = np.linspace(0.0, pam.max_strain(p, MATH), 100)
    assert np.all(np.diff(pam.static_force(eps, 300e3, p, NUMPY)) < 0.0)


# ------------------------------------------------------------------------------ dynamic force
@pytest.mark.parametrize("pressure", [20e3, 300e3, 600e3])
def test_pam_force_at_rest_equals_static_force(p, pressure):
    """With z_dot = 0: pam_force = static force wherever static >= force_corner."""
    eps = np.linspace(-0.05, pam.max_strain(p, MATH), 300)
    fs = pam.static_force(eps, pressure, p, NUMPY)
    f = pam.pam_force(eps, 0.0 * eps, pressure, p, NUMPY)
    mask = fs >= p.force_corner
    assert mask.sum() > 100
    np.testing.assert_allclose(f[mask], fs[mask], rtol=1e-14)
    assert np.all(f >= 0.0) and np.all(f <= np.maximum(fs, 0.0))


def test_pam_force_cannot_push(p):
    """Beyond eps_max the force is exactly 0 at rest and contracting, and never negative."""
    e_max = pam.max_strain(p, MATH)
    eps = np.linspace(e_max, 1.0 / p.k_shape, 100)[1:]
    for pressure in (0.0, 100e3, 600e3):
        for z_dot in (0.0, 0.5):  # friction can only lower the (already negative) static pull
            f = pam.pam_force(eps, z_dot + 0.0 * eps, pressure, p, NUMPY)
            assert np.all(f == 0.0)
        # Extending, friction adds tension: a small pull just past eps_max is allowed, a push not.
        assert np.all(pam.pam_force(eps, -0.5 + 0.0 * eps, pressure, p, NUMPY) >= 0.0)


@pytest.mark.parametrize("speed", [1e-3, 0.01, 0.1, 1.0])
def test_friction_opposes_motion(p, speed):
    """Contracting (z_dot > 0) the PAM pulls less than static, extending (z_dot < 0) more."""
    eps = np.linspace(0.0, 0.6 * pam.max_strain(p, MATH), 50)
    pressure = 400e3
    fs = pam.static_force(eps, pressure, p, NUMPY)
    contracting = pam.pam_force(eps, speed + 0.0 * eps, pressure, p, NUMPY)
    extending = pam.pam_force(eps, -speed + 0.0 * eps, pressure, p, NUMPY)
    assert np.all(contracting < fs) and np.all(fs < extending)


def test_friction_force_matches_eq4(p):
    """pam_force - static = -f_fric (1/n) S p sgn(z_dot) (eq. 4) away from the clamp."""
    eps, pressure = 0.1, 300e3
    p = SimpleNamespace(**{**vars(p), "zdot_eps": 1e-3})  # narrow band: tanh = sgn to 1e-20
    for z_dot in (-0.4, -0.05, 0.05, 0.4):  # |z_dot| >> zdot_eps
        expected = (pam.static_force(eps, pressure, p, MATH)
                    - pam.friction_coefficient(z_dot, p, MATH) * p.contact_fraction
                    * pam.contact_surface(eps, p, MATH) * pressure * math.copysign(1.0, z_dot))
        assert pam.pam_force(eps, z_dot, pressure, p, MATH) == pytest.approx(expected, rel=1e-13)


# ------------------------------------------------------------------------------ geometry
def _x_closed(theta, p):
    """Law of cosines with the shank-foot angle 90 deg - theta."""
    return np.sqrt(p.l_s ** 2 + p.l_f ** 2 - 2.0 * p.l_s * p.l_f * np.cos(np.pi / 2 - theta))


def test_anchor_distance_law_of_cosines(p):
    """x(theta) is the law-of-cosines side for the included angle 90 deg - theta."""
    np.testing.assert_allclose(pam.anchor_distance(THETA, p, NUMPY), _x_closed(THETA, p),
                               rtol=1e-14)


def test_moment_arm_is_minus_dx_dtheta(p):
    """Virtual work: moment arm = -dx/dtheta (central finite differences)."""
    h = 1e-6
    dx = (pam.anchor_distance(THETA + h, p, NUMPY) - pam.anchor_distance(THETA - h, p, NUMPY))
    np.testing.assert_allclose(pam.moment_arm(THETA, p, NUMPY), -dx / (2 * h), rtol=1e-7)


def test_moment_arm_closed_form(p):
    """Moment arm = l_s l_f cos(theta) / x(theta) (perpendicular distance of the PAM line)."""
    expected = p.l_s * p.l_f * np.cos(THETA) / _x_closed(THETA, p)
    np.testing.assert_allclose(pam.moment_arm(THETA, p, NUMPY), expected, rtol=1e-12)


def test_strain_zero_at_theta0(p):
    """eps(theta0) = 0 exactly: the PAM has its relaxed length there."""
    assert pam.strain(p.theta0, p, MATH) == 0.0
    q = make_params(PAM_VALVE, {"theta0": 5.0 * DEG})
    assert pam.strain(q.theta0, q, MATH) == 0.0


def test_strain_increases_with_dorsiflexion(p):
    """An anterior PAM shortens in dorsiflexion: eps strictly increasing in theta."""
    eps = pam.strain(THETA, p, NUMPY)
    assert np.all(np.diff(eps) > 0.0)
    assert np.all(eps[THETA > p.theta0] > 0.0) and np.all(eps[THETA < p.theta0] < 0.0)


def test_strain_matches_eq3(p):
    """eps = (x(theta0) - x(theta)) / l0, eq. (3)."""
    np.testing.assert_allclose(pam.strain(THETA, p, NUMPY),
                               (_x_closed(p.theta0, p) - _x_closed(THETA, p)) / p.l0,
                               rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("theta_dot", [-3.0, 0.5, 8.0])
def test_strain_rate_is_chain_rule(p, theta_dot):
    """d eps / dt = (d eps / d theta) theta_dot (finite differences)."""
    h = 1e-6
    deps = (pam.strain(THETA + h, p, NUMPY) - pam.strain(THETA - h, p, NUMPY)) / (2 * h)
    np.testing.assert_allclose(pam.strain_rate(THETA, theta_dot + 0.0 * THETA, p, NUMPY),
                               deps * theta_dot, rtol=1e-7)


# ------------------------------------------------------------------------------ surface, friction
def test_contact_surface_at_rest_length(p):
    """S_contact(0) = 2 pi r0 l0 (corrected eq. 5: the braid's lateral surface)."""
    assert pam.contact_surface(0.0, p, MATH) == pytest.approx(2 * np.pi * p.r0 * p.l0, rel=1e-14)


def test_contact_surface_tondu_lopez(p):
    """S(eps) = 2 pi r0 l0 (1 - k eps) sqrt(1 - cos² a0 (1 - k eps)²) / sin a0, positive."""
    eps = np.linspace(0.0, pam.max_strain(p, MATH), 50)
    c = 1.0 - p.k_shape * eps
    expected = (2 * np.pi * p.r0 * p.l0 * c * np.sqrt(1.0 - np.cos(p.alpha0) ** 2 * c ** 2)
                / np.sin(p.alpha0))
    s = pam.contact_surface(eps, p, NUMPY)
    np.testing.assert_allclose(s, expected, rtol=1e-13)
    assert np.all(s > 0.0)


def test_friction_coefficient_limits(p):
    """f(0) = f_s and f -> f_k for |z_dot| >> zdot_s."""
    assert pam.friction_coefficient(0.0, p, MATH) == pytest.approx(p.f_s, rel=1e-15)
    for z_dot in (-60.0 * p.zdot_s, 60.0 * p.zdot_s):
        assert pam.friction_coefficient(z_dot, p, MATH) == pytest.approx(p.f_k, rel=1e-12)


def test_friction_coefficient_symmetric_and_decaying(p):
    """f(z_dot) = f(-z_dot), and it decays monotonically from f_s to f_k with |z_dot|."""
    z = np.linspace(0.0, 2.0, 401)
    f_pos = pam.friction_coefficient(z, p, NUMPY)
    np.testing.assert_allclose(pam.friction_coefficient(-z, p, NUMPY), f_pos, rtol=1e-15)
    assert np.all(np.diff(f_pos) < 0.0)
    assert np.all((f_pos <= p.f_s) & (f_pos > p.f_k))
