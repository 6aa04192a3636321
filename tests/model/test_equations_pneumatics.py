"""Property tests of the valve flow and PAM pressure dynamics (dropfoot.model.equations.pneumatics),
eqs. (7)-(8) with their corrections, and of the pam_valve subsystem built from them.

Pressure is absolute (p_atm + gauge) inside these equations; the subsystem state is absolute.
"""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import pam, pneumatics
from dropfoot.model.parameters import PAM_VALVE, make_params
from dropfoot.model.subsystems import PAM_VALVE_SUBSYSTEM

DUTIES = (0.0, 0.1, 0.5, 0.9, 1.0)


@pytest.fixture
def p():
    return make_params(PAM_VALVE)


def _z_range(p):
    """Contractions z = eps l0 [m] reachable in the ankle's range, plus rest length."""
    eps = pam.strain(np.radians([-30.0, -20.0, 0.0, 20.0, 30.0]), p, NUMPY)
    return np.append(eps * p.l0, 0.0)


# ------------------------------------------------------------------------------ mass flow
def test_supply_absolute(p):
    """p_c is the gauge supply plus atmosphere."""
    assert pneumatics.supply_absolute(p) == p.p_atm + p.p_supply


def test_volume_linear_in_z(p):
    """v_p(z) = v0 + v1 z grows with contraction."""
    z = np.linspace(0.0, 0.1, 11)
    np.testing.assert_allclose(pneumatics.volume(z, p), p.v0 + p.v1 * z, rtol=1e-15)


def test_mass_flow_zero_with_valves_closed(p):
    """No flow with both valves closed, at any pressure."""
    p_abs = np.linspace(p.p_atm - 1e3, p.p_atm + p.p_supply + 1e3, 101)
    assert np.all(pneumatics.mass_flow(0.0, 0.0, p_abs, p, NUMPY) == 0.0)


@pytest.mark.parametrize("u", [0.05, 0.5, 1.0])
def test_mass_flow_inflate_fills(p, u):
    """Inflate valve open, exhaust closed: flow into the PAM below supply pressure."""
    p_abs = np.linspace(p.p_atm, pneumatics.supply_absolute(p), 200, endpoint=False)
    assert np.all(pneumatics.mass_flow(u, 0.0, p_abs, p, NUMPY) > 0.0)


@pytest.mark.parametrize("u", [0.05, 0.5, 1.0])
def test_mass_flow_exhaust_empties(p, u):
    """Exhaust valve open, inflate closed: flow out of the PAM above atmosphere."""
    p_abs = np.linspace(p.p_atm, pneumatics.supply_absolute(p), 200)[1:]
    assert np.all(pneumatics.mass_flow(0.0, u, p_abs, p, NUMPY) < 0.0)


@pytest.mark.parametrize("u", [0.05, 0.5, 1.0])
def test_mass_flow_vanishes_at_the_reservoirs(p, u):
    """No flow through an open valve once the pressures on both sides are equal."""
    assert pneumatics.mass_flow(u, 0.0, pneumatics.supply_absolute(p), p, MATH) == 0.0
    assert pneumatics.mass_flow(0.0, u, p.p_atm, p, MATH) == 0.0


def test_mass_flow_increases_with_duty(p):
    """More inflate duty adds more air, more exhaust duty removes more."""
    u = np.linspace(0.0, 1.0, 21)
    p_mid = p.p_atm + 0.5 * p.p_supply
    assert np.all(np.diff(pneumatics.mass_flow(u, 0.0 * u, p_mid, p, NUMPY)) > 0.0)
    assert np.all(np.diff(pneumatics.mass_flow(0.0 * u, u, p_mid, p, NUMPY)) < 0.0)


def test_mass_flow_square_root_law(p):
    """Far from the bounds the flow scales with the square root of the pressure drop (eq. 8)."""
    drop = np.array([10e3, 40e3, 160e3])
    inflow = pneumatics.mass_flow(1.0, 0.0, pneumatics.supply_absolute(p) - drop, p, NUMPY)
    outflow = -pneumatics.mass_flow(0.0, 1.0, p.p_atm + drop, p, NUMPY)
    np.testing.assert_allclose(inflow, (p.m1 + p.m2) * np.sqrt(drop), rtol=1e-4)
    np.testing.assert_allclose(outflow, (p.m3 + p.m4) * np.sqrt(drop), rtol=1e-4)


# ------------------------------------------------------------------------------ pressure rate
def _all_inputs(p):
    z_dots = (-2.0, -0.3, -1e-3, 0.0, 1e-3, 0.3, 2.0)
    return itertools.product(DUTIES, DUTIES, _z_range(p), z_dots)


