"""The model-predictive controller of eq. (19) in the monolithic closed loop (issue 13).

The plant is the reference (scipy, tight tolerance); the MPC sees only θ, θ̇, the gauge pressure
and the cycle time. The comparison with the PID hybrid uses the same plant, gait, cost
(:func:`dropfoot.sim.metrics.cycle_metrics`, eq. 20's units) and horizon reading (the mean per
cycle over the same cycles).
"""
from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("casadi")

from dropfoot.control.laws import CONTROLLER_LAWS, controller_sample  # noqa: E402
from dropfoot.control.mpc import ocp  # noqa: E402
from dropfoot.control.mpc.compiled import compiled_function  # noqa: E402
from dropfoot.control.mpc.controller import MpcController, model_parameters  # noqa: E402
from dropfoot.control.mpc.estimator import Ekf, EkfSettings  # noqa: E402
from dropfoot.control.mpc.rti import RtiSettings, RtiSolver  # noqa: E402
from dropfoot.control.pid import PidState  # noqa: E402
from dropfoot.model.codegen import parameter_vector  # noqa: E402
from dropfoot.model.parameters import GAIT, MPC, PRESSURE_LIMITS_PA, make_params  # noqa: E402
from dropfoot.sim.closed_loop import reference_closed_loop  # noqa: E402
from dropfoot.sim.evaluation import reference_table  # noqa: E402
from dropfoot.sim.metrics import cycle_metrics, horizon_cost  # noqa: E402
from dropfoot.sim.mpc_loop import sample_array, sampled_closed_loop  # noqa: E402

CYCLES = 3
GAIT_P = make_params(GAIT)
CTRL_P = make_params(MPC)
PERIOD = CTRL_P.sample_period
PER_CYCLE = int(round(GAIT_P.cycle_period / PERIOD))  # 44 samples


@pytest.fixture(scope="module")
def mpc_run():
    """Three cycles of the default MPC on the default patient."""
    controller = MpcController()
    result, record = sampled_closed_loop(controller.sample, CYCLES)
    return controller, result, record


def _held(m: int, n: int = PER_CYCLE, start: float = 0.5, plant: dict | None = None,
          gait=GAIT_P) -> np.ndarray:
    """States over ``n`` samples of a held command sequence (FES and an inflation in swing)
    predicted with ``m`` RK4 steps per sample, on the patient ``plant``, ``gait``."""
    horizon = ocp.Horizon(n, m, PERIOD)
    interval = ocp.interval_function(m)
    data = ocp.horizon_tables(horizon, start, gait, CTRL_P)
    p = parameter_vector(model_parameters(plant), gait)
    x = np.array([0.0, 0.0, 1.0, 101325.0, -0.2, 0.0])
    states = [x]
    for k in range(n):
        u = [150.0 if k > 10 else 0.0, 1.0 if 10 < k < 25 else 0.0, 0.0 if 10 < k < 25 else 1.0]
        x = np.asarray(interval(x, u, data["tables"][:, k * m:(k + 1) * m], p)[0]).ravel()
        states.append(x)
    return np.array(states)


def test_prediction_model_with_two_substeps_follows_a_fine_integration():
    """The default prediction (2 RK4 steps per 25 ms sample) stays within 1 deg and 5 kPa of
    40 steps per sample over a whole cycle of held commands (stance, toe-off, FES, PAM)."""
    fine, coarse = _held(40), _held(int(CTRL_P.substeps))
    assert np.degrees(np.abs(coarse[:, ocp.THETA] - fine[:, ocp.THETA]).max()) < 1.0
    assert np.abs(coarse[:, ocp.PRESSURE] - fine[:, ocp.PRESSURE]).max() < 5e3
    assert np.abs(coarse[:, ocp.FITNESS] - fine[:, ocp.FITNESS]).max() < 1e-6


def _paper_fit() -> tuple[dict, object]:
    from dropfoot.system.scenario import Scenario

    scenario = Scenario("none", {}, 1, "paper-fit")
    return scenario.plant(), scenario.gait


