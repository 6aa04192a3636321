"""The virtual patient behind the emulators, driven by explicit times (no sleeping)."""
from __future__ import annotations

import json
import math
import threading

import numpy as np
import pandas as pd
import pytest

from cosim import Master
from dropfoot.devicesim.patient import (
    HEEL_RISE,
    IMU_ACCURACY,
    SHANK_AT_HEEL_STRIKE,
    SHANK_AT_TOE_OFF,
    PatientOptions,
    VirtualPatient,
    effective_pulse_width,
    shank_trajectory,
    write_patient_record,
)
from dropfoot.errors import ParameterSetError, SettingsError
from dropfoot.io.outputs import PATIENT_CSV, PATIENT_JSON
from dropfoot.model.parameters import ANKLE, GAIT, make_params
from dropfoot.model.statics import static_equilibrium
from dropfoot.system.plant import plant_system

H = 1e-3
DEG = math.pi / 180.0
_EDGE = 1e-9


def make(fmu_dir, **fields) -> VirtualPatient:
    """A patient without standing phase or mount offsets, its clock started at wall time 0."""
    fields = {"standing_time": 0.0, "mount_offset_amplitude": 0.0, **fields}
    return VirtualPatient.from_options(fmu_dir=fmu_dir, t0=0.0, **fields)


def walk(patient: VirtualPatient, start: float, end: float, dt: float = 0.01) -> list:
    """Samples at wall times start + dt, ..., end."""
    n = round((end - start) / dt)
    return [patient.sample(start + i * dt) for i in range(1, n + 1)]


def test_untouched_foot_relaxes_to_the_resting_angle_and_the_pam_stays_empty(fmu_dir):
    """No stimulation, no inflation, exhaust open (the safe state): the foot falls from 0 to
    the static equilibrium of the ankle's passive and gravity moments, ever closer, and the
    PAM stays at atmospheric pressure (the falling foot stretches it: a few hundred Pa while
    the air leaves, against 600 kPa full scale)."""
    rest = static_equilibrium(make_params(ANKLE))
    with make(fmu_dir) as patient:
        patient.set_valves(0.0, 1.0)
        samples = walk(patient, 0.0, 4.0)
    theta = np.array([s.theta for s in samples])
    distance = np.abs(theta - rest)[99::100]  # at 1, 2, 3, 4 s
    assert rest < -10 * DEG and theta[0] > -1 * DEG
    assert np.all(np.diff(distance) < 0) and distance[-1] < 0.1 * DEG
    assert max(abs(s.pressure) for s in samples) < 1e3 and abs(samples[-1].pressure) < 50.0


def test_full_inflation_raises_the_pressure_and_lifts_the_foot(fmu_dir):
    """Inflate duty 1 from t = 1 s: hundreds of kPa within 0.5 s and the foot above rest."""
    with make(fmu_dir) as patient:
        patient.set_valves(0.0, 1.0)
        before = walk(patient, 0.0, 1.0)[-1]
        patient.set_valves(1.0, 0.0)
        after = walk(patient, 1.0, 1.5)[-1]
    assert before.pressure < 50.0 and after.pressure > 300e3
    assert after.theta > before.theta + 10 * DEG


def _theta_after_stimulation(fmu_dir, current: float, active: bool) -> tuple[float, float]:
    with make(fmu_dir) as patient:
        patient.set_valves(0.0, 1.0)
        walk(patient, 0.0, 0.5)
        patient.set_stimulation(300.0, current, active)
        theta = walk(patient, 0.5, 1.2)[-1].theta
        applied = patient.history()["pulse_width"].iloc[-1]
    return theta, applied


