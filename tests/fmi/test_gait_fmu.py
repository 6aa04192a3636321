"""The gait environment FMU: timing, reference, contact inputs, triggered cycles, IMU noise."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmu_harness import Driven

from dropfoot.model.gait import contact_torque, reference_angle, reference_rate
from dropfoot.model.parameters import GAIT, make_params

OUT = ["cycle_time", "theta_ref", "theta_ref_rate", "ground_stiffness", "ground_damping",
       "theta_measured", "cycle_index", "in_swing"]
P = make_params(GAIT)


def _gait(fmu_dir, **params):
    return Driven(fmu_dir / "gait.fmu", params=params or None).initialize()


def test_periodic_timing_reference_and_swing_flag(fmu_dir):
    """cycle_time = t mod T, cycle_index = floor(t / T), theta_ref the normative curve, in_swing
    from t_swing on."""
    fmu, h = _gait(fmu_dir), 0.01
    for k in range(1, 260):
        fmu.step(h)
        t = k * h
        ct, ref, _, _, _, _, index, swing = fmu.get(OUT)
        expected_index = math.floor(t / P.cycle_period + 1e-9)
        assert index == expected_index
        assert ct == pytest.approx(t - expected_index * P.cycle_period, abs=1e-9)
        assert ref == pytest.approx(reference_angle(ct, P.cycle_period), abs=1e-12)
        assert swing == (1.0 if ct >= P.t_swing else 0.0)
    fmu.close()


def test_contact_inputs_in_stance_and_free_swing(fmu_dir):
    """The contact law's inputs: the reference and its slope, and in stance the contact
    stiffness and damping (zero in swing); the law of them is the documented stance moment."""
    fmu = _gait(fmu_dir, contact_stiffness=150.0, contact_damping=3.0)
    p = make_params(GAIT, {"contact_stiffness": 150.0, "contact_damping": 3.0})
    seen_stance = seen_swing = False
    for k in range(110):
        ct, ref, rate, stiffness, damping, *_ = fmu.get(OUT)
        assert ref == reference_angle(ct, P.cycle_period)
        assert rate == reference_rate(ct, P.cycle_period)
        stance = ct < P.t_swing
        assert (stiffness, damping) == ((150.0, 3.0) if stance else (0.0, 0.0))
        theta, theta_dot = 0.1 * math.sin(k / 7.0), 0.5 * math.cos(k / 5.0)
        moment = stiffness * (ref - theta) + damping * (rate - theta_dot)
        assert moment == pytest.approx(contact_torque(ct, theta, theta_dot, p), rel=1e-12)
        seen_stance, seen_swing = seen_stance or stance, seen_swing or not stance
        fmu.step(0.01)
    assert seen_stance and seen_swing
    fmu.close()


def test_contact_law_pulls_towards_the_reference():
    """The ground's moment has the sign of (theta_ref - theta) for a foot at rest in stance."""
    ct = 0.2
    ref = reference_angle(ct, P.cycle_period)
    assert contact_torque(ct, ref - 0.1, 0.0, P) > 0 > contact_torque(ct, ref + 0.1, 0.0, P)


def test_triggered_cycles_start_at_the_threshold_and_pause(fmu_dir):
    """Triggered mode (§4.4): a cycle starts at swing onset when the angle falls to the trigger,
    runs to T, then pauses; the next trigger waits for the pause and the angle."""
    fmu, h = _gait(fmu_dir, triggered=1.0), 0.005
    trig = P.trigger_angle
    # The foot falls from 0 rad: no cycle until the trigger angle is crossed.
    log = []
    theta = 0.0
    for k in range(1200):
        t = k * h
        theta = -0.6 * min(1.0, t / 0.8) if t < 1.5 else (0.0 if t < 2.2 else -0.5)
        fmu.set({"theta": theta})
        log.append([t, theta, *fmu.get(OUT)])
        fmu.step(h)
    log = np.array(log)
    t, th, ct, index = log[:, 0], log[:, 1], log[:, 2], log[:, 8]
    first = np.argmax(index >= 0)
    assert th[first - 1] <= trig  # the step before the cycle saw the angle at the trigger
    assert np.all(th[: first - 1] > trig)
    assert ct[first] == pytest.approx(P.t_swing, abs=1e-9)
    assert np.all(log[:, 5:7] == 0.0)  # no ground contact in the seated experiment
    # The cycle runs to T, then cycle_time holds at T through the pause.
    ended = first + np.argmax(ct[first:] >= P.cycle_period)
    assert t[ended] - t[first] == pytest.approx(P.cycle_period - P.t_swing, abs=2 * h)
    second = ended + np.argmax(index[ended:] >= 1)
    assert index.max() >= 1
    assert t[second] - t[ended] >= P.pause - h
    assert np.all(ct[ended:second] == P.cycle_period)


@pytest.mark.parametrize("seed", [1.0, 7.0])
def test_imu_noise_is_bounded_reproducible_and_seeded(fmu_dir, seed):
    """Measured angle = theta + noise with |noise| <= amplitude; same seed, same noise."""
    amp = math.radians(1.8)
    runs = []
    for _ in range(2):
        fmu = _gait(fmu_dir, noise_amplitude=amp, noise_seed=seed)
        fmu.set({"theta": 0.2})
        noise = []
        for _ in range(400):
            noise.append(fmu.get(["theta_measured"])[0] - 0.2)
            fmu.step(0.005)
        runs.append(np.array(noise))
        fmu.close()
    assert np.all(np.abs(runs[0]) <= amp)
    assert np.ptp(runs[0]) > amp  # it actually varies across the band
    np.testing.assert_array_equal(runs[0], runs[1])
    other = _gait(fmu_dir, noise_amplitude=amp, noise_seed=seed + 1)
    other.set({"theta": 0.2})
    assert other.get(["theta_measured"])[0] - 0.2 != runs[0][0]


def test_bad_gait_parameters_refused(fmu_dir):
    """t_swing beyond the cycle, or a mode other than 0/1, is refused naming the parameter."""
    from fmpy.fmi1 import FMICallException

    for params, name in (({"t_swing": 1.2}, "t_swing"), ({"triggered": 0.5}, "triggered")):
        fmu = Driven(fmu_dir / "gait.fmu", params=params)
        with pytest.raises(FMICallException):
            fmu.initialize()
        assert any(f"'{name}'" in m and "allowed" in m for _, m in fmu.messages)
