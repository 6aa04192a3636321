"""The ankle FMU's inputs over a step: torques extrapolated from the last two communication
points (``extrapolate_torques``), the contact angle moved at its rate, the memory of the previous
point through initialisation, reset, discards and rollback (dropfoot/fmi/ankle_slave.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_harness import Driven
from scipy.integrate import solve_ivp

from dropfoot.model.backend import MATH
from dropfoot.model.parameters import ANKLE, make_params
from dropfoot.model.subsystems import ANKLE_SUBSYSTEM

P = make_params(ANKLE)
KNEE_EXTENDED = {"knee_flexion": 0.0}
"""The ramp's torques (8-14 N.m) lift a knee-flexed foot, whose passive moment resists
dorsiflexion less, to +20 deg with a 10 deg overshoot, where the 1 ms RK4 substep's own
truncation error (4e-6 rad, 66x smaller at 0.25 ms) hides the extrapolation's. The ramp test is
of the extrapolation, so it drives the stiffer knee-extended ankle (+7 deg), as it did before
the knee-flexed default."""
TORQUES = ["torque_fes", "torque_pam"]
MEMORY = ["state.previous_torque_fes", "state.previous_torque_pam", "state.previous_step"]
ANGLES = ["theta", "theta_dot"]


def ramp(t: float) -> dict[str, float]:
    """Torques linear in time: what extrapolation from two points reproduces exactly."""
    return {"torque_fes": 2.0 + 40.0 * t, "torque_pam": 6.0 - 25.0 * t}


def wobble(t: float) -> dict[str, float]:
    """Torques far from linear (for the tests that need the two modes to differ)."""
    return {"torque_fes": 3.0 + 4.0 * math.sin(9.0 * t), "torque_pam": 2.0 * math.cos(13.0 * t)}


def _ankle(fmu_dir, **params) -> Driven:
    return Driven(fmu_dir / "ankle.fmu", params=params or None).initialize()


def _run(fmu: Driven, steps, torques=ramp) -> np.ndarray:
    """Set the torques of each communication point, step; the angles after every step."""
    rows = []
    for h in steps:
        fmu.set(torques(fmu.time))
        fmu.step(h)
        rows.append(fmu.get(ANGLES))
    return np.array(rows)


def _exact(steps, held_first: bool, p=P) -> np.ndarray:
    """The ankle under the continuous ramp (tight LSODA), the first step held at its start
    value when ``held_first``: the angles at the communication points."""
    def rhs(t, x, hold_at=None):
        u = ramp(t if hold_at is None else hold_at)
        return ANKLE_SUBSYSTEM.derivatives(list(x), [u["torque_fes"], u["torque_pam"], 0.0,
                                                     0.0, 0.0, 0.0, 0.0], p, MATH)

    x, t, rows = np.array([p.theta_start, p.theta_dot_start]), 0.0, []
    for k, h in enumerate(steps):
        hold = 0.0 if (held_first and k == 0) else None
        sol = solve_ivp(rhs, (t, t + h), x, args=(hold,), method="LSODA", rtol=1e-11,
                        atol=1e-12)
        x, t = sol.y[:, -1], t + h
        rows.append(x)
    return np.array(rows)


@pytest.mark.parametrize("steps", [[0.01] * 40, [0.005, 0.015, 0.0025, 0.0175] * 10],
                         ids=["equal", "varying"])
def test_extrapolation_is_exact_for_a_linear_ramp(fmu_dir, steps):
    """Torques linear in time, sampled at the communication points: from the second step on the
    FMU integrates the ramp itself, whatever the step sizes (slope = difference of the last two
    points over the step between them); the first step holds. Holding errs ~1000x more."""
    exact = _exact(steps, held_first=True, p=make_params(ANKLE, KNEE_EXTENDED))
    extrapolated = _run(_ankle(fmu_dir, **KNEE_EXTENDED), steps)
    held = _run(_ankle(fmu_dir, extrapolate_torques=0.0, **KNEE_EXTENDED), steps)
    err_extrapolated = np.abs(extrapolated - exact).max(axis=0)
    err_held = np.abs(held - exact).max(axis=0)
    assert err_extrapolated[0] < 1e-7 and err_extrapolated[1] < 1e-5, err_extrapolated
    assert np.all(err_held > 300.0 * err_extrapolated), (err_held, err_extrapolated)


def test_first_step_holds_after_initialisation_and_reset(fmu_dir):
    """No previous point after initialisation: the first step equals the held one bit for bit;
    after fmi2Reset and a new initialisation the run is the fresh run, bit for bit."""
    steps = [0.005] * 30
    fresh = _ankle(fmu_dir)
    assert fresh.get(MEMORY) == [0.0, 0.0, 0.0]
    first = _run(fresh, steps[:1], wobble)
    held = _run(_ankle(fmu_dir, extrapolate_torques=0.0), steps[:1], wobble)
    assert first.tobytes() == held.tobytes()
    fmu = _ankle(fmu_dir)
    reference = _run(fmu, steps, wobble)
    assert fmu.get(MEMORY)[2] == 0.005
    fmu.slave.reset()
    fmu.slave.setupExperiment(startTime=0.0)
    fmu.slave.enterInitializationMode()
    fmu.slave.exitInitializationMode()
    fmu.time = 0.0
    assert fmu.get(MEMORY) == [0.0, 0.0, 0.0]
    assert _run(fmu, steps, wobble).tobytes() == reference.tobytes()


def test_rollback_restores_the_previous_point(fmu_dir):
    """getFMUstate before a step; take it, and one more with other inputs; setFMUstate and
    repeat it: the same angles bit for bit. Repeated with half the step (step-size control),
    it equals a run that took the half step in the first place."""
    warm = [0.005] * 20
    fmu = _ankle(fmu_dir)
    _run(fmu, warm, wobble)
    saved, memory = fmu.save(), fmu.get(MEMORY)
    taken = _run(fmu, [0.005], wobble)
    fmu.set({"torque_fes": -50.0, "torque_pam": 80.0})
    fmu.step(0.005)
    assert fmu.get(MEMORY) != memory
    fmu.restore(saved)
    assert fmu.get(MEMORY) == memory
    assert _run(fmu, [0.005], wobble).tobytes() == taken.tobytes()
    fmu.restore(saved)
    halved = _run(fmu, [0.0025, 0.0025], wobble)
    other = _ankle(fmu_dir)
    _run(other, warm, wobble)
    direct = _run(other, [0.0025, 0.0025], wobble)
    assert halved.tobytes() == direct.tobytes()


def test_a_discarded_step_does_not_move_the_previous_point(fmu_dir):
    """A non-finite torque is discarded; without any rollback, the valid step that follows is
    the one the FMU would have taken without the bad attempt."""
    warm = [0.005] * 10
    clean = _ankle(fmu_dir)
    _run(clean, warm, wobble)
    expected = _run(clean, [0.005], wobble)
    fmu = _ankle(fmu_dir)
    _run(fmu, warm, wobble)
    memory = fmu.get(MEMORY)
    fmu.set({"torque_fes": math.nan})
    with pytest.raises(FMICallException):
        fmu.step(0.005)
    assert fmu.get(MEMORY) == memory
    assert _run(fmu, [0.005], wobble).tobytes() == expected.tobytes()


def test_the_contact_angle_moves_at_its_rate(fmu_dir):
    """A contact held at an angle moving at a constant rate: the ankle integrates the moving
    anchor (one step of 20 ms against tight LSODA of the same), not the angle held."""
    inputs = {"contact_angle": 0.05, "contact_rate": 1.5, "contact_stiffness": 200.0,
              "contact_damping": 2.0}

    def rhs(t, x, rate):
        u = [0.0, 0.0, 0.0, inputs["contact_angle"] + rate * t, inputs["contact_rate"], 200.0, 2.0]
        return ANKLE_SUBSYSTEM.derivatives(list(x), u, P, MATH)

    def exact(rate):
        return solve_ivp(rhs, (0.0, 0.02), [0.0, 0.0], args=(rate,), rtol=1e-11,
                         atol=1e-12).y[:, -1]

    for extrapolate in (0.0, 1.0):  # the torque switch does not touch the contact
        fmu = _ankle(fmu_dir, extrapolate_torques=extrapolate)
        fmu.set(inputs)
        fmu.step(0.02)
        got = np.array(fmu.get(ANGLES))
        err_moving = np.abs(got - exact(inputs["contact_rate"]))
        err_held = np.abs(got - exact(0.0))
        assert np.all(err_held > 100.0 * err_moving), (err_moving, err_held)
        assert fmu.get(["torque_contact"])[0] == pytest.approx(
            200.0 * (0.05 - got[0]) + 2.0 * (1.5 - got[1]), rel=1e-12)


def test_a_bad_extrapolation_switch_is_refused(fmu_dir):
    """extrapolate_torques must be exactly 0 or 1: refused at initialisation, named."""
    fmu = Driven(fmu_dir / "ankle.fmu", params={"extrapolate_torques": 0.5})
    with pytest.raises(FMICallException):
        fmu.initialize()
    assert any("'extrapolate_torques'" in m and "allowed" in m for _, m in fmu.messages)