def test_stimulation_lifts_the_foot_and_no_current_or_inactive_does_nothing(fmu_dir):
    """300 us at the calibrated 40 mA lifts the foot; at 0 mA or with the channel inactive
    the model receives 0 us and the angle is the unstimulated one, bit for bit; 20 mA is
    150 us, 80 mA is capped at 300 us."""
    none, _ = _theta_after_stimulation(fmu_dir, 40.0, False)
    full, applied = _theta_after_stimulation(fmu_dir, 40.0, True)
    zero, applied_zero = _theta_after_stimulation(fmu_dir, 0.0, True)
    half, applied_half = _theta_after_stimulation(fmu_dir, 20.0, True)
    assert full > none + 10 * DEG and none < half < full
    assert zero == none and applied_zero == 0.0
    assert (applied, applied_half) == (300.0, 150.0)
    assert effective_pulse_width(300.0, 80.0, True, 40.0) == 300.0
    assert effective_pulse_width(300.0, 40.0, False, 40.0) == 0.0


def test_the_same_inputs_give_master_runs_angle_and_pressure(fmu_dir):
    """Commands applied at their times (``now=``) give the angle and pressure of a
    ``cosim.Master.run`` of the plant alone with those inputs as functions of time: seated,
    the gait's ground contact is zero, so the two engines agree to the last bit."""
    def pulse(t):
        return 250.0 if 0.2 - _EDGE <= t < 0.8 - _EDGE else 0.0

    def inflate(t):
        return 1.0 if 0.5 - _EDGE <= t < 0.9 - _EDGE else 0.0

    inputs = {"muscle.pulse_width": pulse, "pam_valve.valve_inflate": inflate,
              "pam_valve.valve_exhaust": lambda t: 1.0 - inflate(t), "ankle.torque_ext": 0.0}
    with Master(plant_system(fmu_dir), H, inputs=inputs,
                record=["ankle.theta", "pam_valve.pressure"], record_interval=0.01) as master:
        run = master.run(1.5)
    with make(fmu_dir) as patient:
        patient.set_valves(0.0, 1.0)
        samples = [patient.sample(0.0)]
        for i in range(1, 151):
            t = i * 0.01
            if abs(t - 0.2) < _EDGE:
                patient.set_stimulation(250.0, 40.0, True, now=t)
            if abs(t - 0.8) < _EDGE:
                patient.set_stimulation(250.0, 40.0, False, now=t)
            if abs(t - 0.5) < _EDGE:
                patient.set_valves(1.0, 0.0, now=t)
            if abs(t - 0.9) < _EDGE:
                patient.set_valves(0.0, 1.0, now=t)
            samples.append(patient.sample(t))
    assert np.array_equal([s.t for s in samples], run["time"])
    assert np.array_equal([s.theta for s in samples], run["ankle.theta"])
    assert np.array_equal([s.pressure for s in samples], run["pam_valve.pressure"])
    assert run["ankle.theta"].max() > 0.0  # the commands did act


def test_measured_angle_is_theta_within_the_noise_bound(fmu_dir):
    """With the paper's ±1.8°: foot - shank - (foot offset - shank offset) is within 1.8° of
    theta, and the noise is really there (it comes near its bound); each IMU's own noise is
    within half of it. Without noise the measured angle is theta."""
    a = IMU_ACCURACY
    with make(fmu_dir, noise_amplitude=a, mount_offset_amplitude=5 * DEG) as patient:
        patient.set_stimulation(200.0, 40.0, True)
        samples = walk(patient, 0.0, 2.0)
        shank_offset, foot_offset = patient.mount_offsets
    error = np.array([s.foot_pitch - s.shank_pitch - (foot_offset - shank_offset) - s.theta
                      for s in samples])
    shank_noise = np.array([s.shank_pitch - shank_offset for s in samples])  # seated: vertical
    assert np.all(np.abs(error) <= a + 1e-12) and np.abs(error).max() > 0.7 * a
    assert np.all(np.abs(shank_noise) <= a / 2 + 1e-12) and np.abs(shank_noise).max() > 0.4 * a
    assert abs(np.mean(error)) < 0.1 * a  # zero mean
    with make(fmu_dir, mount_offset_amplitude=5 * DEG) as quiet:
        samples = walk(quiet, 0.0, 0.5)
        shank_offset, foot_offset = quiet.mount_offsets
    assert all(abs(s.foot_pitch - s.shank_pitch - (foot_offset - shank_offset) - s.theta)
               < 1e-12 for s in samples)
    assert all(s.shank_pitch == shank_offset and s.shank_rate == 0.0 for s in samples)


