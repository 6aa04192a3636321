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


PATIENT = {"muscle": {"u_threshold": 65.0, "tau_fat": 15.0, "fitness_start": 0.8},
           "ankle": {"inertia": 0.025, "damping": 1.1}, "gait": {"contact_stiffness": 150.0}}
"""A non-default patient (recruitment, fatigue, foot, ground contact)."""


def _model_params(patient) -> dict[str, float]:
    from dropfoot.control.mpc.spec import model_parameter_name

    return {model_parameter_name(c, k): v for c, values in patient.items()
            for k, v in values.items()}


def _fmu_samples(fmu_path, params, n: int = 40):
    fmu = Driven(fmu_path, params=params).initialize()
    rows = []
    for k in range(n):
        fmu.set(dict(zip(INPUTS, _inputs(20 + k))))
        rows.append(fmu.get(COMMANDS + ["fitness_estimate", "activation_estimate"]))
        fmu.step(H)
    fmu.close()
    return np.array(rows)


def _controller_samples(patient, n: int = 40):
    from dropfoot.control.mpc.controller import MpcController

    gait = patient.get("gait", {})
    controller = MpcController(plant={c: v for c, v in patient.items() if c != "gait"},
                               gait=gait)
    rows = []
    for k in range(n):
        theta, theta_dot, cycle_time, pressure = _inputs(20 + k)
        out = controller.sample(theta, theta_dot, cycle_time, pressure)
        rows.append([out.pulse_width, out.valve_inflate, out.valve_exhaust, out.theta_ref,
                     out.x_hat[2], out.x_hat[0]])
    return np.array(rows)


def test_the_fmus_prediction_model_is_the_patient_set_on_its_model_parameters(mpc_fmu):
    """``model.<component>.<name>`` parameters set on the FMU are the patient the MPC predicts:
    40 samples of the FMU equal (1e-9) those of ``MpcController(plant=patient)`` fed the same
    inputs, and differ from the default patient's (the model did change what it computes)."""
    got = _fmu_samples(mpc_fmu, _model_params(PATIENT))
    np.testing.assert_allclose(got, _controller_samples(PATIENT), rtol=1e-9, atol=1e-9)
    default = _controller_samples({})
    assert np.abs(got - default).max() > 1e-3


def test_the_fmu_declares_every_plant_parameter_with_the_tables_default_and_unit(mpc_fmu):
    """Every muscle, PAM/valve and ankle parameter and the gait's contact stiffness and damping
    is an FMU parameter ``model.<component>.<name>`` with its table's default and unit."""
    from fmpy import read_model_description

    from dropfoot.model.parameters import ANKLE, GAIT, MUSCLE, PAM_VALVE

    declared = {v.name: v for v in read_model_description(str(mpc_fmu)).modelVariables}
    tables = {"muscle": MUSCLE, "pam_valve": PAM_VALVE, "ankle": ANKLE,
              "gait": [p for p in GAIT if p.name.startswith("contact_")]}
    for component, table in tables.items():
        for p in table:
            v = declared[f"model.{component}.{p.name}"]
            assert v.causality == "parameter" and float(v.start) == p.default
            assert (v.unit or v.declaredType.unit) == p.unit


def test_the_orthosis_binds_the_patient_to_the_mpcs_model_parameters(mpc_fmu, tmp_path):
    """Wiring the MPC FMU into the orthosis with a patient's values binds them to its
    ``model.*`` parameters (so ``--params patient.ssv`` reaches the prediction); a model value
    set on the controller itself is kept (a deliberately mismatched model)."""
    from dropfoot.system.orthosis import orthosis_system

    system = orthosis_system(tmp_path, mpc_fmu, {
        **{c: dict(v) for c, v in PATIENT.items()},
        "controller": {"model.ankle.damping": 0.9}})
    bound = system.components["controller"].parameters
    assert bound["model.muscle.tau_fat"] == 15.0 and bound["model.muscle.u_threshold"] == 65.0
    assert bound["model.gait.contact_stiffness"] == 150.0
    assert bound["model.ankle.inertia"] == 0.025 and bound["model.ankle.damping"] == 0.9
    assert "model.pam_valve.p_supply" not in bound  # not given: the FMU's default


def test_the_orthosis_gives_the_mpc_the_gaits_mode_unless_it_is_set(mpc_fmu, tmp_path):
    """``triggered`` follows ``gait.triggered`` (the seated cycles of §4.4 or the periodic
    gait); set on the controller, it is kept."""
    from dropfoot.system.orthosis import orthosis_system

    def mode(parameters):
        return orthosis_system(tmp_path, mpc_fmu, parameters).components[
            "controller"].parameters["triggered"]

    assert mode({}) == 0.0
    assert mode({"gait": {"triggered": 1.0}}) == 1.0
    assert mode({"gait": {"triggered": 1.0}, "controller": {"triggered": 0.0}}) == 0.0


@pytest.mark.parametrize(("assignment", "needle"), [
    ("controller.command_delay=0.05", "'command_delay' = 0.05 is out of range"),
    ("controller.model.muscle.tau_fat=-1", "'model.muscle.tau_fat' = -1.0 is out of range"),
    ("controller.horizon_s=1", "'horizon_s'")])
def test_simulate_refuses_bad_mpc_parameters_before_it_starts(mpc_fmu, fmu_dir, tmp_path,
                                                              capsys, assignment, needle):
    """Our MPC FMU, plugged in by path, is recognised and its ``--set controller.*`` values
    checked against its table (and the prediction model's) before anything runs: a usage
    error (exit 2) naming the value, one line, nothing written."""
    from dropfoot.cli.app import main

    out = tmp_path / "out"
    rc = main(["simulate", "--controller", str(mpc_fmu), "--cycles", "1", "--set", assignment,
               "--fmu-dir", str(fmu_dir), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err, err
    assert not out.exists()
