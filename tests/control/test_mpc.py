"""The model-predictive controller of eq. (19) in the monolithic closed loop (issue 13).

The plant is the reference (scipy, tight tolerance); the MPC sees only θ, θ̇, the gauge pressure
and the cycle time. Costs are scored by :func:`dropfoot.sim.metrics.cycle_metrics` (eq. 20's
units, the mean per cycle). The comparison with the optimised PID hybrid is
``tests/control/test_mpc_vs_pid.py``.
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


REMARK_2_HORIZONS = (0.1, 0.2, 0.35, 0.5, 0.75, 1.1)
"""Horizons t_m [s] of the Remark 2 check, up to T = the cycle period (the grid chosen before
measuring: 4 to 44 shooting intervals)."""


REMARK_2_READINGS = {"defaults": {}, "eq19_as_written": {"w_fatigue_to_go": 0.0}}
"""The MPC with its defaults (the fatigue cost-to-go on) and with eq. (19) as written."""


@pytest.fixture(scope="module")
def remark_2_costs():
    """``costs(reading)``: J (mean per cycle, eq. 20) of two cycles of the MPC at each horizon
    of :data:`REMARK_2_HORIZONS`, the same default patient, cycles and plant, under a reading
    of :data:`REMARK_2_READINGS` (each computed once)."""
    cache: dict[str, list[float]] = {}

    def costs(reading: str) -> list[float]:
        if reading not in cache:
            cache[reading] = []
            for horizon in REMARK_2_HORIZONS:
                controller = MpcController({"horizon": horizon, **REMARK_2_READINGS[reading]})
                result, _ = sampled_closed_loop(controller.sample, 2)
                cache[reading].append(
                    horizon_cost(cycle_metrics(reference_table(result), GAIT_P))["J"])
        return cache[reading]

    return costs


@pytest.mark.parametrize("reading", list(REMARK_2_READINGS))
def test_remark_2_the_whole_cycle_horizon_beats_the_shortest(remark_2_costs, reading):
    """Remark 2's limit: predicting over t_m = T (one whole cycle) costs less than over
    t_m = 0.1 s (4 samples). Measured: 1.504 against 7.063 (defaults), 0.857 against 1.465
    (eq. 19 as written); the next test has all six."""
    costs = remark_2_costs(reading)
    assert costs[-1] < costs[0], dict(zip(REMARK_2_HORIZONS, costs))


_NOT_MONOTONIC = (
    "Remark 2 is not monotonic in our RTI MPC (hpipm): J (mean per cycle, 2 cycles, default "
    "patient) at t_m = 0.1, 0.2, 0.35, 0.5, 0.75, 1.1 s is {}; only the ends are ordered. One "
    "Gauss-Newton iteration per sample, the 2-step RK4 prediction and the estimator's error "
    "are of the size of these differences")


@pytest.mark.parametrize("reading", [
    pytest.param("defaults", marks=pytest.mark.xfail(strict=True, reason=_NOT_MONOTONIC.format(
        "7.063, 2.243, 1.551, 1.312, 1.414, 1.504 (defaults: the fatigue cost-to-go)"))),
    pytest.param("eq19_as_written", marks=pytest.mark.xfail(strict=True, reason=(
        _NOT_MONOTONIC.format("1.465, 0.850, 0.844, 0.845, 0.847, 0.857 (eq. 19 as "
                              "written)"))))])
def test_remark_2_J_falls_monotonically_as_the_horizon_grows_to_T(remark_2_costs, reading):
    """Remark 2 read strictly: each longer horizon costs no more than the shorter ones."""
    costs = remark_2_costs(reading)
    assert all(b <= a for a, b in zip(costs, costs[1:])), dict(zip(REMARK_2_HORIZONS, costs))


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
    interval, _ = compiled_function(ocp.estimator_interval_function(substeps))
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
            ekf.predict(np.tile(memory["u"][:, None], substeps), memory["table"])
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
    """Guess 1.0, truth 0.7, the MPC driving: within 0.01 by the end of the first cycle and
    0.005 over the next two (measured: 0.0026, then at most 0.0028). With the prediction's 2
    RK4 steps per sample in the filter instead of ``estimator_substeps`` = 8 the stance
    contact's error read as fatigue: 0.15 after one cycle, 0.05 after two.

    Fitness is observed only while the muscle is stimulated, and with the fatigue cost-to-go
    the MPC stimulates this tired muscle in one sample of the 132 (sample 28): the estimate
    converges on that one burst. (With qrqp it stimulated at samples 28 and 113, and the second
    burst moved the estimate to 0.0089; docs/mpc.md, "What is left".)"""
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


def test_the_fatigue_cost_to_go_is_the_resting_muscles_fatigue_integral():
    """``fatigue_cost_to_go`` is eq. (19)'s ``∫ w1 (1 - fit)² dt`` from the horizon's end on,
    the muscle resting: checked against eq. (1) itself (the shared ``fatigue_rate`` without
    recruitment) integrated over 20 recovery time constants, from two fatigue levels and two
    patients (the integral is quadratic in the fatigue left behind)."""
    from scipy.integrate import solve_ivp

    from dropfoot.model.equations.muscle import fatigue_rate
    from dropfoot.model.parameters import MUSCLE

    w1 = CTRL_P.w1
    for overrides in ({}, {"tau_rec": 80.0, "f_min": 0.4}):
        muscle = make_params(MUSCLE, overrides)
        for fitness_end in (0.97, 0.8):
            def rhs(_t, y, muscle=muscle):
                return [fatigue_rate(y[0], 0.0, muscle), w1 * (1.0 - y[0]) ** 2]

            sol = solve_ivp(rhs, (0.0, 20.0 * muscle.tau_rec), [fitness_end, 0.0],
                            rtol=1e-10, atol=1e-12)
            expected = ocp.fatigue_cost_to_go(w1, muscle.tau_rec) * (1.0 - fitness_end) ** 2
            assert sol.y[1, -1] == pytest.approx(expected, rel=1e-6)


def test_the_fatigue_cost_to_go_is_quadratic_in_the_last_nodes_fitness_only():
    """The cost-to-go ``c (1 - fit_N)²`` enters the QP as its exact second-order terms: the
    Hessian of the last node's scaled fitness grows by ``2 c s²`` and its gradient by ``-2 c s
    (1 - fit_N)``, and nothing else changes. The controller's ``c`` is ``w1 τ_rec / 2`` times
    ``w_fatigue_to_go``."""
    controller = MpcController({"w_fatigue_to_go": 0.0})
    layout, weights = controller.rti.layout, controller.rti.weights
    assert weights.fatigue_to_go == 0.0
    n = controller.horizon.samples
    data = ocp.horizon_tables(controller.horizon, 0.7, controller.gait, controller.ctrl)
    x = np.tile(X_SWING, (n + 1, 1))
    x[-1, ocp.FITNESS] = 0.9
    u = np.zeros((n, ocp.N_U))
    c = 2.0e5
    h0, g0 = layout.cost(x, u, data, weights)
    h1, g1 = layout.cost(x, u, data, replace(weights, fatigue_to_go=c))
    last = layout.x_index[-1][ocp.FITNESS]
    s = ocp.X_SCALE[ocp.FITNESS]
    assert h1[last] - h0[last] == pytest.approx(2.0 * c * s * s)
    assert g1[last] - g0[last] == pytest.approx(-2.0 * c * s * 0.1)
    np.testing.assert_array_equal(np.delete(h1, last), np.delete(h0, last))
    np.testing.assert_array_equal(np.delete(g1, last), np.delete(g0, last))
    from dropfoot.model.parameters import MUSCLE

    default = MpcController().rti.weights.fatigue_to_go
    assert default == pytest.approx(CTRL_P.w1 * CTRL_P.w_fatigue_to_go
                                    * make_params(MUSCLE).tau_rec / 2.0)


class _FailsWarmStarts:
    """Wraps the RTI's QP: records whether each call was warm-started (nonzero multipliers)
    and reports every warm-started call (or every call, ``always``) as failed."""

    def __init__(self, qp, always: bool = False) -> None:
        self.qp, self.always, self.warm, self._stats = qp, always, [], {}

    def __call__(self, **args):
        warm = bool(np.any(args["lam_a0"]) or np.any(args["lam_x0"]))
        self.warm.append(warm)
        result = self.qp(**args)
        self._stats = dict(self.qp.stats())
        if warm or self.always:
            self._stats.update(success=False, return_status="forced failure")
        return result

    def stats(self):
        return self._stats


def test_a_failed_warm_started_qp_is_solved_again_from_zero_multipliers():
    """qrqp can fail from the shifted multipliers' guess of the active set ("Failed to
    calculate search direction"); the same QP is then solved once more without a guess. Its
    answer is used (no failure counted), and it is the answer a cold solve gives.

    The tick is the fourth from the swing state: qrqp solves its QP cold (asserted). The third's
    it does not ("Failed to calculate search direction" from no guess too; it changed with the
    round-off of the QP's assembly in casadi, 1e-17), which is the other test's case."""
    solver, data = _solver(qp_solver="qrqp")
    for _ in range(3):
        solver.step(X_SWING, data)
    cold, _ = _solver(qp_solver="qrqp")
    cold.x_plan, cold.u_plan = solver.x_plan.copy(), solver.u_plan.copy()
    cold.lam_g[:], cold.lam_x[:] = 0.0, 0.0  # the same plan, no multipliers: no retry needed
    expected = cold.step(X_SWING, data)
    assert cold.stats.failures == 0, cold.stats.last_status
    solver.qp = _FailsWarmStarts(solver.qp)
    before = (solver.stats.cold_restarts, solver.stats.failures)
    applied = solver.step(X_SWING, data)
    assert solver.qp.warm == [True, False]
    assert (solver.stats.cold_restarts, solver.stats.failures) == (before[0] + 1, before[1])
    np.testing.assert_allclose(applied, expected, rtol=1e-9, atol=1e-9)


def test_a_qp_failing_warm_and_cold_applies_the_shifted_plan():
    """When the retry fails too, the tick counts one failure and applies the shifted previous
    plan's next command; a QP that was not warm-started is not retried."""
    solver, data = _solver(qp_solver="qrqp")
    solver.step(X_SWING, data)
    solver.step(X_SWING, data)
    expected = solver.u_plan[1].copy()
    solver.qp = _FailsWarmStarts(solver.qp, always=True)
    before = (solver.stats.cold_restarts, solver.stats.failures)
    applied = solver.step(X_SWING, data)
    assert solver.qp.warm == [True, False]
    assert (solver.stats.cold_restarts, solver.stats.failures) == (before[0] + 1, before[1] + 1)
    np.testing.assert_array_equal(applied, expected)
    fresh, data = _solver(qp_solver="qrqp")
    fresh.qp = _FailsWarmStarts(fresh.qp, always=True)
    fresh.step(X_SWING, data)  # the first plan: zero multipliers
    assert fresh.qp.warm == [False] and fresh.stats.cold_restarts == 0


def test_a_casadi_build_without_the_qp_solver_falls_back_to_qrqp(monkeypatch):
    """A build without the hpipm plugin (the default solver) solves with qrqp, says so in a
    warning and in the settings, and still controls."""
    import casadi

    real = casadi.has_conic
    monkeypatch.setattr(casadi, "has_conic", lambda name: name != "hpipm" and real(name))
    with pytest.warns(RuntimeWarning, match="no hpipm plugin"):
        controller = MpcController({"qp_solver": 2.0})
    assert controller.rti.settings.qp_solver == "qrqp"
    out = controller.sample(-0.2, -1.0, 0.7, 20e3)
    assert controller.rti.stats.failures == 0 and 0.0 <= out.pulse_width <= 300.0


def test_hpipm_and_qrqp_reach_the_same_optimum_of_the_same_qp():
    """The per-stage row order hpipm needs is the same QP for qrqp: from the same plan and
    estimate (no multipliers to start from) both reach the same optimal cost, to 1e-6 of it
    (hpipm's tolerances), with steps that meet every bound and row. Their plans may differ
    where the cost is flat: below the recruitment threshold only the 0.1 regularisation sees
    the pulse (measured: 2.5 us against 0)."""
    import casadi

    from dropfoot.control.mpc.rti import FEASIBILITY_TOL, _qp_options, constraint_violation

    solver, data = _solver(qp_solver="qrqp")
    solver.step(X_SWING, data)
    plan = solver.shifted(data)
    args = solver._qp_arguments(X_SWING, *plan, data, 0.0 * solver.lam_g, 0.0 * solver.lam_x)
    layout = solver.layout
    costs = {}
    for name in ("hpipm", "qrqp"):
        qp = casadi.conic(f"check_{name}", name, {"h": layout.h_sparsity,
                                                  "a": layout.a_sparsity},
                          _qp_options(name, 200))
        result = qp(**args)
        assert qp.stats()["success"], (name, qp.stats().get("return_status"))
        dz = np.asarray(result["x"]).ravel()
        assert constraint_violation(dz, args) <= FEASIBILITY_TOL, name
        costs[name] = float(result["cost"])
    assert costs["hpipm"] == pytest.approx(costs["qrqp"], rel=1e-6, abs=1e-9), costs


class _BreaksABound(_FailsWarmStarts):
    """Wraps the RTI's QP: every warm-started answer is reported a success with an inflate
    duty pushed 3.5 past its bound (what qrqp from the shifted multipliers returned)."""

    def __call__(self, **args):
        result = super().__call__(**args)
        self._stats = dict(self.qp.stats())
        if self.warm[-1]:
            x = np.asarray(result["x"]).ravel().copy()
            x[self._inflate] = args["ubx"][self._inflate] + 3.5
            result = {**result, "x": x}
        return result


def test_an_answer_that_breaks_a_bound_is_not_used_and_the_qp_is_solved_again_cold():
    """A QP reported solved whose answer breaks a bound (qrqp from the shifted multipliers
    returned "success" with a duty 3.5 past its bound, in the QP's scale, on the second and
    third ticks from X_SWING) counts as failed: the tick solves the QP again cold and uses that."""
    solver, data = _solver(qp_solver="qrqp")
    solver.step(X_SWING, data)
    wrapper = _BreaksABound(solver.qp)
    wrapper._inflate = solver.layout.u_index[3][ocp.INFLATE]
    solver.qp = wrapper
    before = (solver.stats.cold_restarts, solver.stats.failures)
    solver.step(X_SWING, data)
    assert wrapper.warm == [True, False]
    assert (solver.stats.cold_restarts, solver.stats.failures) == (before[0] + 1, before[1])


def test_the_qps_rows_are_the_model_linearised_along_the_plan():
    """Each stage's dynamics rows of the generated QP data, applied to a deviation of its
    state and command, give ``A_k dx + B_k du`` of the model's own Jacobians over that interval
    (:func:`ocp.interval_function`), scaled; below the recruitment threshold the pulse's
    column is the sensitivity at the probe (:func:`ocp.pulse_sensitivity_function`); the rows'
    bounds are the plan's defects. A wrong nonzero order, scale or probe breaks it."""
    solver, data = _solver(pulse_probe=MpcController().rti.settings.pulse_probe)
    first = solver._initial_plan(X_SWING, data)   # no FES: every pulse below the threshold
    solver.step(X_SWING, data)
    probed = [_check_rows_against_the_model(solver, data, plan)
              for plan in (first, solver.shifted(data))]
    assert probed[0] == solver.horizon.samples and probed[1] < probed[0]


def _check_rows_against_the_model(solver, data, plan) -> int:
    """The check of the test above on one plan; returns the intervals taken at the probe."""
    x_bar, u_bar = plan
    args = solver._qp_arguments(X_SWING, x_bar, u_bar, data, solver.lam_g, solver.lam_x)
    lay, m = solver.layout, solver.horizon.substeps
    a, lba = np.asarray(args["a"].full()), np.asarray(args["lba"]).ravel()
    sensitivity = ocp.pulse_sensitivity_function(m)
    rng = np.random.default_rng(3)
    probed = 0
    for k in range(solver.horizon.samples):
        table = data["tables"][:, k * m:(k + 1) * m]
        x_next, a_k, b_k = (np.asarray(v) for v in solver.interval(x_bar[k], u_bar[k], table,
                                                                   solver.p))
        if u_bar[k, ocp.PULSE] < solver.settings.pulse_probe:
            probe = u_bar[k].copy()
            probe[ocp.PULSE] = solver.settings.pulse_probe
            b_k[:, ocp.PULSE] = np.asarray(sensitivity(x_bar[k], probe, table,
                                                       solver.p)).ravel()
            probed += 1
        dx, du = rng.normal(size=ocp.N_X), rng.normal(size=ocp.N_U)
        dz = np.zeros(lay.n_w)
        dz[lay.x_index[k]], dz[lay.u_index[k]] = dx, du
        stage = slice(k * (ocp.N_X + 1), k * (ocp.N_X + 1) + ocp.N_X)
        expected = (a_k @ (dx * ocp.X_SCALE) + b_k @ (du * ocp.U_SCALE)) / ocp.X_SCALE
        np.testing.assert_allclose((a @ dz)[stage], expected, rtol=1e-9, atol=1e-12,
                                   err_msg=f"interval {k}")
        defect = (x_next.ravel() - x_bar[k + 1]) / ocp.X_SCALE
        np.testing.assert_allclose(-lba[stage], defect, rtol=1e-9, atol=1e-12)
    return probed
