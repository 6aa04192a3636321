"""controller_mpc.fmu (issue 13): the controller interface, its sampling semantics, its
estimator and deadline outputs, rollback, and a short co-simulation with the plant FMUs."""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("casadi")

from fmu_harness import Driven  # noqa: E402

from dropfoot.model.gait_environment import periodic_position  # noqa: E402

INPUTS = ["theta", "theta_dot", "cycle_time", "pressure"]
COMMANDS = ["pulse_width", "valve_inflate", "valve_exhaust", "theta_ref"]
REPORTS = ["fitness_estimate", "activation_estimate", "solve_time", "overruns", "failures"]
H = 0.025


@pytest.fixture(scope="module")
def mpc_fmu(tmp_path_factory):
    from dropfoot.fmi.build import build_mpc_fmu

    return build_mpc_fmu(tmp_path_factory.mktemp("mpc"))


def _inputs(k: int) -> list[float]:
    """A foot dropping through swing and held in stance (not a plant: inputs only)."""
    cycle_time = periodic_position(k * H, 1.1)[1]
    swing = min(max((cycle_time - 0.66) / 0.44, 0.0), 1.0)
    return [-0.24 * math.sin(math.pi * swing), -0.5 * math.cos(math.pi * swing) * (swing > 0),
            cycle_time, 2e4 * swing]


def test_mpc_fmu_passes_validate_as_controller(mpc_fmu):
    """``dropfoot validate --as controller``: the FMI rules and the controller contract."""
    from dropfoot.system.validate import validate

    report = validate(mpc_fmu, "controller")
    assert report.ok, str(report)
    assert not report.warnings, str(report)


def test_commands_meet_the_constraints_and_the_reports_are_exposed(mpc_fmu):
    """44 samples (one cycle): every command within constraints (18) and the valve rule, the
    estimator's fitness in [f_min, 1], no overrun in simulation mode."""
    fmu = Driven(mpc_fmu).initialize()
    rows = []
    for k in range(44):
        fmu.set(dict(zip(INPUTS, _inputs(k))))
        rows.append(fmu.get(COMMANDS + REPORTS))
        fmu.step(H)
    fmu.close()
    out = np.array(rows)
    pulse, inflate, exhaust = out[:, 0], out[:, 1], out[:, 2]
    assert np.all((pulse >= 0) & (pulse <= 300))
    assert np.all((inflate >= 0) & (exhaust >= 0) & (inflate + exhaust <= 1.0))
    assert np.all((out[:, 4] >= 0.2) & (out[:, 4] <= 1.0))
    assert np.all(out[:, 6] > 0) and out[-1, 7] == 0.0
    assert inflate.max() > 0 or pulse.max() > 0  # it acts on a dropping foot


def test_a_read_then_a_step_solve_once_and_fine_steps_hold_the_sample(mpc_fmu):
    """Read at the sample instant, then stepped at 1 ms: the command read is the one held
    until the next instant, and the solve is not repeated (the same solve time is reported)."""
    fmu = Driven(mpc_fmu).initialize()
    for k in range(30):
        fmu.set(dict(zip(INPUTS, _inputs(k))))
        read = fmu.get(COMMANDS + ["solve_time"])
        for _ in range(25):
            fmu.step(0.001)
            if _ < 24:
                assert fmu.get(COMMANDS + ["solve_time"]) == read
    fmu.close()


def test_rollback_replays_identical_commands_and_estimates(mpc_fmu):
    """get/set FMU state carries the estimator, the plan and the counters."""
    fmu = Driven(mpc_fmu).initialize()
    for k in range(26):
        fmu.set(dict(zip(INPUTS, _inputs(k))))
        fmu.step(H)
    saved = fmu.save()

    def replay():
        out = []
        for k in range(26, 36):
            fmu.set(dict(zip(INPUTS, _inputs(k))))
            out.append(fmu.get(COMMANDS + ["fitness_estimate", "activation_estimate"]))
            fmu.step(H)
        return out

    first = replay()
    fmu.restore(saved)
    assert replay() == first
    fmu.close()


def test_a_missed_deadline_applies_the_shifted_plan_and_is_counted(mpc_fmu):
    """realtime = 1 with a deadline no solve can meet (1 us): every sample overruns, the
    ``overruns`` output counts them, a warning is logged, and the commands (the shifted plans)
    still meet the constraints."""
    fmu = Driven(mpc_fmu, params={"realtime": 1.0, "deadline": 1e-6}).initialize()
    for k in range(10):
        fmu.set(dict(zip(INPUTS, _inputs(26 + k))))
        got = fmu.get(COMMANDS + REPORTS)
        assert 0 <= got[0] <= 300 and got[1] + got[2] <= 1.0
        fmu.step(H)
    assert fmu.get(["state.held_overruns"]) == [10.0]  # the ten samples taken
    assert any("deadline" in m for _, m in fmu.messages)
    fmu.close()


def test_short_cosimulation_with_the_plant_fmus(mpc_fmu, fmu_dir):
    """One gait cycle with the plant and gait FMUs through our master, the MPC FMU given by
    path: no constraint violation and a swing that is tracked (accuracy above the drop-foot
    baseline's -85 %)."""
    from dropfoot.sim.cosimulation import SimulationSettings, run_simulation

    run = run_simulation(SimulationSettings(str(mpc_fmu), 1), fmu_dir)
    cycles = run.cycles
    assert len(cycles) == 1 and int(cycles["violations"].sum()) == 0
    assert cycles["accuracy"].iloc[0] > 0.0
