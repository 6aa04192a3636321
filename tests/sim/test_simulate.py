"""``dropfoot simulate``: the closed-loop job, its metrics, its outputs and its error messages.

Runs are short (2-3 gait cycles) and each is made once per module. The assertions are
properties of the physics and of the definitions (eqs. 18, 20, 23), not numbers from a run.
"""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.results import read_csv
from dropfoot.cli.app import build_parser, main
from dropfoot.errors import SettingsError
from dropfoot.fmi import library
from dropfoot.io.outputs import write_outputs
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim import cosimulation as simulate
from dropfoot.sim.cosimulation import SimulationSettings, run_simulation
from dropfoot.sim.metrics import cycle_cost
from dropfoot.system.scenario import parse_assignments as parse_settings

SCRIPT = Path(sys.executable).parent / "dropfoot"
GAIT_DEFAULTS = make_params(GAIT)
CYCLES = 3
DATA_FILES = ("timeseries.csv", "timeseries.units.json", "cycles.csv", "summary.json",
              "SystemStructure.ssd")
PNG_FILES = ("fig7_tracking.png", "fig8_accuracy.png", "fig9_fatigue.png", "actuation.png")
SUMMARY_KEYS = {"J", "J_tracking", "J_fatigue", "J_pressure", "J_definition", "accuracy_mean",
                "accuracy_first", "accuracy_last", "fatigue_final", "constraint_violations",
                "wall_time_s", "real_time_factor", "simulated_time_s", "cycles", "controller",
                "settings"}
SETTINGS_KEYS = {"base_step", "algorithm", "parameters", "commit", "version"}


def _error_lines(stderr: str) -> list[str]:
    """stderr without the notice of an FMU rebuild (printed when the work tree changed after
    the session's FMUs were built), which is not part of the error message."""
    return [line for line in stderr.strip().splitlines()
            if not line.startswith("building the FMUs into ")]


# ---------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def hybrid_cli(fmu_dir, tmp_path_factory):
    """One 3-cycle hybrid run through the command line: (exit code, stdout, stderr, folder)."""
    import contextlib
    import io

    out = tmp_path_factory.mktemp("sim") / "hybrid"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = main(["simulate", "--controller", "hybrid", "--cycles", str(CYCLES), "--out",
                   str(out), "--fmu-dir", str(fmu_dir), "--no-progress"])
    return rc, stdout.getvalue(), stderr.getvalue(), out


@pytest.fixture(scope="module")
def runs(fmu_dir):
    """``runs(controller) -> SimulationRun`` over 2 cycles, each made once per module."""
    cache: dict[str, simulate.SimulationRun] = {}

    def get(controller: str) -> simulate.SimulationRun:
        if controller not in cache:
            cache[controller] = run_simulation(SimulationSettings(controller, cycles=2), fmu_dir)
        return cache[controller]

    return get


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text(encoding="utf-8"))


def _swing(df: pd.DataFrame) -> np.ndarray:
    return df["gait.in_swing"].to_numpy() == 1.0


# ------------------------------------------------------------------------------------ outputs
def test_cli_run_writes_the_data_files_and_the_figures(hybrid_cli):
    rc, out, err, folder = hybrid_cli
    assert rc == 0, err
    assert "Traceback" not in err
    for name in DATA_FILES + PNG_FILES:
        path = folder / name
        assert path.is_file() and path.stat().st_size > 0, name
    for name in PNG_FILES:
        assert (folder / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]  # no staging left
    assert str(folder) in out and "J =" in out and "accuracy" in out


def test_timeseries_csv_has_time_and_signals_with_units(hybrid_cli):
    folder = hybrid_cli[3]
    df = read_csv(folder / "timeseries.csv")
    units = df.attrs["units"]
    assert units["time"] == "s"
    assert units["ankle.theta"] == "rad"
    assert units["controller.pulse_width"] == "us"
    assert df["time"].iloc[-1] == pytest.approx(CYCLES * GAIT_DEFAULTS.cycle_period)
    assert np.all(np.diff(df["time"].to_numpy()) > 0)