def test_noise_and_mount_offsets_are_seeded(fmu_dir):
    """The same seed gives the same samples; another seed other offsets and noise."""
    def run(seed):
        with make(fmu_dir, noise_amplitude=IMU_ACCURACY, mount_offset_amplitude=5 * DEG,
                  seed=seed) as patient:
            return patient.mount_offsets, walk(patient, 0.0, 0.1)

    offsets, first = run(7)
    again_offsets, again = run(7)
    other_offsets, other = run(8)
    assert offsets == again_offsets and first == again
    assert other_offsets != offsets and other != first
    assert all(0.0 < abs(o) <= 5 * DEG for o in offsets + other_offsets)


def test_time_never_goes_backwards_and_a_long_stall_is_an_overrun(fmu_dir):
    """Jittery wall times (some earlier than the last, the first before t0): the simulation
    time is the last grid time of the latest wall time, never less than before nor than 0.
    A 5 s stall advances by max_advance only, counts one overrun, and the patient follows the
    clock from there (no catch-up)."""
    rng = np.random.default_rng(3)
    wall = np.cumsum(rng.uniform(0.0, 0.004, 300)) + rng.uniform(-0.003, 0.0, 300)
    with make(fmu_dir, max_advance=0.1) as patient:
        times = [patient.sample(now).t for now in wall]
        latest = np.maximum.accumulate(wall)
        assert np.all(np.diff(times) >= 0.0)
        expected = np.maximum(np.floor(latest / H + 1e-9), 0.0) * H
        assert wall[0] < 0.0 and np.allclose(times, expected, rtol=0, atol=1e-12)
        assert patient.overruns == 0
        start = patient.t
        now = latest[-1] + 5.0
        assert patient.sample(now).t == pytest.approx(start + 0.1, abs=1e-12)
        assert patient.overruns == 1
        assert patient.sample(now + 0.02).t == pytest.approx(start + 0.12, abs=1e-12)
        assert patient.overruns == 1


def test_clock_scale_is_simulation_seconds_per_wall_second(fmu_dir):
    with make(fmu_dir, clock_scale=2.5) as patient:
        samples = walk(patient, 0.0, 0.4, dt=0.004)
        assert [s.t for s in samples] == pytest.approx(np.arange(1, 101) * 0.01, abs=1e-12)
        assert len(patient.history()) == 200  # a row every 5 ms of simulation
        assert patient.overruns == 0


def test_standing_phase_holds_the_calibration_posture(fmu_dir):
    """0.5 s standing: theta 0, heel on the ground, the IMUs read their offsets, and an
    inflation command has no effect until the plant starts; then the seated foot drops."""
    with make(fmu_dir, standing_time=0.5, mount_offset_amplitude=5 * DEG) as patient:
        patient.set_valves(1.0, 0.0)
        standing = walk(patient, 0.0, 0.49)
        patient.set_valves(0.0, 1.0)
        seated = walk(patient, 0.49, 1.5)
        offsets = patient.mount_offsets
        history = patient.history()
    assert all(s.theta == 0.0 and s.pressure == 0.0 and s.footswitch for s in standing)
    assert all((s.shank_pitch, s.foot_pitch) == offsets for s in standing)
    assert not any(s.footswitch for s in seated)
    assert seated[-1].theta < -5 * DEG
    rows = history["standing"] == 1.0
    assert rows.sum() == 100 and history["plant_time"][rows].isna().all()
    assert history["plant_time"][~rows].iloc[0] == 0.0
    commanded = history["time"] < 0.49 - _EDGE
    assert (history["valve_inflate"][commanded] == 1.0).all()  # recorded, though no effect


