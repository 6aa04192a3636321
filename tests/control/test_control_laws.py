"""The structured control laws of eq. (21) and the gait reference."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dropfoot.control.pid import PidGains, PidState, fes_active, pid_step, valve_duties
from dropfoot.model.gait import normative_curve, reference_angle


def test_pid_proportional_part_and_no_derivative_kick():
    """First sample: u = kp e + ki e dt (no derivative kick from an unknown previous error)."""
    u, state = pid_step(2.0, 0.025, PidGains(10.0, 5.0, 500.0), PidState())
    assert u == pytest.approx(10.0 * 2.0 + 5.0 * 2.0 * 0.025)
    assert state.previous_error == 2.0


def test_pid_clamps_to_stimulator_range():
    """Output never leaves 0..300 us whatever the error."""
    gains = PidGains(1000.0, 5.0, 100.0)
    for e in (-50.0, -1.0, 0.0, 1.0, 50.0):
        u, _ = pid_step(e, 0.025, gains, PidState())
        assert 0.0 <= u <= 300.0


def test_anti_windup_stops_integral_growth_and_recovers_faster():
    """Under saturation the integral freezes, so the output leaves saturation as soon as the
    error reverses; a naive integrator keeps the output pinned for a while."""
    gains, dt = PidGains(50.0, 200.0, 0.0), 0.025
    errors = [10.0] * 40 + [-2.0] * 40
    state, naive_integral, outputs, naive, integrals = PidState(), 0.0, [], [], []
    for e in errors:
        u, state = pid_step(e, dt, gains, state)
        outputs.append(u)
        integrals.append(state.integral)
        naive_integral += e * dt
        naive.append(min(max(gains.kp * e + gains.ki * naive_integral, 0.0), 300.0))
    saturated = [i for i in range(40) if outputs[i] == 300.0]
    assert len(saturated) > 10
    # Frozen while saturated with the error pushing further: no growth after saturation began.
    before = integrals[saturated[0] - 1] if saturated[0] else 0.0
    assert all(integrals[i] == before for i in saturated)
    first_drop = next(i for i, u in enumerate(outputs) if i >= 40 and u < 300.0)
    naive_drop = next((i for i, u in enumerate(naive) if i >= 40 and u < 300.0), len(naive))
    assert first_drop < naive_drop


def test_fes_window_is_first_half_second_of_swing():
    """FES allowed on [t_swing, t_swing + 0.5) only (Section 3.2 over eq. 21's t = 0)."""
    assert not fes_active(0.65, 0.66)
    assert fes_active(0.66, 0.66) and fes_active(1.15, 0.66)
    assert not fes_active(1.17, 0.66)


@pytest.mark.parametrize("t_pc,t_pr", [(0.06, 0.69), (0.0, 0.8), (0.2, 0.2), (0.013, 0.977)])
def test_valve_duty_integrates_to_the_inflation_interval(t_pc, t_pr):
    """Summed over a cycle of 40 Hz periods, inflate time equals t_pr - t_pc exactly, and
    exactly one valve is energised (duties sum to 1) in every period."""
    period, cycle = 0.025, 1.1
    edges = np.arange(0.0, cycle + 1e-12, period)
    duties = [valve_duties(a, b, t_pc, t_pr) for a, b in zip(edges[:-1], edges[1:])]
    inflate_time = sum(d[0] for d in duties) * period
    assert inflate_time == pytest.approx(max(0.0, min(t_pr, edges[-1]) - t_pc), abs=1e-12)
    assert all(d[0] + d[1] == pytest.approx(1.0) for d in duties)
    assert all(0.0 <= d[0] <= 1.0 for d in duties)


def test_valve_duty_is_continuous_in_switching_time():
    """Moving t_pc by a small amount changes the duty by a proportionally small amount."""
    a = valve_duties(0.05, 0.075, 0.0600, 0.69)[0]
    b = valve_duties(0.05, 0.075, 0.0601, 0.69)[0]
    assert abs(a - b) == pytest.approx(0.0001 / 0.025, rel=1e-9)


def test_valve_duty_rejects_empty_period():
    """A non-positive control period is a programming error with a clear message."""
    with pytest.raises(ValueError, match="control period"):
        valve_duties(0.1, 0.1, 0.0, 1.0)


def test_gait_reference_is_periodic_and_follows_the_data():
    """θ_ref(0) = θ_ref(T); at the data grid it returns the tabulated means (radians)."""
    fraction, angle = normative_curve()
    T = 1.1
    assert reference_angle(0.0, T) == pytest.approx(reference_angle(T, T))
    for f, a in zip(fraction[1:-1:7], angle[1:-1:7]):
        assert reference_angle(f * T, T) == pytest.approx(a, abs=1e-12)
    assert math.degrees(angle.min()) < -15.0 < 10.0 < math.degrees(angle.max())
