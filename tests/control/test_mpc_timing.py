"""The MPC's estimator and plan against the loop's timing (issue 13, the device loop).

In the device runtime a sample's command does not act at its measurement's instant: the
sensor frame is a few ms old, the controller's call and the link take some more. The
monolithic loop (:func:`dropfoot.sim.mpc_loop.sampled_closed_loop`) delays each command by
``command_delay``, constant or per sample; the MPC is told the delay by its parameter
``command_delay`` or, as the runtime does, sample by sample (:class:`LoopTiming`).

Why it matters: the estimator sees each burst of FES act later (or sooner) than it predicts
and reads the difference as fatigue, which it cannot unlearn while the muscle rests; with the
fatigue cost-to-go the MPC then gives up the FES. The numbers in the docstrings are measured
with the defaults (3 cycles, default patient, the fitness truly above 0.997 throughout).
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("casadi")

from dropfoot.control.mpc import ocp  # noqa: E402
from dropfoot.control.mpc.controller import MpcController  # noqa: E402
from dropfoot.control.mpc.estimator import MEASURED  # noqa: E402
from dropfoot.control.mpc.spec import LoopTiming  # noqa: E402
from dropfoot.model.parameters import GAIT, MPC, ParameterError, make_params  # noqa: E402
from dropfoot.sim.mpc_loop import sampled_closed_loop  # noqa: E402

CYCLES = 3
GAIT_P = make_params(GAIT)
PERIOD = make_params(MPC).sample_period
PER_CYCLE = int(round(GAIT_P.cycle_period / PERIOD))
FES_USED_US = 100.0
"""A cycle 'uses the FES' when its largest pulse passes this (the threshold is 50 us)."""


def _run(plant_delay, mpc: dict, report_timing: bool = False, output_interval: float = 5e-3):
    """The MPC (``mpc`` overrides) over 3 cycles with the plant's commands delayed by
    ``plant_delay``: the estimate's error at the end and the largest pulse of each cycle."""
    controller = MpcController(mpc)
    _, record = sampled_closed_loop(controller.sample, CYCLES, command_delay=plant_delay,
                                    report_timing=report_timing,
                                    output_interval=output_interval)
    true = np.array([s.fitness for s in record.samples])
    estimate = np.array([s.output.x_hat[ocp.FITNESS] for s in record.samples])
    pulse = np.array([s.output.pulse_width for s in record.samples])
    peaks = [pulse[k * PER_CYCLE:(k + 1) * PER_CYCLE].max() for k in range(CYCLES)]
    return float(abs(estimate[-1] - true[-1])), float(np.abs(estimate - true).max()), peaks


def test_a_command_delay_the_mpc_knows_keeps_the_estimate_on_the_truth():
    """Commands acting 10 ms after their measurement, the MPC's ``command_delay`` 10 ms: the
    estimate stays within 0.002 of the truth (measured: 1.7e-3 at worst, 3.8e-4 at the end)
    and the FES is used in every cycle."""
    final, worst, peaks = _run(0.010, {"command_delay": 0.010})
    assert worst < 0.002 and final < 0.001
    assert min(peaks) > FES_USED_US


def test_a_command_delay_the_mpc_does_not_know_reads_as_fatigue():
    """The same 10 ms, the MPC assuming none (the co-simulation's timing): the estimate of a
    rested muscle falls by more than 0.01 (measured: 0.016 at the end, 0.13 at worst in the
    first burst; the FES still used, in bursts of 125-128 us against 236-300 us told the
    delay). Without the innovation gate, which lets the first burst's largest errors pass,
    it falls by more than 0.02 (measured 0.030) and the MPC gives up the FES after the first
    cycle: what the device loop did before the MPC modelled its delay."""
    final, _, _ = _run(0.010, {"command_delay": 0.0})
    assert final > 0.01
    final, _, peaks = _run(0.010, {"command_delay": 0.0, "innovation_gate": 0.0})
    assert final > 0.02
    assert peaks[0] > FES_USED_US and max(peaks[1:]) < FES_USED_US


def test_jitter_the_host_reports_sample_by_sample_is_followed():
    """A delay that jitters by +-2.5 ms around 10 ms from sample to sample, 1 ms steps, the
    MPC told each sample's (the runtime's ``last_send_delay``): within 0.002 of the truth
    (measured: 1.2e-3 at worst), the FES in every cycle."""
    rng = np.random.default_rng(1)
    delays = np.round(0.010 + rng.uniform(-0.0025, 0.0025, size=200), 3)
    final, worst, peaks = _run(lambda k: float(delays[k]), {"command_delay": 0.0},
                               report_timing=True, output_interval=1e-3)
    assert worst < 0.002
    assert min(peaks) > FES_USED_US