def test_the_prediction_takes_the_rk4_steps_that_keep_the_stance_contact_stable():
    """The paper-fit set's stance contact (damping 9.4 N.m.s/rad on 0.0197 kg.m², λ ≈ -510
    1/s) makes 2 RK4 steps of 12.5 ms diverge within a cycle; ``stance_substeps`` asks for 6
    (|h λ| <= 2.5), which follow 40 steps within 1 deg and 5 kPa, and the MPC on that patient
    takes them. On the default patient (λ ≈ 100 1/s) one step would do: the default 2 stand."""
    plant, gait = _paper_fit()
    model = model_parameters(plant)
    needed = ocp.stance_substeps(PERIOD, model["ankle"], gait)
    assert needed == 6
    assert ocp.stance_substeps(PERIOD, model_parameters()["ankle"], GAIT_P) <= CTRL_P.substeps
    fine, coarse = _held(40, plant=plant, gait=gait), _held(2, plant=plant, gait=gait)
    assert not (np.isfinite(coarse).all()
                and np.degrees(np.abs(coarse[:, ocp.THETA] - fine[:, ocp.THETA]).max()) < 10.0)
    stable = _held(needed, plant=plant, gait=gait)
    assert np.degrees(np.abs(stable[:, ocp.THETA] - fine[:, ocp.THETA]).max()) < 1.0
    assert np.abs(stable[:, ocp.PRESSURE] - fine[:, ocp.PRESSURE]).max() < 5e3
    controller = MpcController({}, plant=plant, gait={"contact_stiffness":
                                                      gait.contact_stiffness,
                                                      "contact_damping": gait.contact_damping})
    assert controller.horizon.substeps == needed
    assert controller.estimator_horizon.substeps == max(needed, CTRL_P.estimator_substeps)
    assert MpcController().horizon.substeps == CTRL_P.substeps


def test_constraints_18_and_the_valve_rule_hold_at_every_sample(mpc_run):
    """Every applied command: 0 <= u <= 300 us, duties in [0, 1], inflate + exhaust <= 1
    (never both valves open at once); the pressure stays in 0..600 kPa at every recorded
    instant; the metrics count no violation."""
    _, result, record = mpc_run
    pulse = sample_array(record, "pulse_width")
    inflate = sample_array(record, "valve_inflate")
    exhaust = sample_array(record, "valve_exhaust")
    assert len(pulse) == CYCLES * PER_CYCLE  # t = 0 .. t_end - T
    assert np.all((pulse >= 0.0) & (pulse <= 300.0))
    assert np.all((inflate >= 0.0) & (inflate <= 1.0) & (exhaust >= 0.0) & (exhaust <= 1.0))
    assert np.all(inflate + exhaust <= 1.0)
    pressure = result["pam_valve.pressure"]
    assert np.all((pressure >= PRESSURE_LIMITS_PA[0] - 1e-3)
                  & (pressure <= PRESSURE_LIMITS_PA[1] + 1e-3))
    assert cycle_metrics(reference_table(result), GAIT_P)["violations"].sum() == 0


@pytest.fixture(scope="module")
def optimised_pid_hybrid():
    """The PID hybrid optimised here, on the same patient, cost (eq. 20, mean per cycle) and
    three cycles as the MPC run, with a tiny budget (population 2, 2 generations, seeded,
    started from Table 3; 1.3 s on the compiled engine). Not the study's 60-cycle optimum
    (the PAM only, J 24.52), which the default MPC's J passes from cycle 28 as its muscle tires
    (docs/mpc.md, bench/mpc.py): over these three cycles the fatigue has not built up."""
    from dropfoot.studies.study import paper_parameters
    from dropfoot.studies.tuning import optimize

    return optimize("hybrid", CYCLES, popsize=2, maxiter=2, seed=1,
                    starts=[paper_parameters("hybrid")])


def test_mpc_cost_is_below_the_pid_hybrid_optimised_on_the_same_horizon(mpc_run,
                                                                       optimised_pid_hybrid):
    """J of eq. (20) (mean per cycle over the same three cycles, same patient and plant) of the
    MPC is below the PID hybrid's optimised in the fixture, scored here on the reference plant
    (the MPC's) rather than the optimiser's compiled engine.

    Measured (per-sample PID, valve times from toe-off, the 340 N muscle): MPC 1.39 (1.36,
    1.37, 1.46 per cycle), PID hybrid 11.0 (the tiny optimum: kp 265, ki_sample 21.7,
    kd_sample 773, inflation 1.05 to 1.1 s, i.e. almost no PAM). The MPC stimulates in short
    bursts and shapes the PAM pressure sample by sample (both valves shut to hold it), which
    eq. (21)'s one inflation per cycle cannot."""
    _, result, _ = mpc_run
    mpc = horizon_cost(cycle_metrics(reference_table(result), GAIT_P))
    pid_run = reference_closed_loop("hybrid", CYCLES,
                                    controller_params=optimised_pid_hybrid.parameters)
    pid = horizon_cost(cycle_metrics(reference_table(pid_run), GAIT_P))
    assert pid["J"] == pytest.approx(optimised_pid_hybrid.J, rel=0.05)  # engines agree
    assert mpc["J"] < pid["J"], (mpc, pid)