def test_shank_trajectory_is_the_documented_cosine():
    """+25° at heel strike, -50° at toe-off, back at the cycle's end; the rate is the slope."""
    g = make_params(GAIT)
    T, ts = g.cycle_period, g.t_swing
    assert shank_trajectory(0.0, T, ts)[0] == pytest.approx(SHANK_AT_HEEL_STRIKE)
    assert shank_trajectory(ts, T, ts)[0] == pytest.approx(SHANK_AT_TOE_OFF)
    assert shank_trajectory(T, T, ts)[0] == pytest.approx(SHANK_AT_HEEL_STRIKE)
    for c in np.linspace(0.01, T - 0.01, 37):
        slope = (shank_trajectory(c + 1e-6, T, ts)[0] - shank_trajectory(c - 1e-6, T, ts)[0])
        assert shank_trajectory(c, T, ts)[1] == pytest.approx(slope / 2e-6, rel=1e-5, abs=1e-6)


def test_walking_gives_heel_contact_and_the_shank_over_the_cycle(fmu_dir):
    """Periodic gait from t = 0: the heel is down from heel strike to 30 % of the cycle, and
    the shank IMU reads the documented trajectory (no offsets, no noise); the foot IMU is the
    shank plus theta, in stance near the normative curve the ground holds it to."""
    g = make_params(GAIT)
    with make(fmu_dir, mode="walking") as patient:
        samples = walk(patient, 0.0, 2 * g.cycle_period)
    for s in samples:
        c = round(s.t % g.cycle_period, 9)
        assert s.footswitch == (c < HEEL_RISE * g.cycle_period), s.t
        pitch, rate = shank_trajectory(c, g.cycle_period, g.t_swing)
        assert s.shank_pitch == pytest.approx(pitch, abs=1e-9)
        assert s.shank_rate == pytest.approx(rate, abs=1e-6)
        assert s.foot_pitch == pytest.approx(s.shank_pitch + s.theta, abs=1e-12)
    assert any(s.footswitch for s in samples) and not all(s.footswitch for s in samples)


def test_history_records_the_true_trajectory(fmu_dir):
    """Rows every record_interval with the state and the commands applied; the seated foot
    falling past the trigger angle starts a triggered cycle of the gait FMU."""
    with make(fmu_dir, record_interval=0.01) as patient:
        patient.set_valves(0.3, 0.0)
        patient.set_stimulation(100.0, 30.0, True)
        walk(patient, 0.0, 0.5)
        patient.set_stimulation(0.0, 30.0, False)
        patient.set_valves(0.0, 1.0)
        walk(patient, 0.5, 2.0)
        history = patient.history()
    assert list(history.columns) == ["time", "plant_time", "standing", "theta", "theta_dot",
                                     "pressure", "pulse_width", "pulse_width_command",
                                     "current", "valve_inflate", "valve_exhaust", "cycle_time",
                                     "cycle_index", "fitness", "activation"]
    assert history.attrs["units"]["pressure"] == "Pa" and len(history) == 200
    assert np.allclose(np.diff(history["time"]), 0.01)
    early = history[history["time"] < 0.5 - _EDGE]
    assert (early["pulse_width"] == 75.0).all() and (early["pulse_width_command"] == 100.0).all()
    assert (early["valve_inflate"] == 0.3).all() and (early["current"] == 30.0).all()
    # stimulated, the muscle's activation rises (G(s)); it decays after
    assert early["activation"].iloc[-1] > 0.05 and history["activation"].iloc[0] == 0.0
    assert history["activation"].iloc[-1] < 0.01
    trigger = make_params(GAIT).trigger_angle
    started = history[history["cycle_index"] >= 0.0]
    assert len(started) > 0 and history["cycle_index"].iloc[0] == -1.0
    assert started["theta"].iloc[0] <= trigger + 1e-3  # triggered where the foot passed it


