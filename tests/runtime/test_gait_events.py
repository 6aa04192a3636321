"""The ankle angle from two IMUs and the gait cycle from the measured angle or a footswitch,
against closed forms on synthetic signals, and the triggered cycle against the gait FMU."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmu_harness import Driven

from dropfoot.errors import ParameterError
from dropfoot.runtime.gait_events import (
    AnkleAngle,
    FootswitchCycles,
    StandingCalibration,
    TriggeredCycles,
    relative_pitch,
    standing_offset,
)

DEG = math.pi / 180
H = 1 / 64
"""A sample period exact in binary, so that sums of samples hit the cycle's edges exactly."""
TIMING = {"cycle_period": 1.125, "t_swing": 0.625, "pause": 0.5}


# -- the angle ----------------------------------------------------------------------------------
def test_the_standing_calibration_removes_the_mount_offsets():
    """Shank IMU mounted 4 deg off, foot IMU 93 deg off (it lies along the foot); the shank
    sways. After 50 standing samples (noise symmetric about 0) the angle is the true one."""
    sway = 0.1 * np.sin(np.arange(400) * 0.05)
    truth = 0.3 * np.sin(np.arange(400) * 0.02)
    truth[:50] = 0.0  # standing
    noise = np.where(np.arange(400) % 2, 1.8 * DEG, -1.8 * DEG)
    shank = sway + 4 * DEG
    foot = sway + truth + 93 * DEG + noise * (np.arange(400) < 50)
    calibration = StandingCalibration(n_samples=50)
    done = [calibration.add(s, f) for s, f in zip(shank, foot)]
    assert done.index(True) == 49 and calibration.offset == pytest.approx(89 * DEG, abs=1e-12)
    angle = AnkleAngle(calibration.offset)
    measured = [angle.update(k * H, s, f)[0] for k, (s, f) in enumerate(zip(shank, foot))]
    assert np.allclose(measured[50:], truth[50:], atol=1e-12)


def test_a_known_standing_angle_and_the_calibration_refusals():
    offset = standing_offset([0.0, 0.0], [1.0, 1.0], standing_angle=0.05)
    assert AnkleAngle(offset).update(0.0, 0.0, 1.0)[0] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="2 shank and 1 foot samples"):
        standing_offset([0.0, 0.0], [1.0])
    calibration = StandingCalibration(2)
    assert not calibration.add(0.0, 0.0)
    with pytest.raises(ValueError, match="1 of 2 samples"):
        _ = calibration.offset


def test_the_relative_pitch_wraps_at_pi():
    assert relative_pitch(3.1, -3.1) == pytest.approx(6.2 - 2 * math.pi)
    assert relative_pitch(-3.1, 3.1) == pytest.approx(2 * math.pi - 6.2)


def test_the_rate_from_the_gyros_or_by_differences():
    gyro = AnkleAngle(0.0, rate="gyro")
    assert gyro.update(0.0, 0.0, 0.0, shank_rate=0.4, foot_rate=1.5)[1] == pytest.approx(1.1)
    diff = AnkleAngle(0.0, rate="difference")
    rates = [diff.update(k * 0.01, 0.0, 0.2 * k * 0.01)[1] for k in range(5)]
    assert rates[0] == 0.0 and rates[1:] == pytest.approx([0.2] * 4)


# -- the triggered cycle ------------------------------------------------------------------------
def _falling(n: int, start: float, slope: float) -> np.ndarray:
    return start + slope * np.arange(n) * H


def test_a_crossing_starts_the_cycle_at_the_first_sample_at_or_below_the_trigger():
    """theta falls 1 deg per sample from +2 deg; trigger_angle -13.78 deg (the default): the
    first sample at or below it is 16 (-14 deg); there cycle_time = t_swing, then it grows by
    one sample per sample until the cycle ends, 0.5 s = 32 samples later."""
    detector = TriggeredCycles(TIMING)
    theta = (2.0 - np.arange(60)) * DEG
    positions = [detector.update(k * H, th) for k, th in enumerate(theta)]
    assert [k for k, p in enumerate(positions) if p.started] == [16]
    assert all(p.cycle_time == 1.125 and p.supervisor_time is None for p in positions[:16])
    assert [p.cycle_time for p in positions[16:49]] == [0.625 + n * H for n in range(33)]
    assert positions[48].cycle_time == 1.125 and positions[59].cycle_time == 1.125
    assert {p.cycle_index for p in positions[16:]} == {0}