def test_the_filters_own_bound_above_one_does_not_rectify_a_timing_error():
    """Commands acting 5 ms sooner than the MPC assumes (10 against 15 ms). With the filter's
    fitness bounded at 1 the estimate falls: a burst looks stronger at its start (cut at 1)
    and weaker at its end (kept): measured 0.071 below the truth after 3 cycles and the FES
    given up. With the default bound (``fitness_max`` = 1.5) what the filter hands on ends
    within 0.005 (measured: 4.8e-4)."""
    clamped, _, clamped_peaks = _run(0.010, {"command_delay": 0.015, "fitness_max": 1.0})
    free, _, free_peaks = _run(0.010, {"command_delay": 0.015})
    assert clamped > 0.02 and max(clamped_peaks[1:]) < FES_USED_US
    assert free < 0.005 and min(free_peaks) > FES_USED_US


@pytest.mark.xfail(strict=True, reason=(
    "a command acting 5 ms later than the MPC assumes (15 against 10 ms) still reads as "
    "fatigue: the estimate ends 0.054 below the truth (a rested muscle) after 3 cycles, the "
    "FES given up after the first (one pulse of 86 us): the first burst's weaker start is "
    "what the filter learns from, with "
    "the wide initial fitness prior (sigma_fitness_start 0.3); set command_delay at or above "
    "the loop's latency (docs/mpc.md)"))
def test_a_command_acting_later_than_assumed_is_not_read_as_fatigue():
    final, _, peaks = _run(0.015, {"command_delay": 0.010})
    assert final < 0.005 and min(peaks) > FES_USED_US


def test_the_estimator_splits_the_last_sample_where_the_command_took_over():
    """Measurements 3 ms and then 1 ms old, the last command sent 4 ms after its tick and 2 ms
    more to the plant: the filter's interval runs from one measurement to the next (25 + 3 - 1
    = 27 ms), the previous command over its first 3 + 4 + 2 = 9 ms (3 of the 8 RK4 steps,
    9 / 27 of them rounded), the last one over the other 18 ms."""
    controller = MpcController({"command_delay": 0.002})
    controller.sample(0.0, 0.0, 0.2, 0.0, timing=LoopTiming(0.003, 0.0))
    commands, table = controller._last_sample(0.001, 0.004)
    assert controller.estimator_horizon.substeps == 8
    assert table[0, :3].sum() == pytest.approx(0.009)
    assert table[0, 3:].sum() == pytest.approx(0.018)
    assert np.array_equal(commands[:, :3], np.zeros((3, 3)))
    assert np.array_equal(commands[:, 3:], np.tile(controller.last_u[:, None], 5))
    # the steps start at the measurement's cycle time: 0.2 - 0.003
    assert table[1, 0] == pytest.approx(float(ocp.reference_angle(0.197,
                                                                  GAIT_P.cycle_period)))


def test_the_monolithic_loop_refuses_a_delay_off_its_grid():
    with pytest.raises(ParameterError, match=r"command_delay = 0.0123 s"):
        sampled_closed_loop(lambda *a: None, 1, command_delay=0.0123)
    with pytest.raises(ParameterError, match=r"in \[0, 0.025\)"):
        sampled_closed_loop(lambda *a: None, 1, command_delay=0.025)


def test_triggered_cycles_hold_the_clock_and_track_nothing_between_them():
    """Seated (§4.4): no stance contact in the model; past the cycle's end the horizon's clock
    rests at the period and those nodes are not tracked (the foot drops to the next
    trigger); in the periodic gait the same horizon wraps into the next cycle's stance."""
    horizon = ocp.Horizon(20, 2, PERIOD)
    seated = ocp.horizon_tables(horizon, 1.0, GAIT_P, make_params(MPC, {"triggered": 1.0}))
    walking = ocp.horizon_tables(horizon, 1.0, GAIT_P, make_params(MPC))
    assert np.all(seated["tables"][3] == 0.0) and walking["tables"][3].max() == 1.0
    held = np.arange(1, 21) * PERIOD + 1.0 >= GAIT_P.cycle_period - 1e-9
    assert np.all(seated["swing"][held] == 0.0) and np.all(seated["swing"][~held] == 1.0)
    assert np.all(walking["swing"][held][:4] == 0.0)   # the next cycle's stance