def test_a_timed_command_acts_from_its_arrival_and_its_lateness_is_kept(fmu_dir):
    """A command given with ``now`` acts from the 1 ms step at or before it (lateness in
    (-1 ms, 0]); one whose ``now`` the model has already passed (another thread advanced it)
    acts from the model's time, late by the difference, and is counted so."""
    with make(fmu_dir) as patient:
        patient.sample(0.1)
        patient.set_stimulation(100.0, 20.0, True, now=0.1234)
        patient.sample(0.2)
        patient.set_stimulation(0.0, 20.0, False, now=0.19)
        early, late = patient.command_lateness
    assert -1e-3 < early <= 1e-12 and early == pytest.approx(0.123 - 0.1234, abs=1e-9)
    assert late == pytest.approx(0.01, abs=1e-9)


def test_the_record_is_written_whole_with_its_clock(fmu_dir, tmp_path):
    """patient.csv is the history; patient.json its clock (t0 on the monotonic clock, the
    scale and steps) and the commands' lateness; no partial file is left."""
    with make(fmu_dir, record_interval=2e-3, clock_scale=0.5) as patient:
        patient.sample(0.1)
        patient.set_stimulation(80.0, 20.0, True, now=0.1)
        patient.sample(0.2)
        csv, clock = write_patient_record(patient, tmp_path / "rec")
        history = patient.history()
    assert (csv.name, clock.name) == (PATIENT_CSV, PATIENT_JSON)
    assert len(pd.read_csv(csv)) == len(history) == 50
    meta = json.loads(clock.read_text())
    assert meta["t0_monotonic"] == 0.0 and meta["clock_scale"] == 0.5
    assert meta["record_interval"] == 2e-3 and meta["overruns"] == 0
    assert meta["stimulation_lateness"]["count"] == 1
    assert sorted(p.name for p in (tmp_path / "rec").iterdir()) == [PATIENT_CSV, PATIENT_JSON]


def test_two_threads_share_the_patient(fmu_dir):
    """The stimulator's and the board's threads at once: no error, time only forward."""
    errors: list[BaseException] = []
    times: list[float] = []
    with make(fmu_dir) as patient:
        def commands():
            try:
                for i in range(400):
                    patient.set_stimulation(float(i % 300), 40.0, i % 2 == 0)
                    patient.set_valves((i % 10) / 10, 0.0)
            except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
                errors.append(exc)

        thread = threading.Thread(target=commands)
        thread.start()
        for i in range(1, 201):
            times.append(patient.sample(i * 0.005).t)
        thread.join()
    assert not errors and np.all(np.diff(times) > 0.0) and times[-1] == pytest.approx(1.0)


@pytest.mark.parametrize("fields,match", [
    ({"mode": "running"}, "mode = 'running': allowed seated, walking"),
    ({"clock_scale": 0.0}, r"clock_scale = 0.0: allowed \(0"),
    ({"standing_time": 0.0015}, "standing_time = 0.0015 s is not a multiple"),
    ({"seed": -1}, "seed = -1: allowed an integer >= 0"),
    ({"overrides": {"gait": {"triggered": 0.0}}}, "gait.triggered is the patient's"),
    ({"overrides": {"ankle": {"no_such": 1.0}}}, "no_such"),
    ({"parameter_set": "nonesuch"}, "nonesuch"),
    ({"colour": "red"}, "unknown patient option"),
])
def test_bad_options_are_refused_with_the_field_and_range(fmu_dir, fields, match):
    with pytest.raises((SettingsError, ParameterSetError, ValueError), match=match):
        VirtualPatient.from_options(PatientOptions(fmu_dir=fmu_dir), **fields)


def test_bad_commands_are_refused(fmu_dir):
    with make(fmu_dir) as patient:
        with pytest.raises(SettingsError, match=r"inflate_duty = 1.5: allowed \[0, 1\]"):
            patient.set_valves(1.5, 0.0)
        with pytest.raises(SettingsError, match="pulse_width_us = -1"):
            patient.set_stimulation(-1.0, 40.0, True)
        with pytest.raises(SettingsError, match="current_mA = nan"):
            patient.set_stimulation(100.0, math.nan, True)
        assert patient.sample(0.01).t == pytest.approx(0.01)  # still running
