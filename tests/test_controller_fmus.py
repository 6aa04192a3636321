"""The controller FMUs run the shared law of eq. (21) exactly, with the documented interface."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from dropfoot.control import PidState
from dropfoot.controllers import CONTROLLER_LAWS, controller_sample
from dropfoot.parameters import make_params
from fmu_harness import Driven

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


@pytest.mark.parametrize("name", NAMES)
def test_fmu_reproduces_the_shared_law_sample_by_sample(fmu_dir, name):
    """At every 40 Hz sample the FMU's commands equal controller_sample's, PID state included."""
    law = CONTROLLER_LAWS[name]
    p = make_params(law.parameters)
    fmu = Driven(fmu_dir / f"controller_{name}.fmu").initialize()
    pid = PidState()
    rows = _trajectory(88)
    for row in rows:
        fmu.set(dict(zip(INPUTS, row)))
        got = fmu.get(OUTPUTS)
        expected, pid = controller_sample(law, p, pid, row[0], row[2], H)
        assert got == pytest.approx([expected.pulse_width, expected.valve_inflate,
                                     expected.valve_exhaust, expected.theta_ref], abs=1e-12)
        fmu.step(H)
    fmu.close()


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
    fmu = Driven(fmu_dir / "controller_pam.fmu", params={"t_pc": 0.11, "t_pr": 0.5}).initialize()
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


def test_rollback_restores_the_pid(fmu_dir):
    """Get/set FMU state restores the PID memory: replayed commands are identical."""
    fmu = Driven(fmu_dir / "controller_hybrid.fmu").initialize()
    rows = _trajectory(88)
    for row in rows[:30]:
        fmu.set(dict(zip(INPUTS, row)))
        fmu.step(H)
    saved = fmu.slave.getFMUstate()

    def replay():
        out = []
        for row in rows[30:]:
            fmu.set(dict(zip(INPUTS, row)))
            out.append(fmu.get(OUTPUTS))
            fmu.step(H)
        return out

    first = replay()
    fmu.slave.setFMUstate(saved)
    assert replay() == first
    assert any(o[0] > 0 for o in first)