def test_timing_inputs_a_master_left_wrong_count_as_the_co_simulations():
    """NaN or negative timing (a host that set the inputs wrong) gives the commands of no
    timing at all, not a NaN estimate."""
    plain, odd = MpcController(), MpcController()
    for k in range(4):
        args = (-0.05 * k, 0.1, 0.6 + PERIOD * k, 0.0)
        a = plain.sample(*args)
        b = odd.sample(*args, timing=LoopTiming(float("nan"), -0.01))
        assert (a.pulse_width, a.valve_inflate, a.valve_exhaust) == (
            b.pulse_width, b.valve_inflate, b.valve_exhaust)
        assert a.x_hat == b.x_hat


def _held_then_burst(gate: float, held: int = 40) -> tuple[float, int, int]:
    """The seated patient's foot held at 0 for ``held`` samples (the virtual patient stands
    for the IMUs' calibration while the runtime already calls the controller), then free:
    the truth is the estimator's own model from rest, fitness 1, with one lone 300 us pulse
    10 samples after the release. The lowest fitness estimate, the restarts while held and
    after."""
    c = MpcController({"triggered": 1.0, "innovation_gate": gate})
    ekf, steps = c.ekf, c.estimator_horizon.substeps
    table = c._part(c.ctrl.cycle_period, PERIOD, steps)
    p_atm = ekf.settings.p_atm
    ekf.start(np.zeros(3), 1.0, c.ctrl.sigma_fitness_start)
    for _ in range(held):
        ekf.predict(np.zeros((3, steps)), table)
        ekf.update(np.zeros(3))
    while_held = ekf.restarts
    truth = np.zeros(ocp.N_X)
    truth[ocp.FITNESS], truth[ocp.PRESSURE] = 1.0, p_atm
    lowest = 1.0
    for pulse in [0.0] * 10 + [300.0] + [0.0] * 20:
        commands = np.tile(np.array([[pulse], [0.0], [0.0]]), steps)
        truth = np.asarray(ekf.interval(truth, commands, table, ekf.p)[0]).ravel()
        ekf.predict(commands, table)
        ekf.update(truth[list(MEASURED)] - np.array([0.0, 0.0, p_atm]))
        lowest = min(lowest, float(ekf.estimate[ocp.FITNESS]))
    return lowest, while_held, ekf.restarts - while_held


def test_a_held_foot_is_not_read_as_fatigue_at_the_next_burst():
    """Without the innovation gate the filter's angle sits between the held foot and the
    free foot its model lets drop; the bias, still decaying when the first pulse comes, is
    read as fatigue: a rested muscle's estimate falls below 0.9 (measured 0.873; in HIL at
    real time one 75 us pulse took it to 0.82). With the gate every held sample restarts the
    measured states, and the burst is read as if the foot had never been held (to 1e-6;
    measured: equal), with no restart once the foot is free."""
    never_held, _, _ = _held_then_burst(16.27, held=0)
    gated, while_held, after = _held_then_burst(16.27)
    ungated, _, _ = _held_then_burst(0.0)
    assert never_held > 0.999
    assert abs(gated - never_held) < 1e-6 and while_held == 40 and after == 0
    assert ungated < 0.9


def test_a_restart_takes_the_measurement_and_keeps_what_is_not_measured():
    """Past the gate: the measured states are the measurement, their covariance the
    measurement noise's, uncorrelated with activation, its rate and fitness, whose estimate
    and covariance stay as predicted."""
    c = MpcController({"innovation_gate": 16.27})
    ekf = c.ekf
    ekf.start(np.array([0.0, 0.0, 0.0]), 0.8, 0.3)
    steps = c.estimator_horizon.substeps
    ekf.predict(np.tile(np.array([[200.0], [0.0], [0.0]]), steps),
                c._part(0.7, PERIOD, steps))
    unmeasured = [i for i in range(ocp.N_X) if i not in MEASURED]
    x, cov = ekf.x.copy(), ekf.cov.copy()
    assert ekf.update(np.array([0.5, 3.0, 1e5])) is False and ekf.restarts == 1
    assert np.allclose(ekf.x[list(MEASURED)], [0.5, 3.0, 1e5 + ekf.settings.p_atm])
    assert np.array_equal(ekf.x[unmeasured], x[unmeasured])
    assert np.array_equal(ekf.cov[np.ix_(unmeasured, unmeasured)],
                          cov[np.ix_(unmeasured, unmeasured)])
    assert np.all(ekf.cov[np.ix_(unmeasured, list(MEASURED))] == 0.0)
    assert np.array_equal(ekf.cov[np.ix_(list(MEASURED), list(MEASURED))], ekf.r)
