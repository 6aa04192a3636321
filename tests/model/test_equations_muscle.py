"""Property tests of the FES muscle model (dropfoot.model.equations.muscle): recruitment curve,
fatigue (eq. 1 with the recovery sign corrected), activation dynamics G(s), f_FL and f_FV."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import muscle
from dropfoot.model.parameters import MUSCLE, make_params


@pytest.fixture
def p():
    return make_params(MUSCLE)


def _corners(p):
    """Points where a corner of the recruitment curve may start or end [us]."""
    return (p.u_threshold, p.u_threshold + p.u_corner, p.u_saturation - p.u_corner,
            p.u_saturation, p.u_saturation + p.u_corner)


# ------------------------------------------------------------------------------ recruitment
def test_recruitment_exactly_zero_at_and_below_threshold(p):
    """No recruitment (exactly 0.0) for pulse widths at or below threshold."""
    u = np.concatenate([np.linspace(-50.0, p.u_threshold, 501), [p.u_threshold]])
    assert np.all(muscle.recruitment(u, p, NUMPY) == 0.0)
    assert all(muscle.recruitment(float(v), p, MATH) == 0.0 for v in u)


def test_recruitment_exactly_one_above_saturation_plus_corner(p):
    """Full recruitment (exactly 1.0) strictly above saturation + corner width."""
    start = p.u_saturation + p.u_corner
    u = np.linspace(start + 1e-6, 1000.0, 1001)
    assert np.all(muscle.recruitment(u, p, NUMPY) == 1.0)
    assert all(muscle.recruitment(float(v), p, MATH) == 1.0 for v in u)


def test_recruitment_linear_between_corners(p):
    """Outside the corner widths the curve is the straight line (u - thr) / span."""
    u = np.linspace(p.u_threshold + p.u_corner, p.u_saturation - p.u_corner, 1001)
    expected = (u - p.u_threshold) / (p.u_saturation - p.u_threshold)
    np.testing.assert_allclose(muscle.recruitment(u, p, NUMPY), expected, rtol=1e-13, atol=1e-15)


def test_recruitment_bounded_in_unit_interval(p):
    """h_IRC(u) stays within [0, 1] for all pulse widths (docstring: 'in [0, 1]')."""
    u = np.linspace(0.0, 400.0, 400001)
    r = muscle.recruitment(u, p, NUMPY)
    assert r.min() >= 0.0
    assert r.max() <= 1.0, f"recruitment overshoots 1: max {r.max()!r} at u = {u[r.argmax()]} us"


def test_recruitment_monotone_non_decreasing(p):
    """Recruitment never decreases with pulse width (dense grid, including both corners)."""
    u = np.linspace(0.0, 400.0, 400001)
    d = np.diff(muscle.recruitment(u, p, NUMPY))
    assert d.min() >= 0.0, (f"recruitment decreases by {-d.min():.3g} near "
                            f"u = {u[d.argmin()]:.4f} us")


@pytest.mark.parametrize("corner", range(5))
def test_recruitment_c1_at_corners(p, corner):
    """One-sided finite-difference slopes agree at each corner (no kink: C1)."""
    u0 = _corners(p)[corner]
    h = 1e-4
    f = lambda v: muscle.recruitment(v, p, MATH)  # noqa: E731
    left = (f(u0) - f(u0 - h)) / h
    right = (f(u0 + h) - f(u0)) / h
    linear_slope = 1.0 / (p.u_saturation - p.u_threshold)
    # A kink would make them differ by the whole linear slope; O(h) curvature error is ~1e-7.
    assert abs(left - right) < 1e-3 * linear_slope


def test_recruitment_slope_is_linear_slope_inside_and_zero_outside(p):
    """Slope is 0 below threshold / above saturation+corner and 1/span on the linear part."""
    span = p.u_saturation - p.u_threshold
    h = 1e-3
    f = lambda v: muscle.recruitment(v, p, MATH)  # noqa: E731
    for u in (p.u_threshold - 10.0, p.u_saturation + p.u_corner + 10.0):
        assert (f(u + h) - f(u - h)) / (2 * h) == 0.0
    linear = (p.u_threshold + p.u_corner + 1.0, p.u_saturation - p.u_corner - 1.0)
    for u in np.linspace(*linear, 7):
        assert (f(u + h) - f(u - h)) / (2 * h) == pytest.approx(1.0 / span, rel=1e-8)


# ------------------------------------------------------------------------------ fatigue
def _integrate_fitness(f0, w, p, t_end, t_eval=None):
    sol = solve_ivp(lambda t, y: [muscle.fatigue_rate(y[0], w, p)], (0.0, t_end), [f0],
                    method="DOP853", rtol=1e-12, atol=1e-14, t_eval=t_eval)
    assert sol.success
    return sol


@pytest.mark.parametrize("w", [0.0, 0.2, 0.5, 0.8, 1.0])
def test_fatigue_steady_state_is_stationary(p, w):
    """The closed-form steady state makes fatigue_rate vanish and lies in [f_min, 1]."""
    f_ss = muscle.fatigue_steady_state(w, p)
    assert p.f_min <= f_ss <= 1.0
    assert abs(muscle.fatigue_rate(f_ss, w, p)) < 1e-15 * (1.0 / p.tau_fat + 1.0 / p.tau_rec)


@pytest.mark.parametrize("w", [0.2, 0.5, 1.0])
@pytest.mark.parametrize("f0", [1.0, 0.3])
def test_fatigue_integration_converges_to_steady_state(p, w, f0):
    """Integrating eq. (1) under constant w converges to fatigue_steady_state(w)."""
    rate = p.lambda_f * w / p.tau_fat + (1.0 - p.lambda_f * w) / p.tau_rec
    t_end = 40.0 / rate  # exp(-40) ~ 4e-18 of the initial offset left
    sol = _integrate_fitness(f0, w, p, t_end)
    assert sol.y[0, -1] == pytest.approx(muscle.fatigue_steady_state(w, p), abs=1e-9)


def test_fatigue_trajectory_matches_linear_ode_closed_form(p):
    """Eq. (1) is linear in f: f(t) = f_ss + (f0 - f_ss) exp(-(lw/tau_fat + (1-lw)/tau_rec) t)."""
    w, f0 = 0.7, 1.0
    rate = p.lambda_f * w / p.tau_fat + (1.0 - p.lambda_f * w) / p.tau_rec
    f_ss = muscle.fatigue_steady_state(w, p)
    t = np.linspace(0.0, 200.0, 201)
    sol = _integrate_fitness(f0, w, p, t[-1], t_eval=t)
    np.testing.assert_allclose(sol.y[0], f_ss + (f0 - f_ss) * np.exp(-rate * t), atol=1e-10)


def test_fatigue_decreases_fitness_under_stimulation(p):
    """Full stimulation of a rested muscle lowers fitness; steady state decreases with w."""
    assert muscle.fatigue_rate(1.0, 1.0, p) < 0.0
    w = np.linspace(0.0, 1.0, 101)
    assert np.all(np.diff(muscle.fatigue_steady_state(w, p)) < 0.0)
    assert muscle.fatigue_steady_state(0.0, p) == pytest.approx(1.0, abs=1e-15)


@pytest.mark.parametrize("f0", [0.2, 0.5, 0.9])
def test_fatigue_recovery_without_stimulation(p, f0):
    """With w = 0 fitness recovers as 1 - (1 - f0) exp(-t / tau_rec) (corrected + sign)."""
    t = np.linspace(0.0, 5.0 * p.tau_rec, 101)
    sol = _integrate_fitness(f0, 0.0, p, t[-1], t_eval=t)
    np.testing.assert_allclose(sol.y[0], 1.0 - (1.0 - f0) * np.exp(-t / p.tau_rec), atol=1e-10)
    assert np.all(np.diff(sol.y[0]) > 0.0)


# ------------------------------------------------------------------------------ activation
def _step_response(p, w_f, t):
    def rhs(_, y):
        return [y[1], muscle.activation_acceleration(y[0], y[1], w_f, p)]

    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-14,
                    t_eval=t)
    assert sol.success
    return sol.y


@pytest.mark.parametrize("zeta", [None, 0.3, 0.7])
def test_activation_step_response_matches_underdamped_closed_form(p, zeta):
    """Unit-step response of G(s) equals 1 - exp(-z wn t) sin(wd t + acos z) / sqrt(1 - z²)."""
    if zeta is not None:
        p = make_params(MUSCLE, {"zeta": zeta})
    z, wn = p.zeta, p.omega_n
    assert z < 1.0
    t = np.linspace(0.0, 1.0, 501)
    a, a_rate = _step_response(p, 1.0, t)
    wd = wn * math.sqrt(1.0 - z * z)
    exact = 1.0 - np.exp(-z * wn * t) * np.sin(wd * t + math.acos(z)) / math.sqrt(1.0 - z * z)
    exact_rate = wn / math.sqrt(1.0 - z * z) * np.exp(-z * wn * t) * np.sin(wd * t)
    np.testing.assert_allclose(a, exact, atol=1e-9)
    np.testing.assert_allclose(a_rate, exact_rate, atol=1e-8 * wn)


@pytest.mark.parametrize("w_f", [0.25, 0.7, 1.0])
def test_activation_unit_dc_gain(p, w_f):
    """G(0) = 1: a constant fatigued recruitment w_f is reached exactly in steady state."""
    t_end = 60.0 / (p.zeta * p.omega_n)
    a, a_rate = _step_response(p, w_f, np.array([0.0, t_end]))
    assert a[-1] == pytest.approx(w_f, abs=1e-10)
    assert abs(a_rate[-1]) < 1e-9
    assert muscle.activation_acceleration(w_f, 0.0, w_f, p) == 0.0


# ------------------------------------------------------------------------------ f_FL, f_FV, torque
def test_force_length_velocity_identity_by_default(p):
    """With the default weights 0, f_FL and f_FV are exactly 1 for every angle/velocity."""
    theta = np.linspace(-1.0, 1.0, 201)
    theta_dot = np.linspace(-20.0, 20.0, 201)
    assert np.all(muscle.force_length_factor(theta, p, NUMPY) == 1.0)
    assert np.all(muscle.force_velocity_factor(theta_dot, p, NUMPY) == 1.0)


def test_force_length_factor_with_weight(p):
    """With fl_weight > 0: 1 at the optimum, < 1 away from it, bounded below by 1 - weight."""
    q = make_params(MUSCLE, {"fl_weight": 0.4, "fl_theta_opt": 0.1})
    assert muscle.force_length_factor(q.fl_theta_opt, q, MATH) == 1.0
    theta = np.array([-1.0, -0.3, 0.0, 0.3, 0.6])
    fl = muscle.force_length_factor(theta, q, NUMPY)
    assert np.all(fl < 1.0) and np.all(fl >= 1.0 - q.fl_weight)
    # symmetric about the optimum
    d = np.linspace(0.05, 1.0, 20)
    np.testing.assert_allclose(muscle.force_length_factor(q.fl_theta_opt + d, q, NUMPY),
                               muscle.force_length_factor(q.fl_theta_opt - d, q, NUMPY),
                               rtol=1e-14)


def test_force_velocity_factor_with_weight(p):
    """With fv_weight > 0: shortening (theta_dot > 0) lowers force, lengthening raises it."""
    q = make_params(MUSCLE, {"fv_weight": 0.3})
    assert muscle.force_velocity_factor(0.0, q, MATH) == 1.0
    w = np.linspace(0.1, 30.0, 50)
    short = muscle.force_velocity_factor(w, q, NUMPY)
    long_ = muscle.force_velocity_factor(-w, q, NUMPY)
    assert np.all(short < 1.0) and np.all(short >= 1.0 - q.fv_weight)
    assert np.all(long_ > 1.0) and np.all(long_ <= 1.0 + q.fv_weight)
    assert np.all(np.diff(short) < 0.0)


def test_fes_torque_scales_with_activation(p):
    """Torque = moment_arm * force_max * a with identity f_FL/f_FV; linear in a; zero at a=0."""
    assert muscle.fes_torque(0.0, 0.2, 1.0, p, MATH) == 0.0
    for a in (0.1, 0.5, 1.0):
        assert muscle.fes_torque(a, 0.2, 1.0, p, MATH) == pytest.approx(
            p.moment_arm * p.force_max * a, rel=1e-15)
    q = make_params(MUSCLE, {"fl_weight": 0.4, "fv_weight": 0.3})
    a, th, thd = 0.6, 0.3, 2.0
    assert muscle.fes_torque(a, th, thd, q, MATH) == pytest.approx(
        q.moment_arm * q.force_max * a * muscle.force_length_factor(th, q, MATH)
        * muscle.force_velocity_factor(thd, q, MATH), rel=1e-15)