def test_pressure_rate_non_positive_at_supply(p):
    """At p_abs = p_atm + p_supply, dp/dt <= 0 for all duties and any z_dot (incl. compression)."""
    p_c = pneumatics.supply_absolute(p)
    worst = max(pneumatics.pressure_rate(p_c, u1, u2, z, zd, p, MATH)
                for u1, u2, z, zd in _all_inputs(p))
    assert worst <= 0.0


def test_pressure_rate_non_negative_at_atmosphere(p):
    """At p_abs = p_atm, dp/dt >= 0 for all duties and any z_dot (incl. expansion)."""
    lowest = min(pneumatics.pressure_rate(p.p_atm, u1, u2, z, zd, p, MATH)
                 for u1, u2, z, zd in _all_inputs(p))
    assert lowest >= 0.0


def test_compression_raises_pressure_expansion_lowers_it(p):
    """Valves closed, mid pressure: eq. (7) gives dp/dt = -gamma p v1 z_dot / v exactly."""
    p_abs = p.p_atm + 0.5 * p.p_supply
    z = 0.02
    for z_dot in (-0.5, -0.01, 0.01, 0.5):
        rate = pneumatics.pressure_rate(p_abs, 0.0, 0.0, z, z_dot, p, MATH)
        assert rate == pytest.approx(-p.gamma_air * p_abs * p.v1 * z_dot / (p.v0 + p.v1 * z),
                                     rel=1e-14)
        assert math.copysign(1.0, rate) == -math.copysign(1.0, z_dot)


def test_pressure_rate_isochoric_flow_term(p):
    """With z_dot = 0, dp/dt = gamma R T / v * mass_flow (eq. 7 first term)."""
    z = 0.03
    v = p.v0 + p.v1 * z
    for p_abs in (p.p_atm + 50e3, p.p_atm + 300e3):
        for u1, u2 in ((1.0, 0.0), (0.0, 1.0), (0.4, 0.7)):
            expected = (p.gamma_air * p.r_air * p.t_air / v
                        * pneumatics.mass_flow(u1, u2, p_abs, p, MATH))
            assert pneumatics.pressure_rate(p_abs, u1, u2, z, 0.0, p, MATH) == pytest.approx(
                expected, rel=1e-14)


# ------------------------------------------------------------------------------ subsystem
def _integrate(p, inputs, x0, t_end, max_step=np.inf):
    """Integrate the 1-state pam_valve subsystem; inputs(t) -> [u_in, u_out, theta, theta_dot]."""
    def rhs(t, x):
        return PAM_VALVE_SUBSYSTEM.derivatives(x, inputs(t), p, MATH)

    sol = solve_ivp(rhs, (0.0, t_end), [x0], method="RK45", rtol=1e-10, atol=1e-6,
                    max_step=max_step, dense_output=True)
    assert sol.success, sol.message
    return sol


def test_subsystem_inflate_then_exhaust(p):
    """Inflate reaches p_supply (0.5 %) without overshoot; exhaust returns to ~0 gauge, no lower."""
    theta = 0.1
    slack = 1e-6 * p.p_supply
    fill = _integrate(p, lambda t: [1.0, 0.0, theta, 0.0], p.p_atm, 0.5)
    gauge = fill.y[0] - p.p_atm
    assert gauge[-1] == pytest.approx(p.p_supply, rel=5e-3)
    assert gauge.max() <= p.p_supply + slack
    assert np.all(np.diff(gauge) >= -slack)  # filling never loses pressure

    empty = _integrate(p, lambda t: [0.0, 1.0, theta, 0.0], fill.y[0, -1], 0.5)
    gauge = empty.y[0] - p.p_atm
    assert abs(gauge[-1]) < 5e-3 * p.p_supply
    assert gauge.min() >= -slack
    assert np.all(np.diff(gauge) <= slack)


@pytest.mark.parametrize("start_gauge_frac", [0.0, 0.002, 0.5, 0.998, 1.0])
def test_subsystem_closed_valves_oscillating_ankle_stays_in_bounds(p, start_gauge_frac):
    """Valves closed and theta = A sin(w t): pressure stays within [0, p_supply] gauge."""
    amplitude, omega = 0.5, 25.0  # rad, rad/s: faster and wider than gait

    def inputs(t):
        return [0.0, 0.0, amplitude * math.sin(omega * t), amplitude * omega * math.cos(omega * t)]

    sol = _integrate(p, inputs, p.p_atm + start_gauge_frac * p.p_supply, 4 * 2 * math.pi / omega,
                     max_step=0.002)
    t = np.linspace(0.0, sol.t[-1], 4001)
    gauge = np.concatenate([sol.y[0], sol.sol(t)[0]]) - p.p_atm
    slack = 1e-6 * p.p_supply
    assert gauge.min() >= -slack and gauge.max() <= p.p_supply + slack