def test_cycles_csv_has_one_row_per_cycle(hybrid_cli):
    cycles = pd.read_csv(hybrid_cli[3] / "cycles.csv")
    assert {"cycle", "accuracy", "fatigue"} <= set(cycles.columns)
    assert list(cycles["cycle"]) == list(range(CYCLES))
    np.testing.assert_allclose(cycles["t_start"], np.arange(CYCLES) * GAIT_DEFAULTS.cycle_period,
                               atol=1e-9)


def test_summary_has_the_required_keys_and_J_is_the_sum_of_its_terms(hybrid_cli):
    s = _summary(hybrid_cli[3])
    assert SUMMARY_KEYS <= set(s), SUMMARY_KEYS - set(s)
    assert SETTINGS_KEYS <= set(s["settings"])
    assert "mean" in s["J_definition"].lower()
    assert s["J"] == pytest.approx(s["J_tracking"] + s["J_fatigue"] + s["J_pressure"],
                                   rel=1e-12)
    assert s["cycles"] == CYCLES and s["controller"] == "hybrid"
    assert s["simulated_time_s"] == pytest.approx(CYCLES * GAIT_DEFAULTS.cycle_period)
    assert s["real_time_factor"] == pytest.approx(s["simulated_time_s"] / s["wall_time_s"])
    from dropfoot.fmi.build import DEFAULT_MACRO_STEP

    assert s["settings"]["base_step"] == DEFAULT_MACRO_STEP
    assert s["settings"]["algorithm"] == "jacobi"


def test_summary_records_its_J_horizon_and_J_under_every_reading(hybrid_cli):
    """summary.json says which reading its J is (the default, the mean per cycle) and gives J
    under each: the sum is n times the mean, the first is cycle 0's J of cycles.csv."""
    s = _summary(hybrid_cli[3])
    cycles = pd.read_csv(hybrid_cli[3] / "cycles.csv")
    assert s["J_horizon"] == s["settings"]["J_horizon"] == "mean"
    by = s["J_by_horizon"]
    assert by["mean"] == pytest.approx(s["J"], rel=1e-12)
    assert by["sum"] == pytest.approx(len(cycles) * by["mean"], rel=1e-12)
    assert by["first"] == pytest.approx(cycles["J"].iloc[0], rel=1e-12)


@pytest.mark.parametrize("horizon", ["first", "sum"])
def test_summary_under_another_J_horizon_reports_that_reading(hybrid_cli, horizon):
    from dropfoot.sim.summary import summary

    cycles = pd.read_csv(hybrid_cli[3] / "cycles.csv")
    s = summary(cycles, SimulationSettings("hybrid", cycles=CYCLES, J_horizon=horizon),
                wall_time_s=1.0, simulated_time_s=1.0)
    assert s["J_horizon"] == horizon and horizon in s["J_definition"]
    assert s["J"] == pytest.approx(s["J_by_horizon"][horizon], rel=1e-12)
    assert s["J"] == pytest.approx(s["J_tracking"] + s["J_fatigue"] + s["J_pressure"],
                                   rel=1e-12)


def test_an_unknown_J_horizon_is_refused_by_the_settings():
    with pytest.raises(ValueError, match="J_horizon"):
        SimulationSettings("hybrid", J_horizon="median")


