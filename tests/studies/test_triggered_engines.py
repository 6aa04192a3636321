"""Triggered cycles on the compiled engine against its scipy reference and the FMU co-simulation.

* **Reference** (the same driver, the law and plant on floats, LSODA at 1e-10): the same
  trigger instants, |Δθ| ≤ 0.01° and per-cycle metrics to 1e-3 relative. Measured (3 cycles):
  Δθ 3e-5° (fes) and 2e-4° (hybrid), accuracy within 3e-4 points, J_tracking 2e-5 relative.
* **Co-simulation** (the gait FMU's own trigger, the master at 1 ms): the same trigger
  instants, and the metrics within the co-simulation's first-order coupling error at 1 ms
  (docs/cosimulation.md). Measured from a raised foot (2 cycles, pause 0.05 s): Δθ 0.23°
  (fes), 0.17° (hybrid), 4e-4° (none); accuracy within 0.24 points, J_tracking 0.9 %.
  The setting makes the triggers fall between the 25 ms control samples while the foot falls
  (0.061 s, then 0.25-0.3 s after the gait is armed); with the FES controller's bang-bang PID
  a settings where the co-simulation's 0.2° flips a 300 us sample can move a later trigger by
  tens of ms (docs/engines.md), so the agreement is tested where it does not.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from dropfoot.errors import ExperimentError
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim import compiled_triggered
from dropfoot.studies import probe, triggered
from dropfoot.studies.cohort import controller_parameters

SHORT_PAUSE = {"pause": 0.05}
"""The foot is still above the trigger angle when the gait is armed: it triggers while falling."""
RAISED = probe.PlantState(fitness=1.0, theta=0.0)
"""A foot held level at the start: the first trigger is during its fall, at 0.061 s."""
SAMPLE = 0.025


def _settings(controller: str, cycles: int, engine: str, gait=None):
    params = controller_parameters([controller])[controller]
    return triggered.ExperimentSettings.of(controller, cycles, params, gait=gait or {},
                                           engine=engine)


def _run(controller, cycles, engine, start, gait=None, fmu_dir=None):
    return triggered.run_triggered(fmu_dir, _settings(controller, cycles, engine, gait), start)


def _max_dtheta_deg(a: pd.DataFrame, b: pd.DataFrame) -> float:
    n = min(len(a), len(b))
    return float(np.degrees(np.max(np.abs(a["ankle.theta"].to_numpy()[:n]
                                          - b["ankle.theta"].to_numpy()[:n]))))


def _assert_triggered_at_the_gait_rule(run, gait) -> None:
    """Each cycle starts one macro step after a row whose measured angle is at or below the
    trigger angle (the gait FMU's rule); the samples are on the absolute 25 ms grid."""
    df = run.timeseries
    time = df["time"].to_numpy()
    for start in run.cycles["t_start"]:
        row = int(np.flatnonzero(np.isclose(time, start))[0])
        assert df["gait.cycle_time"].iloc[row] == pytest.approx(gait.t_swing, abs=1e-9)
        assert df["gait.theta_measured"].iloc[row - 1] <= gait.trigger_angle
    changes = np.flatnonzero(np.diff(df["controller.theta_ref"].to_numpy()) != 0.0) + 1
    assert np.allclose(np.round(time[changes] / SAMPLE) * SAMPLE, time[changes], atol=1e-12)


CASES = [("fes", RAISED, SHORT_PAUSE), ("hybrid", RAISED, SHORT_PAUSE),
         ("none", RAISED, SHORT_PAUSE), ("hybrid", probe.rest_state(), {})]


@pytest.mark.parametrize("controller,start,gait", CASES,
                         ids=["fes-falling", "hybrid-falling", "none-falling", "hybrid-rest"])
def test_compiled_matches_the_reference(controller, start, gait):
    """The compiled C and the scipy loop under the same trigger driver: the same cycles, to the
    reference's accuracy."""
    got = _run(controller, 3, "compiled", start, gait)
    want = _run(controller, 3, "reference", start, gait)
    g = make_params(GAIT, {**gait, "triggered": 1.0})
    _assert_triggered_at_the_gait_rule(got, g)
    np.testing.assert_array_equal(got.cycles["t_start"], want.cycles["t_start"])
    assert len(got.timeseries) == len(want.timeseries)
    assert _max_dtheta_deg(got.timeseries, want.timeseries) <= 0.01
    for column in ("accuracy", "J_tracking", "fatigue", "theta_onset_deg",
                   "peak_pressure_kPa"):
        np.testing.assert_allclose(got.cycles[column], want.cycles[column], rtol=1e-3,
                                   atol=1e-6, err_msg=column)


@pytest.mark.parametrize("controller", ["fes", "hybrid", "none"])
def test_compiled_matches_the_cosimulation(controller, fmu_dir):
    """The gait FMU's trigger under the master, and the compiled engine's: the same instants,
    between the control samples, and the same cycles within the co-simulation's coupling
    error."""
    got = _run(controller, 2, "compiled", RAISED, SHORT_PAUSE)
    want = _run(controller, 2, "cosim", RAISED, SHORT_PAUSE, fmu_dir)
    g = make_params(GAIT, {**SHORT_PAUSE, "triggered": 1.0})
    starts = got.cycles["t_start"].to_numpy()
    assert all(abs(t / SAMPLE - round(t / SAMPLE)) > 0.01 for t in starts)  # off the grid
    assert starts[0] > 0.01  # the first one while the foot falls, not at t = 0
    _assert_triggered_at_the_gait_rule(got, g)
    _assert_triggered_at_the_gait_rule(want, g)
    np.testing.assert_array_equal(starts, want.cycles["t_start"])
    assert _max_dtheta_deg(got.timeseries, want.timeseries) <= 0.5
    np.testing.assert_allclose(got.cycles["accuracy"], want.cycles["accuracy"], atol=0.5)
    np.testing.assert_allclose(got.cycles["J_tracking"], want.cycles["J_tracking"], rtol=0.03)
    np.testing.assert_allclose(got.cycles["fatigue"], want.cycles["fatigue"], atol=1e-3)
    assert math.degrees(abs(got.end.theta - want.end.theta)) <= 0.5


def test_chunking_does_not_change_the_run(monkeypatch):
    """The chunks are a way of running, not a model: armed chunks of one sample and chunks cut
    at every sample between cycles give the same table, bit for bit (so every call starts
    with the PID state the controller FMU has there)."""
    scenario = _settings("hybrid", 2, "compiled", SHORT_PAUSE).scenario \
        .with_parameters(**RAISED.overrides())
    default = compiled_triggered.run_compiled_triggered(scenario)
    monkeypatch.setattr(compiled_triggered, "LOOKAHEAD", 1)
    monkeypatch.setattr(compiled_triggered, "MAX_CHUNK", 1)
    chopped = compiled_triggered.run_compiled_triggered(scenario)
    n = min(len(default), len(chopped))
    assert n > 1000
    pd.testing.assert_frame_equal(default.iloc[:n], chopped.iloc[:n], check_exact=True)


def test_noise_and_unknown_engines_are_refused():
    """IMU noise needs the co-simulation (the compiled law reads the noiseless angle); an
    unknown engine is named."""
    noisy = {"noise_amplitude": 0.01}
    for engine in ("compiled", "reference"):
        with pytest.raises(ExperimentError, match="noise_amplitude.*cosim"):
            _settings("fes", 1, engine, noisy)
    assert _settings("fes", 1, "cosim", noisy).engine == "cosim"
    with pytest.raises(ExperimentError, match="unknown engine 'fast'"):
        _settings("fes", 1, "fast")