def test_subsystem_closed_valves_adiabatic_invariant(p):
    """Valves closed, far from the bounds: p v^gamma is conserved (eq. 7 volume term)."""
    amplitude, omega = 0.3, 10.0

    def theta(t):
        return amplitude * math.sin(omega * t)

    sol = _integrate(p, lambda t: [0.0, 0.0, theta(t), amplitude * omega * math.cos(omega * t)],
                     p.p_atm + 0.4 * p.p_supply, 2 * 2 * math.pi / omega)
    z = p.l0 * pam.strain(np.array([theta(t) for t in sol.t]), p, NUMPY)
    invariant = sol.y[0] * pneumatics.volume(z, p) ** p.gamma_air
    gauge = sol.y[0] - p.p_atm
    # stays clear of the relief/collapse bands, so the gates are inactive
    assert gauge.min() > p.pressure_band and gauge.max() < p.p_supply - p.pressure_band
    assert gauge.max() - gauge.min() > 0.05 * p.p_supply  # the test does move the pressure
    np.testing.assert_allclose(invariant, invariant[0], rtol=1e-7)


def test_subsystem_clips_duty_cycles(p):
    """Duties outside [0, 1] act as the nearest bound (a PWM valve is at most fully open)."""
    x = [p.p_atm + 0.3 * p.p_supply]
    for raw, clipped in ((1.7, 1.0), (-0.4, 0.0)):
        a = PAM_VALVE_SUBSYSTEM.derivatives(x, [raw, 0.0, 0.1, 0.5], p, MATH)[0]
        b = PAM_VALVE_SUBSYSTEM.derivatives(x, [clipped, 0.0, 0.1, 0.5], p, MATH)[0]
        assert a == b


def test_subsystem_output_consistency(p):
    """Outputs: gauge pressure, tension = pam_force >= 0, torque = force * moment arm, strain."""
    for gauge, theta, theta_dot in ((0.0, 0.0, 0.0), (300e3, 0.2, -1.0), (600e3, -0.3, 2.0)):
        pressure, force, torque, strain = PAM_VALVE_SUBSYSTEM.output(
            [p.p_atm + gauge], [0.0, 0.0, theta, theta_dot], p, MATH)
        assert pressure == pytest.approx(gauge, abs=1e-9)
        assert strain == pam.strain(theta, p, MATH)
        assert force >= 0.0
        assert torque == pytest.approx(force * pam.moment_arm(theta, p, MATH), rel=1e-15)


@pytest.mark.parametrize("law", [0.0, 1.0])
def test_each_exhaust_law_gives_its_closed_form(p, law):
    """Eq. (8)'s exhaust with the inflate valve shut: ``-(m3_linear u + m4_linear u²)(p - p_a)``
    for exhaust_law 0, ``-(m3 u + m4 u²) s(p - p_a)`` with the regularised signed root ``s``
    for exhaust_law 1; out of the PAM (negative) above atmosphere under both."""
    q = make_params(PAM_VALVE, {"exhaust_law": law})
    for u, gauge in itertools.product(DUTIES, (0.0, 1e3, 50e3, 300e3, 600e3)):
        drop = gauge
        if law:
            expected = -(q.m3 * u + q.m4 * u * u) * drop / (drop * drop + q.sqrt_eps ** 2) ** 0.25
        else:
            expected = -(q.m3_linear * u + q.m4_linear * u * u) * drop
        got = pneumatics.mass_flow(0.0, u, q.p_atm + gauge, q, MATH)
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-300)
        assert got <= 0.0 and (got < 0.0) == (u > 0.0 and gauge > 0.0)


def test_the_linear_exhaust_defaults_match_the_root_law_at_half_supply(p):
    """The linear law's default coefficients give the root law's flow at 300 kPa gauge
    (EXHAUST_MATCH_PA), so the two readings differ in the shape of the curve only."""
    from dropfoot.model.parameters import EXHAUST_MATCH_PA

    flows = [pneumatics.exhaust_flow(1.0, p.p_atm + EXHAUST_MATCH_PA,
                                     make_params(PAM_VALVE, {"exhaust_law": law}), MATH)
             for law in (0.0, 1.0)]
    # the root law's regularisation is a 1e-8 relative change at 300 kPa
    assert flows[0] == pytest.approx(flows[1], rel=1e-7)


@pytest.mark.parametrize("value", [0.5, -1.0, 2.0, 1e-9])
def test_exhaust_law_is_exactly_0_or_1(value):
    """The exhaust law is an option: refused unless exactly 0 or 1, the allowed values named."""
    from dropfoot.model.parameters import ParameterError

    with pytest.raises(ParameterError, match=r"'exhaust_law'.*allowed exhaust_law in \{0, 1\}"):
        make_params(PAM_VALVE, {"exhaust_law": value})