def test_the_trigger_rearms_only_after_the_pause():
    """The angle stays below the threshold: the next cycle starts exactly when the trigger is
    re-armed, 0.5 s (cycle end) + 0.5 s (pause) = 64 samples after the first start, not
    during the pause; a crossing back above and below within a cycle starts nothing."""
    detector = TriggeredCycles(TIMING)
    theta = np.full(200, -20 * DEG)
    theta[:5] = 0.0
    theta[20:23] = 0.0  # back above the threshold and down again, inside cycle 0
    starts = [k for k in range(200) if detector.update(k * H, theta[k]).started]
    assert starts == [5, 69, 133, 197]


def test_the_pause_and_trigger_angle_are_the_gait_parameters():
    detector = TriggeredCycles({**TIMING, "pause": 0.25, "trigger_angle": -5 * DEG})
    theta = np.full(150, -6 * DEG)
    starts = [k for k in range(150) if detector.update(k * H, theta[k]).started]
    assert starts == [0, 48, 96, 144]  # 32 samples of cycle + 16 of pause
    with pytest.raises(ParameterError, match="t_swing"):
        TriggeredCycles({"t_swing": 2.0})
    with pytest.raises(ParameterError, match="unknown parameter 'trigger'"):
        TriggeredCycles({"trigger": 0.1})


@pytest.fixture(scope="module")
def gait_fmu(tmp_path_factory):
    from dropfoot.fmi.build import (
        ENVIRONMENT_FMUS,
        build_fmu,
        default_experiment,
        subsystem_starts,
        subsystem_units,
    )
    from dropfoot.model.gait_environment import GAIT_SPEC

    return build_fmu(ENVIRONMENT_FMUS[0], tmp_path_factory.mktemp("gait"),
                     subsystem_units(GAIT_SPEC), dependencies=GAIT_SPEC.direct_dependencies(),
                     starts=subsystem_starts(GAIT_SPEC), experiment=default_experiment(GAIT_SPEC))


def test_the_detector_is_the_gait_fmus_rule(gait_fmu):
    """The gait FMU in triggered mode driven by a measured angle (three falls, one inside the
    pause): it holds the angle set at a step's start and triggers at the step's end, so its
    cycle time at t_k+1 is the detector's at t_k+1 fed the angle of t_k. Equal at every
    sample."""
    t = np.arange(300) * H
    theta = -0.3 * np.clip(np.sin(2 * math.pi * t / 1.4), 0, 1) + 0.02
    fmu = Driven(gait_fmu, params={**TIMING, "triggered": 1.0}).initialize()
    out = fmu.run(theta[:, None], ["theta"], ["cycle_time", "cycle_index"], H)
    fmu.close()
    detector = TriggeredCycles(TIMING)
    delayed = np.concatenate([[theta[0]], theta])  # the angle the FMU acts on at each t_k
    ours = [detector.update(k * H, delayed[k]) for k in range(len(out))]
    assert [p.cycle_time for p in ours] == out[:, 0].tolist()
    assert [p.cycle_index for p in ours] == out[:, 1].astype(int).tolist()
    assert max(p.cycle_index for p in ours) >= 2


# -- the footswitch -----------------------------------------------------------------------------
def test_heel_strikes_start_cycles_and_bounce_is_ignored():
    """Contact from the start is no heel strike; rising edges at samples 10 and 90 start cycles
    (cycle_time 0 there); a bounce at 14 (within half a cycle) is ignored; past the cycle
    period the cycle time rests there."""
    contact = np.zeros(200, dtype=bool)
    contact[:3] = True
    contact[10:12] = contact[14:40] = contact[90:120] = True
    detector = FootswitchCycles(cycle_period=1.125)
    positions = [detector.update(k * H, c) for k, c in enumerate(contact)]
    assert [k for k, p in enumerate(positions) if p.started] == [10, 90]
    assert positions[9].cycle_index == -1 and positions[9].supervisor_time is None
    assert positions[10].cycle_time == 0.0 and positions[50].cycle_time == 40 * H
    assert positions[85].cycle_time == 1.125 and positions[85].cycle_index == 0
    assert positions[100].cycle_time == 10 * H and positions[100].cycle_index == 1