def test_summary_cost_agrees_with_cycle_cost_recomputed_from_the_csv(hybrid_cli):
    """From timeseries.csv alone: cycle c is the rows with gait.cycle_index == c plus the first
    row of cycle c + 1 (its end at time (c + 1) T); the tracking term runs over the swing
    samples and that end row. cycle_cost on those samples gives cycles.csv's terms, and their
    mean over the cycles is the summary's J."""
    folder = hybrid_cli[3]
    df = read_csv(folder / "timeseries.csv")
    cycles = pd.read_csv(folder / "cycles.csv")
    s = _summary(folder)
    index = df["gait.cycle_index"].to_numpy()
    totals = []
    for c in range(CYCLES):
        rows = np.append(np.flatnonzero(index == c), np.flatnonzero(index == c + 1)[0])
        seg = df.iloc[rows]
        assert seg["time"].iloc[-1] == pytest.approx((c + 1) * GAIT_DEFAULTS.cycle_period)
        swing = _swing(seg)
        swing[-1] = True
        terms = cycle_cost(seg["time"], seg["ankle.theta"], seg["gait.theta_ref"],
                           seg["muscle.fitness"], seg["pam_valve.pressure"], swing,
                           s["w1"], s["w2"])
        row = cycles.loc[cycles["cycle"] == c].iloc[0]
        assert row["J_tracking"] == pytest.approx(terms.tracking, rel=1e-9)
        assert row["J_fatigue"] == pytest.approx(terms.fatigue, rel=1e-9, abs=1e-12)
        assert row["J_pressure"] == pytest.approx(terms.pressure, rel=1e-9)
        assert row["J"] == pytest.approx(terms.total, rel=1e-9)
        totals.append(terms.total)
    assert s["J"] == pytest.approx(np.mean(totals), rel=1e-9)


def test_accuracy_and_fatigue_follow_their_definitions(hybrid_cli):
    """Eq. (23) on a cycle's swing samples with theta_base the first of them; fatigue is
    1 - fitness at the cycle's end."""
    from dropfoot.sim.metrics import tracking_accuracy

    folder = hybrid_cli[3]
    df = read_csv(folder / "timeseries.csv")
    cycles = pd.read_csv(folder / "cycles.csv")
    last = CYCLES - 1
    seg = df[df["gait.cycle_index"] == last]
    swing = _swing(seg)
    theta = seg["ankle.theta"].to_numpy()[swing]
    expected = tracking_accuracy(theta, seg["gait.theta_ref"].to_numpy()[swing], theta[0])
    assert cycles["accuracy"].iloc[-1] == pytest.approx(expected, rel=1e-9)
    assert cycles["fatigue"].iloc[-1] == pytest.approx(1.0 - df["muscle.fitness"].iloc[-1])
    assert _summary(folder)["fatigue_final"] == pytest.approx(cycles["fatigue"].iloc[-1])


def test_default_commands_respect_the_constraints(hybrid_cli):
    """Eq. (18): the Table 3 controllers keep 0..300 us and 0..600 kPa: no violation counted."""
    folder = hybrid_cli[3]
    cycles = pd.read_csv(folder / "cycles.csv")
    assert (cycles["violations"] == 0).all()
    assert (cycles["peak_pulse_width_us"] <= 300.0).all()
    assert (cycles["peak_pressure_kPa"] <= 600.0 + 1e-6).all()
    assert _summary(folder)["constraint_violations"] == 0


# ------------------------------------------------------------------------------------ physics
def test_without_assistance_the_foot_drops_and_tracks_far_worse(runs, hybrid_cli):
    """'none': the foot hangs far below the reference in swing (mean gap > 5 deg), and its
    accuracy is negative (worse than holding the toe-off angle) and well below the hybrid's."""
    none = runs("none")
    df = none.timeseries
    swing = _swing(df)
    gap = (df["gait.theta_ref"] - df["ankle.theta"]).to_numpy()[swing]
    assert math.degrees(gap.mean()) > 5.0
    hybrid = _summary(hybrid_cli[3])
    assert none.summary["accuracy_mean"] < 0.0
    assert none.summary["accuracy_mean"] < hybrid["accuracy_mean"] - 25.0


@pytest.mark.parametrize("controller", ["none", "pam"])
def test_no_stimulation_means_no_fatigue(runs, controller):
    run = runs(controller)
    assert (run.timeseries["controller.pulse_width"] == 0.0).all()
    np.testing.assert_allclose(run.cycles["fatigue"], 0.0, atol=1e-12)
    assert run.summary["J_fatigue"] == pytest.approx(0.0, abs=1e-9)