REMARK_2_HORIZONS = (0.1, 0.2, 0.35, 0.5, 0.75, 1.1)
"""Horizons t_m [s] of the Remark 2 check, up to T = the cycle period (the grid chosen before
measuring: 4 to 44 shooting intervals)."""


@pytest.fixture(scope="module")
def remark_2_costs() -> list[float]:
    """J (mean per cycle, eq. 20) of two cycles of the MPC at each horizon of
    :data:`REMARK_2_HORIZONS`, the same default patient, cycles and plant."""
    costs = []
    for horizon in REMARK_2_HORIZONS:
        controller = MpcController({"horizon": horizon})
        result, _ = sampled_closed_loop(controller.sample, 2)
        costs.append(horizon_cost(cycle_metrics(reference_table(result), GAIT_P))["J"])
    return costs


def test_remark_2_the_whole_cycle_horizon_beats_the_shortest(remark_2_costs):
    """Remark 2's limit: predicting over t_m = T (one whole cycle) costs less than over
    t_m = 0.1 s (4 samples). Measured: 1.06 against 1.38 (the numbers of the next test)."""
    assert remark_2_costs[-1] < remark_2_costs[0], dict(zip(REMARK_2_HORIZONS, remark_2_costs))


@pytest.mark.xfail(strict=True, reason=(
    "Remark 2 is not monotonic in our RTI MPC: J (mean per cycle, 2 cycles, default patient) "
    "at t_m = 0.1, 0.2, 0.35, 0.5, 0.75, 1.1 s is 1.379, 1.157, 1.257, 1.362, 1.225, 1.057. "
    "One Gauss-Newton iteration per sample, the 2-step RK4 prediction and the estimator's "
    "error are of the size of these differences; only the ends are ordered"))
def test_remark_2_J_falls_monotonically_as_the_horizon_grows_to_T(remark_2_costs):
    """Remark 2 read strictly: each longer horizon costs no more than the shorter ones."""
    assert all(b <= a for a, b in zip(remark_2_costs, remark_2_costs[1:])), \
        dict(zip(REMARK_2_HORIZONS, remark_2_costs))


def test_the_solver_reports_no_overrun_and_a_bounded_number_of_qp_failures(mpc_run):
    """Simulation mode (realtime = 0): no overrun is ever counted, a solve every sample, and a
    failed QP (the shifted plan applied) is rare."""
    controller, _, record = mpc_run
    stats = controller.rti.stats
    assert stats.ticks == len(record.samples) and stats.overruns == 0
    assert stats.failures <= 0.05 * stats.ticks


def _pid_driven_estimate(cycles: int, fitness: float):
    """The EKF running beside the Table-3 PID hybrid (which stimulates every swing) on a
    patient of true initial ``fitness``, guessed 1.0: true and estimated fitness per sample."""
    model = model_parameters()
    p = parameter_vector(model, GAIT_P)
    substeps = int(CTRL_P.estimator_substeps)
    interval, _ = compiled_function(ocp.interval_function(substeps))
    ekf = Ekf(interval, p, EkfSettings.from_parameters(CTRL_P, model["muscle"],
                                                      model["pam_valve"]))
    law = CONTROLLER_LAWS["hybrid"]
    pid_params = make_params(law.parameters)
    one = ocp.Horizon(1, substeps, PERIOD)
    memory: dict = {"pid": PidState()}
    estimates = []

    def controller(theta, theta_dot, cycle_time, pressure):
        measured = np.array([theta, theta_dot, pressure])
        if "u" in memory:
            ekf.predict(memory["u"], memory["table"])
            ekf.update(measured)
        else:
            ekf.start(measured, 1.0, CTRL_P.sigma_fitness_start)
        commands, memory["pid"] = controller_sample(law, pid_params, memory["pid"], theta,
                                                    cycle_time, PERIOD)
        memory["u"] = np.array([commands.pulse_width, commands.valve_inflate,
                                commands.valve_exhaust])
        memory["table"] = ocp.horizon_tables(one, cycle_time, GAIT_P, CTRL_P)["tables"]
        estimates.append(ekf.x[ocp.FITNESS])
        return commands

    _, record = sampled_closed_loop(controller, cycles,
                                    plant={"muscle": {"fitness_start": fitness}})
    return np.array([s.fitness for s in record.samples]), np.array(estimates)


