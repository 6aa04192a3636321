"""The two readings of the paper that are options of the law: the PID form and the valve-time
origin (docs/equations.md, "Readings of the paper")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dropfoot.control.laws import CONTROLLER_LAWS, controller_consistency, controller_sample
from dropfoot.control.pid import PidState, valve_inflate_duty
from dropfoot.errors import ParameterError
from dropfoot.model.gait import reference_angle
from dropfoot.model.parameters import CONTROLLERS, make_params

DT = 0.025
T_SWING, PERIOD = 0.66, 1.1


def _pulses(params: dict, errors_deg: list[float]) -> list[float]:
    """The FES controller's pulse widths for a sampled error path, from swing onset on (all
    in the FES window: swing lasts 0.44 s, 17 samples)."""
    assert T_SWING + len(errors_deg) * DT <= PERIOD
    p = make_params(CONTROLLERS["fes"], params)
    pid, pulses = PidState(), []
    for k, error in enumerate(errors_deg):
        cycle_time = T_SWING + k * DT
        theta = reference_angle(cycle_time, p.cycle_period) - math.radians(error)
        commands, pid = controller_sample(CONTROLLER_LAWS["fes"], p, pid, theta, cycle_time, DT)
        pulses.append(commands.pulse_width)
    return pulses


def test_discrete_pid_is_the_textbook_per_sample_sum():
    """pid_form 1: u_k = kp e_k + ki_sample sum_j e_j + kd_sample (e_k - e_{k-1}), gains in
    us/deg per sample, on an unsaturated path (the derivative is 0 at the first sample)."""
    errors = [3.0 + 2.0 * math.sin(0.7 * k) for k in range(17)]
    gains = {"kp": 7.0, "ki_sample": 0.4, "kd_sample": 4.0}
    got = _pulses({"pid_form": 1.0, "u_max": 1e6, **gains}, errors)
    want = [gains["kp"] * e + gains["ki_sample"] * sum(errors[:k + 1])
            + (gains["kd_sample"] * (e - errors[k - 1]) if k else 0.0)
            for k, e in enumerate(errors)]
    assert min(want) > 0.0  # the clamp at 0 is not what is compared
    np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("u_max", [300.0, 1e6])
def test_discrete_pid_is_the_continuous_one_with_converted_gains(u_max):
    """The discrete PID with (kp, ki, kd) equals the continuous one with (kp, ki/dt, kd dt) on
    the sampled path, through the clamp and the anti-windup (u_max 300) or without them."""
    errors = [12.0 * math.cos(0.3 * k) + 4.0 for k in range(17)]
    kp, ki, kd = 10.0, 5.0, 500.0  # Table 3 (hybrid), read per sample
    discrete = _pulses({"pid_form": 1.0, "u_max": u_max, "kp": kp, "ki_sample": ki,
                        "kd_sample": kd, "ki": 0.0, "kd": 0.0}, errors)
    continuous = _pulses({"pid_form": 0.0, "u_max": u_max, "kp": kp, "ki": ki / DT,
                          "kd": kd * DT, "ki_sample": 0.0, "kd_sample": 0.0}, errors)
    np.testing.assert_allclose(discrete, continuous, rtol=1e-12, atol=1e-9)
    assert (max(discrete) == 300.0) == (u_max == 300.0)  # the clamp is exercised at 300


@pytest.mark.parametrize("controller, name", [("fes", "pid_form"), ("hybrid", "pid_form"),
                                              ("pam", "valve_origin"),
                                              ("hybrid", "valve_origin")])
@pytest.mark.parametrize("value", [0.5, -1.0, 2.0, 1e-9])
def test_options_are_exactly_0_or_1(controller, name, value):
    """An option is refused unless it is exactly 0 or 1, with the allowed values named."""
    for allowed in (0.0, 1.0):
        assert getattr(make_params(CONTROLLERS[controller], {name: allowed}), name) == allowed
    with pytest.raises(ParameterError, match=rf"'{name}'.*allowed {name} in \{{0, 1\}}"):
        make_params(CONTROLLERS[controller], {name: value})


def _duties(t_pc: float, t_pr: float, origin: float) -> np.ndarray:
    """Inflate duty of each sample of one cycle."""
    starts = np.arange(round(PERIOD / DT)) * DT
    return np.array([valve_inflate_duty(t, t + DT, t_pc, t_pr, origin, T_SWING, PERIOD)
                     for t in starts])


def test_cycle_start_origin_is_eq_21_as_printed():
    """valve_origin 0: inflate on [t_pc, t_pr) of the cycle, nothing past its end."""
    duties = _duties(0.11, 0.5, 0.0)
    assert duties[3] == 0.0 and duties[4] == pytest.approx((0.125 - 0.11) / DT)
    assert duties[10] == 1.0 and duties[20:].max() == 0.0
    assert duties.sum() * DT == pytest.approx(0.5 - 0.11)
    assert _duties(0.9, 1.3, 0.0).sum() * DT == pytest.approx(PERIOD - 0.9)  # cut at T


def test_toe_off_origin_wraps_past_the_cycle_end():
    """valve_origin 1: [t_swing + t_pc, t_swing + t_pr) with the part past T at the cycle
    start, the whole inflation kept; exhausted while a triggered cycle rests at T."""
    duties = _duties(0.2, 0.74, 1.0)  # [0.86, 1.1) and [0, 0.30)
    assert duties.sum() * DT == pytest.approx(0.74 - 0.2)
    starts = np.arange(len(duties)) * DT
    assert duties[(starts >= 0.86) | (starts + DT <= 0.30)].min() == 1.0
    assert duties[(starts >= 0.30) & (starts + DT <= 0.86)].max() == 0.0
    assert valve_inflate_duty(PERIOD, PERIOD + DT, 0.2, 0.74, 1.0, T_SWING, PERIOD) == 0.0
    late = _duties(0.5, 0.7, 1.0)  # starts at 1.16 >= T: [0.06, 0.26) of the cycle
    assert late.sum() * DT == pytest.approx(0.2)
    assert late[starts < 0.05].max() == 0.0
    assert late[(starts >= 0.075) & (starts < 0.25)].min() == 1.0


def test_toe_off_origin_needs_the_inflation_within_one_cycle():
    """From toe-off the window wraps once: t_pr - t_pc > T (or t_pc > T) is refused; from
    the cycle start the same times are eq. (21) cut at T."""
    long = make_params(CONTROLLERS["pam"], {"t_pc": 0.1, "t_pr": 1.5, "valve_origin": 1.0})
    assert any("'t_pr' - 't_pc'" in m for m in controller_consistency(long))
    late = make_params(CONTROLLERS["pam"], {"t_pc": 1.2, "t_pr": 1.3, "valve_origin": 1.0})
    assert any("'t_pc' = 1.2" in m for m in controller_consistency(late))
    printed = make_params(CONTROLLERS["pam"], {"t_pc": 0.1, "t_pr": 1.5, "valve_origin": 0.0})
    assert controller_consistency(printed) == []