def test_fes_fatigues_the_muscle_cycle_after_cycle(runs):
    run = runs("fes")
    fatigue = run.cycles["fatigue"].to_numpy()
    assert fatigue[0] > 0.0
    assert np.all(np.diff(fatigue) > 0.0)
    assert run.summary["J_fatigue"] > 0.0


def test_only_the_pam_controllers_pressurise(runs):
    assert runs("pam").cycles["peak_pressure_kPa"].min() > 100.0
    assert runs("none").summary["J_pressure"] < 1e-3 * runs("pam").summary["J_pressure"]


# ----------------------------------------------------------------------------------- settings
def test_parse_settings_groups_by_component():
    got = parse_settings(["gait.cycle_period=1.2", "controller.kp=20", "controller.kp=25",
                          "pam_valve.r0 = 5e-3"])
    assert got == {"gait": {"cycle_period": 1.2}, "controller": {"kp": 25.0},
                   "pam_valve": {"r0": 5e-3}}


@pytest.mark.parametrize("item, needles", [
    ("controller.kp=abc", ("controller.kp", "abc", "not a number")),
    ("nope.x=1", ("nope", "unknown component")),
    ("controller.kp", ("controller.kp", "NAME=VALUE")),
    ("kp=3", ("kp=3", "component.parameter")),
    ("gait.t_swing=nan", ("gait.t_swing", "finite")),
])
def test_parse_settings_names_the_bad_item(item, needles):
    with pytest.raises(SettingsError) as info:
        parse_settings([item])
    for needle in needles:
        assert needle in str(info.value)


def test_set_parameters_reach_the_fmus(fmu_dir):
    """A longer gait cycle set with --set gait.cycle_period stretches the run and the cycles."""
    run = run_simulation(SimulationSettings("none", cycles=1,
                                            parameters={"gait": {"cycle_period": 1.3}}), fmu_dir)
    assert run.timeseries["time"].iloc[-1] == pytest.approx(1.3)
    assert len(run.cycles) == 1
    assert run.summary["settings"]["parameters"] == {"gait": {"cycle_period": 1.3}}