def test_estimator_converges_from_a_wrong_initial_fitness_within_one_cycle():
    """Guess 1.0, truth 0.7: by the end of the first cycle (one stimulated swing) the estimate
    is within 0.01 of the truth and stays there through the next two cycles (measured: 0.003)."""
    true, estimate = _pid_driven_estimate(3, 0.7)
    assert abs(estimate[0] - true[0]) > 0.25  # it did start wrong
    error = np.abs(estimate - true)
    assert error[PER_CYCLE - 1] < 0.01
    assert error[PER_CYCLE:].max() < 0.01


def test_fes_window_option_confines_the_stimulation_to_eq_21s_window():
    """Without the fatigue weight the MPC stimulates; with fes_window_only it does so only in
    the first fes_window seconds of swing (and never beyond 300 us)."""
    controller = MpcController({"w1": 0.0, "fes_window_only": 1.0})
    _, record = sampled_closed_loop(controller.sample, 1)
    pulse = sample_array(record, "pulse_width")
    cycle_time = np.round(np.arange(len(pulse)) * PERIOD, 9) % GAIT_P.cycle_period
    window = (cycle_time >= GAIT_P.t_swing) & (cycle_time < GAIT_P.t_swing + CTRL_P.fes_window)
    assert pulse[window].max() > 10.0
    assert np.all(pulse[~window] == 0.0) and pulse.max() <= 300.0


def _solver(**settings) -> tuple[RtiSolver, dict]:
    controller = MpcController()
    solver = RtiSolver(controller.horizon, controller.p, controller.rti.weights,
                       RtiSettings(**settings))
    data = ocp.horizon_tables(controller.horizon, 0.7, controller.gait, controller.ctrl)
    return solver, data


X_SWING = np.array([0.0, 0.0, 1.0, 101325.0 + 50e3, -0.25, -1.0])
"""A foot dropping in early swing, PAM at 50 kPa."""


def test_overrun_applies_the_shifted_plan_and_reports_it():
    """realtime = 1: a solve forced past the deadline (a 60 ms pause before the QP) is
    abandoned; the command applied is the previous plan's next one, the overrun is counted,
    the next tick (solver still busy) falls back again, and once the solver is free the ticks
    solve again."""
    solver, data = _solver(deadline=1.0, realtime=True)
    solver.step(X_SWING, data)  # the first plan, at a deadline no loaded machine misses
    solver.step(X_SWING, data)
    assert solver.stats.overruns == 0
    solver.settings = replace(solver.settings, deadline=0.010)
    expected = solver.u_plan[1].copy()
    solver.qp_hook = lambda: time.sleep(0.060)
    start = time.perf_counter()
    applied = solver.step(X_SWING, data)
    assert time.perf_counter() - start < 0.040  # the host was not held for the slow solve
    solver.qp_hook = None
    assert solver.stats.overruns == 1 and solver.stats.last_status == "overrun"
    np.testing.assert_array_equal(applied, expected)
    solver.step(X_SWING, data)
    assert solver.stats.overruns == 2 and "busy" in solver.stats.last_status
    time.sleep(0.080)
    solver.settings = replace(solver.settings, deadline=1.0)  # no loaded machine misses it
    solver.step(X_SWING, data)
    assert solver.stats.overruns == 2 and solver.stats.last_status != "overrun"


def test_a_slow_model_evaluation_overruns_and_its_qp_never_starts():
    """realtime = 1: the deadline covers the model and Jacobian evaluation and the QP's
    assembly, not only the QP. A tick whose evaluation is held (a hook before it, released by
    the test) returns at the deadline while its work is still running, applies the previous
    plan's next command and counts the overrun; the released work finds the deadline passed
    and never starts its QP; the next tick solves again."""
    solver, data = _solver(deadline=1.0, realtime=True)
    solver.step(X_SWING, data)
    solver.step(X_SWING, data)
    qp_calls: list[int] = []
    release = threading.Event()
    solver.qp_hook = lambda: qp_calls.append(1)
    solver.work_hook = release.wait
    solver.settings = replace(solver.settings, deadline=0.010)
    expected = solver.u_plan[1].copy()
    applied = solver.step(X_SWING, data)
    worker = solver._worker
    assert worker is not None and worker.is_alive()  # the host was not held for the work
    assert solver.stats.overruns == 1 and solver.stats.last_status == "overrun"
    np.testing.assert_array_equal(applied, expected)
    release.set()
    worker.join()
    assert qp_calls == []  # the late work skipped its QP: the solver is free at once
    solver.work_hook = None
    solver.settings = replace(solver.settings, deadline=1.0)  # no loaded machine misses it
    solver.step(X_SWING, data)
    assert qp_calls == [1] and solver.stats.overruns == 1
    assert not solver.stats.last_status.startswith("overrun")


