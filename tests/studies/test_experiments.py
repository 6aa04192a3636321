"""The §4.4-4.5 experiments in simulation: triggered cycles, the probe and its carry-over."""
from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pandas as pd
import pytest

import dropfoot.studies.experiments as ex
from dropfoot.cli.experiment import add_experiment_parser
from dropfoot.errors import ExperimentError
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.studies import probe, triggered
from dropfoot.studies.cohort import controller_parameters

CYCLES = 3
G = make_params(GAIT, {"triggered": 1.0})


@pytest.fixture(scope="module")
def sessions(fmu_dir):
    """Sessions of 3 triggered cycles: FES only, hybrid, and 'none' (no stimulation in the run)
    as the control for the probe; the runs on the default (compiled) engine, the probes on the
    FMUs."""
    params = controller_parameters(["fes", "hybrid", "none"])
    return {c: ex.run_session(triggered.ExperimentSettings.of(c, CYCLES, params[c]), fmu_dir)
            for c in ("fes", "hybrid", "none")}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dropfoot")
    add_experiment_parser(parser.add_subparsers(dest="command"))
    return parser


def test_cycles_really_triggered(sessions):
    """Exactly the cycles asked completed; each started at swing onset right after the measured
    angle was at or below the trigger angle, and no earlier than the previous cycle's swing plus
    the pause; the table ends at the hand-over (the pause after the last cycle)."""
    for session in sessions.values():
        df, cycles = session.run.timeseries, session.run.cycles
        assert list(cycles["cycle"]) == list(range(CYCLES))
        # Reached, and later cycles trimmed away (the last row may be the next trigger).
        assert df["gait.cycle_index"].iloc[:-1].max() == CYCLES - 1
        time = df["time"].to_numpy()
        for k, start in enumerate(cycles["t_start"]):
            row = int(np.flatnonzero(np.isclose(time, start))[0])
            assert df["gait.cycle_time"].iloc[row] == pytest.approx(G.t_swing, abs=1e-9)
            assert df["gait.cycle_index"].iloc[row] == k
            assert df["gait.theta_measured"].iloc[row - 1] <= G.trigger_angle
        swing = cycles["t_swing_end"] - cycles["t_start"]
        assert np.allclose(swing, G.cycle_period - G.t_swing, atol=2e-3)
        gaps = cycles["t_start"].to_numpy()[1:] - cycles["t_swing_end"].to_numpy()[:-1]
        assert np.all(gaps >= G.pause - 1e-9)
        assert time[-1] == pytest.approx(cycles["t_swing_end"].iloc[-1] + G.pause, abs=1e-9)
        # seated: no ground contact
        for name in ("gait.ground_stiffness", "gait.ground_damping", "ankle.torque_contact"):
            assert (df[name] == 0.0).all(), name


def test_fatigue_carries_over_and_lowers_the_fes_response(sessions):
    """Eq. (1): with recruitment w > 0 the fitness falls towards f_min < 1, and it recovers only
    towards 1 at (1 - f) / tau_rec, so after a run with FES the muscle starts the post probe
    less fit than the pre probe. The probe's torque is F_max M_u times an activation driven by
    f w, so the same 300 us pulse lifts the foot less: dtheta_post <= dtheta_pre. The post
    probe starts exactly where the run ended (the fitness is handed over), and the 'none'
    session, whose run does not stimulate, shows that the drop after the FES run is more than
    what the pre probe itself and the foot's start angle account for."""
    fes, none = sessions["fes"], sessions["none"]
    assert fes.post.start.fitness == fes.run.end.fitness
    assert fes.run.start.fitness == fes.pre.end.fitness
    assert fes.run.end.fitness < fes.run.start.fitness
    assert fes.post.fitness_at_pulse < fes.pre.fitness_at_pulse
    assert fes.post.dtheta_deg <= fes.pre.dtheta_deg
    assert fes.post.dtheta_deg < none.post.dtheta_deg <= none.pre.dtheta_deg
    assert abs(fes.post.theta_before_deg - fes.pre.theta_before_deg) < 0.1  # settled foot
    assert fes.run.end.activation < 5e-3  # the untransferred activation had decayed
    assert none.run.cycles["peak_pulse_width_us"].max() == 0.0
    assert fes.pre.dtheta_deg > 10.0  # a real response to measure


def test_files_and_columns(sessions, tmp_path):
    """experiment.csv (Table 6), probe.csv (Table 7), the per-cycle table and the figures."""
    chosen = [sessions["fes"], sessions["hybrid"]]
    paths = ex.write_experiment(chosen, tmp_path)
    assert {p.name for p in paths} == {"experiment.csv", "experiment_cycles.csv", "probe.csv",
                                       "experiment_accuracy.png", "probe.png",
                                       "experiment.json"}
    assert all(p.stat().st_size > 0 for p in paths)
    record = json.loads((tmp_path / "experiment.json").read_text())
    assert set(record["sessions"]) == {"fes", "hybrid"}
    assert record["sessions"]["fes"]["parameter_set"]["name"] == "physiological"
    assert record["sessions"]["fes"]["cycles"] == CYCLES and "commit" in record
    table6 = pd.read_csv(tmp_path / "experiment.csv")
    assert list(table6["controller"]) == ["fes", "hybrid"]
    assert {"accuracy_mean", "accuracy_first", "accuracy_last", "fatigue_final",
            "cycles"} <= set(table6.columns)
    assert (table6["cycles"] == CYCLES).all()
    per_cycle = pd.read_csv(tmp_path / "experiment_cycles.csv")
    for controller, row in table6.set_index("controller").iterrows():
        acc = per_cycle.loc[per_cycle["controller"] == controller, "accuracy"]
        assert row["accuracy_mean"] == pytest.approx(acc.mean())
    table7 = pd.read_csv(tmp_path / "probe.csv")
    assert list(table7.columns[:3]) == ["controller", "dtheta_pre_deg", "dtheta_post_deg"]
    assert np.isfinite(table7[["dtheta_pre_deg", "dtheta_post_deg"]].to_numpy()).all()


