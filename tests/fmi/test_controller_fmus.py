"""The controller FMUs run the shared law of eq. (21) exactly, with the documented interface."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_harness import Driven

from dropfoot.control.laws import CONTROLLER_LAWS, controller_sample
from dropfoot.control.pid import PidState
from dropfoot.model.gait import reference_angle
from dropfoot.model.gait_environment import periodic_position
from dropfoot.model.parameters import make_params

INPUTS = ["theta", "theta_dot", "cycle_time", "pressure"]
OUTPUTS = ["pulse_width", "valve_inflate", "valve_exhaust", "theta_ref"]
NAMES = ["hybrid", "fes", "pam", "none"]
H = 0.025


def _trajectory(n: int) -> np.ndarray:
    """Two cycles of a plausible measured ankle: drops at toe-off, lifts in swing."""
    t = np.arange(n) * H
    cycle_time = np.mod(t, 1.1)
    theta = -0.25 * np.sin(math.pi * np.clip((cycle_time - 0.6) / 0.5, 0, 1)) + 0.02 * np.sin(9 * t)
    return np.column_stack([theta, np.gradient(theta, H), cycle_time, np.full_like(t, 1e5)])


def test_fes_pulses_only_in_the_window_and_within_range(fmu_dir):
    """FES commands are 0 outside [t_swing, t_swing + 0.5) and always within 0..300 us."""
    fmu = Driven(fmu_dir / "controller_fes.fmu").initialize()
    active = []
    for row in _trajectory(88):
        fmu.set(dict(zip(INPUTS, row)))
        u = fmu.get(["pulse_width"])[0]
        assert 0.0 <= u <= 300.0
        in_window = 0.66 <= row[2] < 1.16
        if not in_window:
            assert u == 0.0
        active.append(u > 0)
        fmu.step(H)
    assert any(active)


@pytest.mark.parametrize("name", ["none", "fes"])
def test_controllers_without_pam_keep_it_vented(fmu_dir, name):
    """No-PAM controllers never open the inflate valve and keep the exhaust open."""
    fmu = Driven(fmu_dir / f"controller_{name}.fmu").initialize()
    for row in _trajectory(60):
        fmu.set(dict(zip(INPUTS, row)))
        assert fmu.get(["valve_inflate", "valve_exhaust"]) == [0.0, 1.0]
        fmu.step(H)


def test_pam_valve_timing_with_fractional_switching(fmu_dir):
    """Inflate over [t_pc, t_pr): a switching time inside a period gives a fractional duty."""
    fmu = Driven(fmu_dir / "controller_pam.fmu",
                 params={"t_pc": 0.11, "t_pr": 0.5, "valve_origin": 0.0}).initialize()
    duties = {}
    for k in range(44):
        fmu.set({"cycle_time": k * H})
        duties[k] = fmu.get(["valve_inflate", "valve_exhaust"])
        fmu.step(H)
    assert duties[0] == [0.0, 1.0]
    assert duties[4][0] == pytest.approx((0.125 - 0.11) / H)  # [0.100, 0.125) holds t_pc
    assert duties[10] == [1.0, 0.0]
    assert sum(d[0] for d in duties.values()) * H == pytest.approx(0.5 - 0.11)


def test_controller_refuses_swing_outside_the_cycle(fmu_dir):
    """t_swing >= cycle_period is refused at initialisation, naming the parameter."""
    fmu = Driven(fmu_dir / "controller_hybrid.fmu", params={"t_swing": 2.0})
    with pytest.raises(FMICallException):
        fmu.initialize()
    assert any("'t_swing'" in m and "allowed" in m for _, m in fmu.messages)


def test_controller_refuses_exhaust_before_inflation(fmu_dir):
    """t_pc > t_pr (Table 5's N/A cells) is refused at initialisation, naming both."""
    fmu = Driven(fmu_dir / "controller_pam.fmu", params={"t_pc": 0.8, "t_pr": 0.3})
    with pytest.raises(FMICallException):
        fmu.initialize()
    assert any("'t_pc'" in m and "'t_pr'" in m for _, m in fmu.messages)


READINGS = {"pid_form": 1.0, "valve_origin": 1.0, "ki_sample": 0.2, "kd_sample": 40.0}
"""The other reading of each option, with per-sample gains that differ from the continuous."""


def test_controller_runs_the_other_readings_as_the_law(fmu_dir):
    """Per-sample PID and toe-off valve times set as FMU parameters: the FMU's commands are
    the shared law's, sample by sample."""
    fmu = Driven(fmu_dir / "controller_hybrid.fmu", params=READINGS).initialize()
    rows = _trajectory(88)
    expected = _law_chain("hybrid", rows, make_params(CONTROLLER_LAWS["hybrid"].parameters,
                                                      READINGS))
    for row, want in zip(rows, expected):
        fmu.set(dict(zip(INPUTS, row)))
        assert fmu.get(OUTPUTS) == pytest.approx(want, abs=1e-12)
        fmu.step(H)
    assert max(w[0] for w in expected) > 0.0 and max(w[1] for w in expected) > 0.0
    fmu.close()


@pytest.mark.parametrize("name", ["pid_form", "valve_origin"])
def test_controller_refuses_an_option_between_readings(fmu_dir, name):
    """An option other than exactly 0 or 1 is refused at initialisation, naming it."""
    fmu = Driven(fmu_dir / "controller_hybrid.fmu", params={name: 0.5})
    with pytest.raises(FMICallException):
        fmu.initialize()
    assert any(f"'{name}'" in m and "in {0, 1}" in m for _, m in fmu.messages)


# -- sampled, zero-order-hold semantics under any master and any step dividing the sample period --
MS = 1e-3
PER_SAMPLE = 25  # 1 ms communication steps per 25 ms sample


def _inputs_at(t: float) -> list[float]:
    """Inputs of the measured ankle at time ``t`` (changing at every millisecond)."""
    cycle_time = periodic_position(t, 1.1)[1]
    theta = (-0.25 * math.sin(math.pi * min(max((cycle_time - 0.6) / 0.5, 0.0), 1.0))
             + 0.02 * math.sin(9 * t))
    return [theta, 0.18 * math.cos(9 * t), cycle_time, 1e5]


def _law_chain(name: str, rows, p=None):
    """Commands of each sample by controller_sample, from the given inputs of each sample."""
    law = CONTROLLER_LAWS[name]
    p = p or make_params(law.parameters)
    pid, out = PidState(), []
    for row in rows:
        commands, pid = controller_sample(law, p, pid, row[0], row[2], H)
        out.append([commands.pulse_width, commands.valve_inflate, commands.valve_exhaust,
                    commands.theta_ref])
    return out


@pytest.mark.parametrize("name", ["hybrid", "pam"])
def test_fine_steps_with_changing_inputs_change_commands_only_at_sample_instants(fmu_dir, name):
    """Stepped at 1 ms (times summed step by step, with their round-off), inputs set every 1 ms:
    read after the set, the commands are those of sample k from the inputs at t_k, from t_k
    until t_k+1, whatever the inputs in between."""
    fmu = Driven(fmu_dir / f"controller_{name}.fmu").initialize()
    n_samples = 50
    expected = _law_chain(name, [_inputs_at(k * H) for k in range(n_samples)])
    for j in range(n_samples * PER_SAMPLE):
        fmu.set(dict(zip(INPUTS, _inputs_at(j * MS))))
        assert fmu.get(OUTPUTS) == pytest.approx(expected[j // PER_SAMPLE], abs=1e-12), j
        fmu.step(MS)
    fmu.close()


@pytest.mark.parametrize("name", NAMES)
def test_fine_steps_with_inputs_held_between_samples_equal_sample_period_steps(fmu_dir, name):
    """1 ms steps with each sample's inputs held until the next sample give, at every 1 ms,
    exactly the commands of 25 ms steps (same PID arithmetic, no round-off difference)."""
    rows = _trajectory(60)
    coarse = Driven(fmu_dir / f"controller_{name}.fmu", "coarse").initialize()
    fine = Driven(fmu_dir / f"controller_{name}.fmu", "fine").initialize()
    for row in rows:
        coarse.set(dict(zip(INPUTS, row)))
        held = coarse.get(OUTPUTS)
        coarse.step(H)
        for _ in range(PER_SAMPLE):
            fine.set(dict(zip(INPUTS, row)))
            assert fine.get(OUTPUTS) == held
            fine.step(MS)
            if _ < PER_SAMPLE - 1:
                assert fine.get(OUTPUTS) == held
    assert [coarse.get(["state.pid_integral", "state.last_sample"])] == [
        fine.get(["state.pid_integral", "state.last_sample"])]
    coarse.close()
    fine.close()


def test_master_without_feedthrough_reads_the_command_of_the_sample_after_its_step(fmu_dir):
    """A master that reads outputs only after fmi2DoStep (libcosim, OMSimulator), stepping at
    1 ms: after doStep(t_k, 1 ms) it reads sample k's command from the inputs at t_k, held until
    the step that ends at t_k+1. There (a sample instant not taken yet) it reads sample k+1
    computed from the inputs it has set, 1 ms old: a master that sets no new input gets the
    feedthrough value of the inputs it gave."""
    name = "hybrid"
    law = CONTROLLER_LAWS[name]
    p = make_params(law.parameters)
    fmu = Driven(fmu_dir / f"controller_{name}.fmu").initialize()
    n_samples = 50
    samples = [_inputs_at(k * H) for k in range(n_samples)]
    expected = _law_chain(name, samples)
    pid = PidState()
    for k in range(n_samples):
        _, after = controller_sample(law, p, pid, samples[k][0], samples[k][2], H)
        for i in range(PER_SAMPLE):
            u = _inputs_at((k * PER_SAMPLE + i) * MS)
            fmu.set(dict(zip(INPUTS, u)))
            fmu.step(MS)
            got = fmu.get(OUTPUTS)
            if i < PER_SAMPLE - 1:
                assert got == pytest.approx(expected[k], abs=1e-12), (k, i)
            else:  # at t_k+1: sample k+1 from the inputs set at t_k+1 - 1 ms
                preview, _ = controller_sample(law, p, after, u[0], u[2], H)
                assert got == pytest.approx([preview.pulse_width, preview.valve_inflate,
                                             preview.valve_exhaust, preview.theta_ref],
                                            abs=1e-12), k
        pid = after
    fmu.close()


def test_pid_derivative_survives_a_master_without_feedthrough(fmu_dir):
    """Derivative-only FES PID (kp = ki = 0), error rising through the window: read after
    doStep(t_k, 1 ms), the pulse is kd (e_k - e_k-1) / T > 0. Recomputing the command after the
    step from the same inputs with the advanced PID (the bug) would give 0 at every sample."""
    kd = 0.5
    gains = {"pid_form": 0.0, "kp": 0.0, "ki": 0.0, "kd": kd}  # the continuous form
    fmu = Driven(fmu_dir / "controller_fes.fmu", params=gains)
    fmu.initialize()
    law = CONTROLLER_LAWS["fes"]
    p = make_params(law.parameters, gains)
    errors, pulses = [], []
    for k in range(16):  # 0.4 s from swing onset, inside the 0.5 s window
        for i in range(PER_SAMPLE):
            t = (k * PER_SAMPLE + i) * MS
            cycle_time = round(0.66 + t, 9)
            theta = -4.0 * t  # falling 229 deg/s: faster than the reference moves
            fmu.set({"theta": theta, "theta_dot": -4.0, "cycle_time": cycle_time})
            if i == 0:
                errors.append(math.degrees(reference_angle(cycle_time, p.cycle_period) - theta))
            fmu.step(MS)
            if i == 0:
                pulses.append(fmu.get(["pulse_width"])[0])
    assert pulses[0] == 0.0  # first sample of the window: no previous error, no derivative
    derivative = [min(max(kd * (b - a) / H, 0.0), p.u_max) for a, b in zip(errors, errors[1:])]
    assert pulses[1:] == pytest.approx(derivative, abs=1e-9)
    assert all(u > 0 for u in pulses[1:])
    fmu.close()


def test_rollback_mid_sample_replays_identical_commands(fmu_dir):
    """Get/set FMU state between sample instants (1 ms steps) restores the PID, the held commands
    and the sample bookkeeping: the replay, read after the set and after the step, is identical."""
    fmu = Driven(fmu_dir / "controller_hybrid.fmu").initialize()
    start = 30 * PER_SAMPLE + 7  # 7 ms after sample 30, in the FES window
    for j in range(start):
        fmu.set(dict(zip(INPUTS, _inputs_at(j * MS))))
        fmu.step(MS)
    saved, saved_time = fmu.slave.getFMUstate(), fmu.time
    states = ["state." + s for s in ("pid_integral", "pid_previous_error", "pid_has_previous",
                                     "time", "last_sample", "held_pulse_width")]
    saved_states = fmu.get(states)

    def replay():
        out = [fmu.get(OUTPUTS)]
        for j in range(start, start + 3 * PER_SAMPLE):
            fmu.set(dict(zip(INPUTS, _inputs_at(j * MS))))
            out.append(fmu.get(OUTPUTS))
            fmu.step(MS)
            out.append(fmu.get(OUTPUTS))
        return out

    first = replay()
    fmu.slave.setFMUstate(saved)
    fmu.time = saved_time
    assert fmu.get(states) == saved_states
    assert replay() == first
    assert len({tuple(o) for o in first}) > 3 and any(o[0] > 0 for o in first)
    fmu.close()


def test_a_step_over_several_samples_takes_each_with_the_held_inputs(fmu_dir):
    """doStep(t, 2 T) takes samples at t and t + T with the inputs set at t (zero-order hold):
    the same as two steps of T with the same inputs."""
    row = {"theta": -0.2, "theta_dot": 0.0, "cycle_time": 0.7, "pressure": 0.0}
    one = Driven(fmu_dir / "controller_hybrid.fmu", "one").initialize()
    two = Driven(fmu_dir / "controller_hybrid.fmu", "two").initialize()
    one.set(row)
    two.set(row)
    one.step(2 * H)
    two.step(H)
    two.step(H)
    names = OUTPUTS + ["state.pid_integral", "state.last_sample", "state.held_pulse_width"]
    assert one.get(names) == two.get(names)
    assert one.get(["state.last_sample"]) == [1.0]
    one.close()
    two.close()


@pytest.mark.parametrize("start", [0.0125, 0.05])
def test_sample_instants_are_multiples_of_the_period_from_any_start_time(fmu_dir, monkeypatch,
                                                                        start):
    """Started between instants, the FMU holds the output start values until the first instant;
    started at one, it samples there."""
    from fmpy.fmi2 import FMU2Slave

    setup = FMU2Slave.setupExperiment
    monkeypatch.setattr(FMU2Slave, "setupExperiment",
                        lambda self, tolerance=None, startTime=0.0, stopTime=None:
                        setup(self, tolerance, start, stopTime))
    fmu = Driven(fmu_dir / "controller_pam.fmu").initialize()
    fmu.time = start
    law = CONTROLLER_LAWS["pam"]
    p = make_params(law.parameters)
    fmu.set({"cycle_time": 0.3})
    fresh, _ = controller_sample(law, p, PidState(), 0.0, 0.3, H)
    fresh = [fresh.pulse_width, fresh.valve_inflate, fresh.valve_exhaust, fresh.theta_ref]
    between = [0.0, 0.0, 1.0, 0.0]  # the outputs' start values
    assert fmu.get(OUTPUTS) == (between if start == 0.0125 else fresh)
    fmu.step(0.0125)  # from 0.0125: no instant in [0.0125, 0.025); from 0.05: takes sample 2
    assert fmu.get(["state.last_sample"]) == [0.0 if start == 0.0125 else 2.0]
    assert fmu.get(OUTPUTS) == fresh  # at the instant 0.025, or held from 0.05
    fmu.close()


def test_sample_instants_tolerate_round_off():
    """A time within 1e-9 s of k T is instant k; a step [t, t + h) holds the instants from t
    (within round-off) up to, not including, t + h (within round-off)."""
    from dropfoot.model.timegrid import first_sample_from, sample_at

    assert sample_at(sum([MS] * 25), H) == 1  # 0.025000000000000015
    assert sample_at(3 * H - 5e-10, H) == 3 and sample_at(3 * H + 5e-10, H) == 3
    assert sample_at(3 * H + 1e-6, H) is None
    long_run = sum([MS] * 660_000)  # 660 s of 1 ms steps, summed: drifts by about 1e-8 s
    assert abs(long_run - 660.0) > 1e-9 and sample_at(long_run, H) == 26_400
    assert first_sample_from(3 * H - 5e-10, H) == 3 and first_sample_from(3 * H + 5e-10, H) == 3
    assert first_sample_from(3 * H + 1e-6, H) == 4
    t = sum([MS] * 49)  # a step [t, t + 1 ms) ending at instant 2 (summed: 0.05000000000000003)
    assert list(range(first_sample_from(t, H), first_sample_from(t + MS, H))) == []
    assert list(range(first_sample_from(t + MS, H), first_sample_from(t + 2 * MS, H))) == [2]
