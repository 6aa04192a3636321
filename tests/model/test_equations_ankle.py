"""Property tests of the ankle rigid body (dropfoot.model.equations.ankle, eq. 9) and ANKLE_SUBSYSTEM."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import ankle
from dropfoot.model.parameters import ANKLE, make_params
from dropfoot.model.subsystems import ANKLE_SUBSYSTEM

LIMIT = math.pi / 2 - 0.05
"""Bracket for equilibrium searches: just inside +-90 deg."""


@pytest.fixture
def p():
    return make_params(ANKLE)


def _static_moment(theta, p, tau=0.0):
    return ankle.passive_moment(theta, p, MATH) + ankle.gravity_moment(theta, p, MATH) + tau


def _equilibrium(p, tau=0.0):
    return brentq(_static_moment, -LIMIT, LIMIT, args=(p, tau), xtol=1e-14, rtol=1e-15)


NO_CONTACT = [0.0, 0.0, 0.0, 0.0]
"""contact_angle, contact_rate, contact_stiffness, contact_damping of a foot in the air."""


def _settle(p, torques, x0, t_end):
    def rhs(_, x):
        return ANKLE_SUBSYSTEM.derivatives(x, list(torques) + NO_CONTACT, p, MATH)

    sol = solve_ivp(rhs, (0.0, t_end), x0, method="LSODA", rtol=1e-11, atol=1e-13)
    assert sol.success, sol.message
    return sol


# ------------------------------------------------------------------------------ moments
def test_passive_moment_decreasing(p):
    """The passive moment restores: strictly decreasing in theta (positive stiffness)."""
    theta = np.linspace(-LIMIT, LIMIT, 2001)
    assert np.all(np.diff(ankle.passive_moment(theta, p, NUMPY)) < 0.0)
    h = 1e-6
    stiffness = -(ankle.passive_moment(theta + h, p, NUMPY)
                  - ankle.passive_moment(theta - h, p, NUMPY)) / (2 * h)
    assert np.all(stiffness > 0.0)


def test_passive_moment_resists_range_extremes(p):
    """Deep plantarflexion is pushed up, deep dorsiflexion pushed down."""
    assert ankle.passive_moment(-LIMIT, p, MATH) > 0.0
    assert ankle.passive_moment(LIMIT, p, MATH) < 0.0


def test_gravity_moment_plantarflexes(p):
    """Foot weight with a vertical shank: -m g d cos(theta), never dorsiflexing in +-90 deg."""
    theta = np.linspace(-LIMIT, LIMIT, 101)
    g = ankle.gravity_moment(theta, p, NUMPY)
    np.testing.assert_allclose(g, -p.foot_mass * p.gravity * p.com_distance * np.cos(theta),
                               rtol=1e-15)
    assert np.all(g < 0.0)


def test_dissipative_moment_opposes_velocity(p):
    """Damping + friction: omega * M_d(omega) < 0 for omega != 0, 0 at rest, odd in omega."""
    w = np.concatenate([-np.logspace(-4, 1.5, 50), np.logspace(-4, 1.5, 50)])
    m = ankle.dissipative_moment(w, p, NUMPY)
    assert np.all(w * m < 0.0)
    assert ankle.dissipative_moment(0.0, p, MATH) == 0.0
    np.testing.assert_allclose(ankle.dissipative_moment(-w, p, NUMPY), -m, rtol=1e-15)
    # Far above omega_eps the friction is F_s sgn: M_d = -b w - F_s sgn(w).
    fast = np.array([-5.0, 5.0])
    np.testing.assert_allclose(ankle.dissipative_moment(fast, p, NUMPY),
                               -p.damping * fast - p.friction_static * np.sign(fast), rtol=1e-12)


def test_angular_acceleration_is_newton(p):
    """I theta_ddot = sum of the moments (eq. 9 with B = I)."""
    for theta, omega, tau in ((0.0, 0.0, 0.0), (-0.3, 2.0, 1.5), (0.4, -4.0, -3.0)):
        total = (tau + ankle.passive_moment(theta, p, MATH) + ankle.gravity_moment(theta, p, MATH)
                 + ankle.dissipative_moment(omega, p, MATH))
        assert p.inertia * ankle.angular_acceleration(theta, omega, tau, p, MATH) == \
            pytest.approx(total, rel=1e-14, abs=1e-14)


def test_subsystem_sums_the_three_torques(p):
    """Without contact the ankle only sees the sum torque_fes + torque_pam + torque_ext."""
    x = [0.1, -0.5]
    ref = ANKLE_SUBSYSTEM.derivatives(x, [3.0, 0.0, 0.0] + NO_CONTACT, p, MATH)
    for split in ([0.0, 3.0, 0.0], [0.0, 0.0, 3.0], [1.0, 1.5, 0.5]):
        got = ANKLE_SUBSYSTEM.derivatives(x, split + NO_CONTACT, p, MATH)
        assert got[0] == ref[0] and got[1] == pytest.approx(ref[1], rel=1e-14)
    assert ANKLE_SUBSYSTEM.output(x, [0.0, 0.0, 0.0] + NO_CONTACT, p, MATH) == x + [0.0]


@pytest.mark.parametrize("cycle_time", [0.05, 0.3, 0.659, 0.66, 0.9])
def test_contact_inputs_act_as_the_gait_contact_law(p, cycle_time):
    """The gait's contact inputs at a cycle time make the ankle feel exactly the moment the
    contact law gives (contact_torque: stance spring-damper, zero in swing): as torque_ext of
    that value, and reported as torque_contact."""
    from dropfoot.model.gait import contact_inputs, contact_torque
    from dropfoot.model.parameters import GAIT

    gait = make_params(GAIT)
    x = [-0.12, 1.3]
    contact = list(contact_inputs(cycle_time, gait))
    moment = contact_torque(cycle_time, x[0], x[1], gait)
    assert (moment == 0.0) == (cycle_time >= gait.t_swing)
    got = ANKLE_SUBSYSTEM.derivatives(x, [2.0, 1.0, 0.5] + contact, p, MATH)
    assert got == ANKLE_SUBSYSTEM.derivatives(x, [2.0, 1.0, 0.5 + moment] + NO_CONTACT, p, MATH)
    assert ANKLE_SUBSYSTEM.output(x, [0.0, 0.0, 0.0] + contact, p, MATH)[2] == moment


# ------------------------------------------------------------------------------ equilibria
def test_free_response_settles_at_static_equilibrium(p):
    """With no torque the integrated free response comes to rest at the brentq root."""
    theta_eq = _equilibrium(p)
    sol = _settle(p, [0.0, 0.0, 0.0], [0.0, 0.0], 40.0)
    assert sol.y[0, -1] == pytest.approx(theta_eq, abs=1e-7)
    assert abs(sol.y[1, -1]) < 1e-6


@pytest.mark.parametrize("tau", [-2.0, 1.0, 4.0, 8.0])
def test_constant_torque_static_deflection(p, tau):
    """A constant torque tau deflects the ankle to theta* with M_p + M_g + tau = 0."""
    theta_star = _equilibrium(p, tau)
    assert abs(_static_moment(theta_star, p, tau)) < 1e-10
    sol = _settle(p, [0.0, 0.0, tau], [0.0, 0.0], 40.0)
    assert sol.y[0, -1] == pytest.approx(theta_star, abs=1e-7)
    assert abs(sol.y[1, -1]) < 1e-6


def test_static_deflection_increases_with_torque(p):
    """More dorsiflexing torque gives more dorsiflexion (stiffness positive about equilibria)."""
    taus = np.linspace(-5.0, 10.0, 16)
    thetas = np.array([_equilibrium(p, t) for t in taus])
    assert np.all(np.diff(thetas) > 0.0)


# ------------------------------------------------------------------------------ energy
def test_energy_conserved_without_dissipation():
    """damping = friction = 0: 0.5 I w² + V(theta) is conserved over a free oscillation."""
    p = make_params(ANKLE, {"damping": 0.0, "friction_static": 0.0})
    theta_eq = _equilibrium(p)

    def potential(theta):
        """V(theta) = -int_{theta_eq}^{theta} (M_passive + M_gravity) d theta'."""
        return -quad(_static_moment, theta_eq, theta, args=(p,), epsabs=1e-14, epsrel=1e-13)[0]

    def rhs(_, x):
        return ANKLE_SUBSYSTEM.derivatives(x, [0.0, 0.0, 0.0] + NO_CONTACT, p, MATH)

    x0 = [theta_eq + 0.4, 0.0]
    t = np.linspace(0.0, 2.0, 201)  # several periods (omega_n ~ 16 rad/s)
    sol = solve_ivp(rhs, (0.0, t[-1]), x0, method="DOP853", rtol=1e-13, atol=1e-14, t_eval=t)
    assert sol.success
    theta, omega = sol.y
    energy = 0.5 * p.inertia * omega ** 2 + np.array([potential(th) for th in theta])
    e0 = potential(x0[0])
    assert e0 > 0.0
    assert theta.min() < theta_eq < theta.max()  # it really oscillates
    assert np.max(np.abs(energy - e0)) <= 1e-6 * e0


def test_energy_decreases_with_dissipation(p):
    """With the default damping and friction the same energy never increases."""
    theta_eq = _equilibrium(p)

    def energy(theta, omega):
        v = -quad(_static_moment, theta_eq, theta, args=(p,), epsabs=1e-14, epsrel=1e-13)[0]
        return 0.5 * p.inertia * omega ** 2 + v

    sol = _settle(p, [0.0, 0.0, 0.0], [theta_eq + 0.4, 3.0], 3.0)
    e = np.array([energy(th, om) for th, om in sol.y.T])
    assert np.all(np.diff(e) <= 1e-9 * e[0])
    assert e[-1] < 1e-3 * e[0]