def test_short_estimate_is_extended_until_the_cycles_complete(fmu_dir, monkeypatch):
    """A co-simulation estimated too short is repeated longer, and the count is checked."""
    monkeypatch.setattr(triggered, "estimate_run_time", lambda settings, start: 1.0)
    settings = triggered.ExperimentSettings.of("none", 2, engine="cosim")
    run = triggered.run_triggered(fmu_dir, settings, probe.rest_state())
    assert run.attempts >= 2
    assert list(run.cycles["cycle"]) == [0, 1]


def test_untriggerable_foot_is_refused():
    """A trigger angle below the foot's resting angle could never start a cycle."""
    settings = triggered.ExperimentSettings.of("fes", 2,
                                               gait={"trigger_angle": math.radians(-40.0)})
    with pytest.raises(ExperimentError, match="trigger angle"):
        triggered.estimate_run_time(settings, probe.rest_state())


def test_command_line(fmu_dir, tmp_path, capsys):
    """The subcommand runs end to end, and a user mistake is a UserError naming it."""
    from dropfoot.errors import UserError

    out = tmp_path / "exp"
    args = _parser().parse_args(["experiment", "--cycles", "1", "--controllers", "fes",
                                 "--out", str(out), "--fmu-dir", str(fmu_dir),
                                 "--no-progress"])
    assert args.func(args) == 0
    assert "Table 6 analogue" in capsys.readouterr().out
    assert (out / "probe.csv").is_file() and (out / "experiment_accuracy.png").is_file()
    for argv, needle in ((["--controllers", "fes,mpc"], "mpc"),
                         (["--set", "gait.triggered=0"], "triggered"),
                         (["--set", "muscle.tau_fat=-1"], "tau_fat"),
                         (["--set", "gait.noise_amplitude=0.01"], "noise_amplitude"),
                         (["--base-step", "0.002"], "multiple of the base step"),
                         (["--cycles", "0"], "--cycles")):
        args = _parser().parse_args(["experiment", "--out", str(out), "--fmu-dir",
                                     str(fmu_dir), *argv])
        with pytest.raises(UserError, match=needle.replace(".", r"\.")):
            args.func(args)


def test_command_line_engines_agree(fmu_dir, tmp_path):
    """--engine compiled and --engine cosim: the same tables within the co-simulation's
    coupling error at 1 ms (one hybrid cycle: accuracy 67.87 % against 67.70 %), the engine
    recorded in experiment.csv, the probes (on the FMUs either way) alike."""
    tables = {}
    for engine in ("compiled", "cosim"):
        out = tmp_path / engine
        args = _parser().parse_args(["experiment", "--cycles", "1", "--controllers", "hybrid",
                                     "--out", str(out), "--fmu-dir", str(fmu_dir),
                                     "--no-progress", "--engine", engine])
        assert args.func(args) == 0
        tables[engine] = {name: pd.read_csv(out / name) for name in
                          ("experiment.csv", "experiment_cycles.csv", "probe.csv")}
    got, want = tables["compiled"], tables["cosim"]
    assert list(got["experiment.csv"]["engine"]) == ["compiled"]
    assert list(want["experiment.csv"]["engine"]) == ["cosim"]
    for column, atol in (("accuracy_mean", 1.0), ("fatigue_final", 1e-3),
                         ("run_duration_s", 1e-9), ("peak_pressure_kPa", 5.0)):
        assert got["experiment.csv"][column].iloc[0] == pytest.approx(
            want["experiment.csv"][column].iloc[0], abs=atol), column
    np.testing.assert_array_equal(got["experiment_cycles.csv"]["t_start"],
                                  want["experiment_cycles.csv"]["t_start"])
    for column in ("dtheta_pre_deg", "dtheta_post_deg", "fitness_post"):
        assert got["probe.csv"][column].iloc[0] == pytest.approx(
            want["probe.csv"][column].iloc[0], abs=0.05), column


def test_triggered_accuracy_statistics_skip_and_count_the_cycles_without_a_swing():
    """Cycles where eq. (23) is undefined (NaN) are left out of the statistics over cycles and
    counted; first and last stay as they are."""
    from dropfoot.studies.experiments import _accuracy_statistics

    acc = np.array([50.0, np.nan, 60.0, 70.0])
    stats = _accuracy_statistics(acc)
    defined = acc[np.isfinite(acc)]
    assert stats["accuracy_mean"] == pytest.approx(defined.mean())
    assert stats["accuracy_sd"] == pytest.approx(defined.std(ddof=1))
    assert (stats["accuracy_min"], stats["accuracy_max"]) == (defined.min(), defined.max())
    assert stats["accuracy_undefined_cycles"] == 1
    assert stats["accuracy_first"] == acc[0] and stats["accuracy_last"] == acc[-1]
    assert np.isnan(_accuracy_statistics(np.array([np.nan]))["accuracy_mean"])