def test_a_sample_begun_past_the_deadline_applies_the_shifted_plan_without_work():
    """realtime = 1: when the sample's own work before the solver (the estimate, say) already
    took the deadline, the tick starts no model evaluation nor QP, applies the previous plan's
    next command and counts the overrun."""
    solver, data = _solver(deadline=1.0, realtime=True)
    solver.step(X_SWING, data)
    calls: list[str] = []
    solver.work_hook = lambda: calls.append("work")
    solver.settings = replace(solver.settings, deadline=0.015)
    expected = solver.u_plan[1].copy()
    applied = solver.step(X_SWING, data, start=time.perf_counter() - 1.0)  # begun 1 s ago
    assert calls == [] and solver._worker is None
    assert solver.stats.overruns == 1 and "before the model" in solver.stats.last_status
    np.testing.assert_array_equal(applied, expected)


def test_simulation_mode_ignores_the_deadline_and_repeats_exactly():
    """realtime = 0: a slow solve is waited for (no overrun), and two solvers given the same
    ticks return the same commands to the last bit."""
    slow, data = _solver(deadline=0.001, realtime=False)
    slow.qp_hook = lambda: time.sleep(0.005)
    other, _ = _solver()
    for _ in range(5):
        np.testing.assert_array_equal(slow.step(X_SWING, data), other.step(X_SWING, data))
    assert slow.stats.overruns == 0


def test_snapshot_and_restore_replay_the_same_commands():
    """The controller's snapshot (what the FMU saves with get FMU state) replays exactly."""
    controller = MpcController()
    inputs = [(-0.2 - 0.01 * k, -0.3, round(0.6 + k * PERIOD, 9), 1e4 * k) for k in range(12)]
    for row in inputs[:4]:
        controller.sample(*row)
    saved = controller.snapshot()
    first = [controller.sample(*row) for row in inputs[4:]]
    controller.restore(saved)
    again = [controller.sample(*row) for row in inputs[4:]]
    assert [o.pulse_width for o in first] == [o.pulse_width for o in again]
    assert [o.valve_inflate for o in first] == [o.valve_inflate for o in again]
    assert [o.x_hat for o in first] == [o.x_hat for o in again]


def test_estimator_converges_in_the_mpcs_own_loop_within_one_cycle():
    """Guess 1.0, truth 0.7, the MPC driving (it stimulates in short bursts only): within 0.01
    by the end of the first cycle and 0.005 over the next two (measured: 0.003, then < 1e-3).
    With the prediction's 2 RK4 steps per sample in the filter instead of
    ``estimator_substeps`` = 8 the stance contact's error read as fatigue: 0.15 after one
    cycle, 0.05 after two."""
    controller = MpcController()
    _, record = sampled_closed_loop(controller.sample, 3,
                                    plant={"muscle": {"fitness_start": 0.7}})
    true = np.array([s.fitness for s in record.samples])
    estimate = np.array([s.output.x_hat[ocp.FITNESS] for s in record.samples])
    error = np.abs(estimate - true)
    assert error[0] > 0.25
    assert error[PER_CYCLE - 1] < 0.01
    assert error[PER_CYCLE:].max() < 0.005


def test_the_terminal_fatigue_cost_is_a_slope_on_the_last_nodes_fitness_only():
    """``w_fatigue_terminal`` adds ``w (1 - fit_N)`` to the cost: in the QP, the gradient of the
    last node's (scaled) fitness falls by ``w`` times its scale, and nothing else changes (the
    Hessian stays that of eq. 19, so Gauss-Newton stays exact)."""
    controller = MpcController()
    weights = controller.rti.weights
    layout = controller.rti.layout
    n = controller.horizon.samples
    data = ocp.horizon_tables(controller.horizon, 0.7, controller.gait, controller.ctrl)
    x = np.tile(X_SWING, (n + 1, 1))
    u = np.zeros((n, ocp.N_U))
    h0, g0 = layout.cost(x, u, data, weights)
    h1, g1 = layout.cost(x, u, data, replace(weights, fatigue_terminal=1e3))
    np.testing.assert_array_equal(h0, h1)
    last = layout.x_index[-1][ocp.FITNESS]
    assert g1[last] - g0[last] == pytest.approx(-1e3 * ocp.X_SCALE[ocp.FITNESS])
    np.testing.assert_array_equal(np.delete(g1, last), np.delete(g0, last))