# ------------------------------------------------------------------------------------- errors
def _cli(capsys, fmu_dir, tmp_path, *argv: str):
    rc = main(["simulate", "--cycles", "2", "--out", str(tmp_path / "out"), "--fmu-dir",
               str(fmu_dir), "--no-progress", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("argv, needles", [
    (["--set", "controller.kp=abc"], ("controller.kp", "abc")),
    (["--set", "nope.x=1"], ("nope",)),
    (["--set", "gait.t_swing=5"], ("t_swing", "cycle_period")),
    (["--set", "gait.cycle_period=99"], ("cycle_period", "allowed")),
    (["--set", "muscle.nope=1"], ("muscle", "nope", "unknown")),
    (["--set", "controller.t_swing=0.5"], ("t_swing", "gait.t_swing")),
    (["--set", "muscle.u_threshold=240"], ("u_threshold", "u_saturation")),
    (["--controller", "/no/such.fmu"], ("/no/such.fmu",)),
    (["--cycles", "0"], ("--cycles",)),
    (["--base-step", "0.0007"], ("base step",)),
    (["--set", "gait.cycle_period=1.101"], ("gait.cycle_period", "record interval")),
    (["--set", "controller.t_pc=0.8", "--set", "controller.t_pr=0.3"], ("t_pc", "t_pr")),
])
def test_bad_input_fails_cleanly(capsys, fmu_dir, tmp_path, argv, needles):
    rc, out, err = _cli(capsys, fmu_dir, tmp_path, *argv)
    assert rc == 2, err
    assert "Traceback" not in err
    lines = _error_lines(err)
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not (tmp_path / "out").exists()


def test_wrong_controller_fmu_is_refused_in_one_line(capsys, fmu_dir, tmp_path):
    """A plant FMU given as the controller: the wiring problems, folded onto one line."""
    rc, out, err = _cli(capsys, fmu_dir, tmp_path, "--controller", str(fmu_dir / "muscle.fmu"))
    assert rc == 2
    lines = _error_lines(err)
    assert len(lines) == 1 and "wiring" in lines[0] and "valve_inflate" in lines[0], err


def test_a_failing_fmu_ends_with_exit_code_1_and_one_line(capsys, fmu_dir, tmp_path,
                                                          monkeypatch):
    """A CosimError (an FMU call failed mid-run) is a failed simulation, not bad input: exit
    code 1, one line naming the instance, the call and the FMU's own message."""
    from cosim.errors import CosimError

    def failing(*args, **kwargs):
        raise CosimError("ankle", 1.234, "fmi2DoStep", 3, ["[ok] fine", "[error] state is NaN"])

    monkeypatch.setattr(simulate, "run_simulation", failing)
    rc, out, err = _cli(capsys, fmu_dir, tmp_path)
    assert rc == 1
    lines = _error_lines(err)
    assert len(lines) == 1, err
    for needle in ("'ankle'", "fmi2DoStep", "1.234", "state is NaN"):
        assert needle in lines[0]
    assert not (tmp_path / "out").exists()


def test_console_script_reports_a_missing_controller_without_traceback(fmu_dir, tmp_path):
    proc = subprocess.run([str(SCRIPT), "simulate", "--controller", "/no/such.fmu",
                           "--cycles", "2", "--out", str(tmp_path / "out"),
                           "--fmu-dir", str(fmu_dir)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(_error_lines(proc.stderr)) == 1, proc.stderr
    assert "/no/such.fmu" in proc.stderr


def test_help_explains_every_option(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--help"])
    assert exc.value.code in (0, None)
    text = capsys.readouterr().out
    for option in ("--controller", "--cycles", "--out", "--set", "--base-step", "--algorithm",
                   "--fmu-dir", "--no-progress"):
        assert option in text
    assert "NAME=VALUE" in text and "component.parameter" in text and "SI" in text
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    simulate_parser = sub.choices["simulate"]
    for action in simulate_parser._actions:
        assert action.help, action.dest


# ------------------------------------------------------------------------------ write_outputs
def test_write_outputs_replaces_only_its_own_files(runs, tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "notes.txt").write_text("keep me")
    (out / "summary.json").write_text("old")
    paths = write_outputs(runs("none"), out)
    assert {p.name for p in paths} == set(DATA_FILES + PNG_FILES)
    assert (out / "notes.txt").read_text() == "keep me"
    assert json.loads((out / "summary.json").read_text())["controller"] == "none"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_a_failed_write_leaves_nothing_behind(runs, tmp_path, monkeypatch):
    from dropfoot.io import plots

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "all_figures", broken)
    with pytest.raises(OSError):
        write_outputs(runs("none"), tmp_path / "results")
    assert list(tmp_path.iterdir()) == []


def test_summary_json_is_strict_json(runs, tmp_path):
    write_outputs(runs("fes"), tmp_path)
    text = (tmp_path / "summary.json").read_text()
    json.loads(text, parse_constant=lambda name: pytest.fail(f"non-JSON constant {name}"))


# -------------------------------------------------------------------------------- ensure_fmus
def test_ensure_fmus_builds_only_when_missing_or_stale(fmu_dir, tmp_path, monkeypatch):
    from dropfoot.fmi import build

    copy = tmp_path / "fmus"
    copy.mkdir()
    for name in library.REQUIRED_FMUS:
        shutil.copyfile(fmu_dir / f"{name}.fmu", copy / f"{name}.fmu")
    calls = []
    monkeypatch.setattr(build, "build_all", lambda out: calls.append(Path(out)) or [])
    assert library.ensure_fmus(copy) == copy
    assert calls == []  # all present, stamped with this checkout's commit
    (copy / "gait.fmu").unlink()
    library.ensure_fmus(copy)
    assert len(calls) == 1  # built into a staging sibling, removed afterwards
    assert calls[0].parent == copy.parent and calls[0].name.startswith(".fmus.build-")
    assert not calls[0].exists()
    shutil.copyfile(fmu_dir / "gait.fmu", copy / "gait.fmu")
    monkeypatch.setattr(build, "source_commit", lambda: "0" * 40)
    library.ensure_fmus(copy)
    assert len(calls) == 2


def test_an_interrupted_automatic_build_leaves_the_folder_as_it_was(fmu_dir, tmp_path,
                                                                    monkeypatch):
    from dropfoot.fmi import build

    copy = tmp_path / "fmus"
    copy.mkdir()
    shutil.copyfile(fmu_dir / "gait.fmu", copy / "gait.fmu")
    before = {p.name: p.read_bytes() for p in copy.iterdir()}

    def interrupted(out):
        (Path(out) / "muscle.fmu").write_bytes(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "build_all", interrupted)
    with pytest.raises(KeyboardInterrupt):
        library.ensure_fmus(copy)
    assert {p.name: p.read_bytes() for p in copy.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["fmus"]  # no staging folder left


def test_fmu_build_commit_reads_the_stamp(fmu_dir, tmp_path):
    from dropfoot.fmi.build import source_commit

    assert library.fmu_build_commit(fmu_dir / "ankle.fmu") == source_commit()
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip")
    assert library.fmu_build_commit(junk) is None


# ------------------------------------------------------------------------- foreign controller
def test_a_foreign_controller_without_sample_period_is_assumed_40_hz(fmu_dir, tmp_path):
    """Any FMU with the controller interface runs; without a sample_period the controller
    step is assumed to be 0.025 s and the summary says so."""
    from fmu_harness import build_foreign_controller

    fmu = build_foreign_controller(tmp_path, "foreign_no_period")
    run = run_simulation(SimulationSettings(str(fmu), cycles=1), fmu_dir)
    assert run.summary["sample_period_s"] == pytest.approx(0.025)
    assert any("assumed" in note for note in run.summary["notes"])
    np.testing.assert_allclose(run.cycles["fatigue"], 0.0, atol=1e-12)


def test_the_written_system_description_reads_back_and_reruns(runs, tmp_path):
    """SystemStructure.ssd is the run's wiring as data: read back, it holds the same
    components, connections and parameter bindings (the gait timing bound to the controller),
    and the master runs it as it is, reproducing the run."""
    from cosim import Master, read_ssd
    from dropfoot.system.orthosis import controller_multiple

    run = runs("hybrid")
    write_outputs(run, tmp_path)
    system = read_ssd(tmp_path / "SystemStructure.ssd")
    assert set(system.components) == {"gait", "controller", "muscle", "pam_valve", "ankle"}
    assert system.connections == run.system.connections
    bound = system.components["controller"].parameters
    assert bound["cycle_period"] == 1.1 and bound["t_swing"] == 0.66
    settings = run.settings
    multiple = controller_multiple(0.025, settings.base_step)  # 40 Hz at the run's step
    with Master(tmp_path / "SystemStructure.ssd", settings.base_step,
                multiples={"controller": multiple}, record_interval=settings.record_interval,
                record=["ankle.theta"]) as master:
        again = master.run(0.5)
    n = len(again)
    np.testing.assert_array_equal(again["ankle.theta"].to_numpy(),
                                  run.timeseries["ankle.theta"].to_numpy()[:n])


def test_a_cycle_without_a_swing_leaves_the_summary_accuracy_mean_to_the_others(hybrid_cli):
    """A cycle whose eq. (23) is undefined (NaN: the foot did not swing) is skipped by the
    summary's mean, not propagated and not counted as a number."""
    from dropfoot.sim.summary import summary

    cycles = pd.read_csv(hybrid_cli[3] / "cycles.csv")
    cycles.loc[1, "accuracy"] = np.nan
    s = summary(cycles, SimulationSettings("hybrid", cycles=CYCLES), wall_time_s=1.0,
                simulated_time_s=1.0)
    assert s["accuracy_mean"] == pytest.approx(cycles["accuracy"].drop(index=1).mean(),
                                               rel=1e-12)
