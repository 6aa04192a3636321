"""``dropfoot study``: FES, PAM and hybrid over several cycles, Figs. 7-9 and study.csv.

The studies here are a few cycles long, so they check the plumbing and the physics that holds
for any run length; whether the paper's comparisons (hybrid J lowest, FES accuracy falling more,
FES fatigue plateau higher) hold in our model is a research result reported in
docs/results.md, not asserted.
"""
from __future__ import annotations

import argparse
import math

import numpy as np
import pandas as pd
import pytest

from dropfoot.cli import app as cli
from dropfoot.cli.study import add_study_parser
from dropfoot.model.parameters import GAIT, MUSCLE, make_params
from dropfoot.studies.plateau import PLATEAU_WINDOW, fatigue_plateau
from dropfoot.studies.study import (
    FIGURE_FILES,
    PARAMETER_COLUMNS,
    STUDY_COLUMNS,
    paper_parameters,
)

F_MIN = next(p.default for p in MUSCLE if p.name == "f_min")
REQUIRED = ("controller", "J", "accuracy_mean", "accuracy_first", "accuracy_last",
            "fatigue_plateau", *PARAMETER_COLUMNS)
OWN = {"fes": ("kp", "ki_sample", "kd_sample"), "pam": ("t_pc", "t_pr"),
       "hybrid": ("kp", "ki_sample", "kd_sample", "t_pc", "t_pr")}


def _with_study(original):
    """``build_parser`` with the ``study`` subcommand registered (whether or not the CLI wires
    it in itself), so that the tests go through the real entry point ``dropfoot.cli.app.main``."""
    def build_parser():
        parser = original()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        if "study" not in sub.choices:
            add_study_parser(sub)
        return parser

    return build_parser


@pytest.fixture(autouse=True)
def study_command(monkeypatch):
    monkeypatch.setattr(cli, "build_parser", _with_study(cli.build_parser))


def run(*argv: str) -> int:
    return cli.main(["study", *argv])


@pytest.fixture(scope="module")
def table3_study(tmp_path_factory, fmu_dir):
    """A 3-cycle study with the paper's Table 3 values, in this process."""
    out = tmp_path_factory.mktemp("study_table3")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(cli, "build_parser", _with_study(cli.build_parser))
        rc = run("--cycles", "3", "--out", str(out), "--no-optimize", "--workers", "1",
                 "--fmu-dir", str(fmu_dir), "--no-progress")
    assert rc == 0
    return out, pd.read_csv(out / "study.csv").set_index("controller")


def test_files_columns_and_one_row_per_controller(table3_study):
    out, table = table3_study
    for name in (*FIGURE_FILES, "study.csv", "study.json", "cycles_fes.csv",
                 "cycles_pam.csv", "cycles_hybrid.csv"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
    for name in FIGURE_FILES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(REQUIRED) <= set(STUDY_COLUMNS)
    assert list(table.reset_index().columns) == list(STUDY_COLUMNS)
    assert sorted(table.index) == ["fes", "hybrid", "pam"] and table.index.is_unique
    assert (table["cycles"] == 3).all()
    for name in ("fes", "pam", "hybrid"):
        assert len(pd.read_csv(out / f"cycles_{name}.csv")) == 3


def test_parameters_are_table3_and_nan_where_a_controller_has_none(table3_study):
    _, table = table3_study
    for name, own in OWN.items():
        for column in PARAMETER_COLUMNS:
            value = table.loc[name, column]
            if column in own:
                assert value == pytest.approx(paper_parameters(name)[column])
            else:
                assert math.isnan(value), (name, column)
        assert table.loc[name, "parameter_source"] == "paper Table 3"
    assert table.loc["fes", "kp"] == 1000.0 and table.loc["hybrid", "t_pr"] == 0.69


def test_physics_of_the_rows(table3_study):
    """Eq. (1) keeps fitness in [f_min, 1], so fatigue in [0, 1 - f_min]; with no stimulation
    (PAM only) fitness never leaves 1; the two PID controllers stimulate in swing, so their
    muscle tires; an FES-only PAM stays vented; the controllers and the 600 kPa supply keep
    eq. (18) by construction."""
    _, table = table3_study
    for column in ("fatigue_final", "fatigue_plateau", "fatigue_extrapolated"):
        values = table[column].dropna()
        assert ((values >= 0.0) & (values <= 1.0 - F_MIN)).all(), column
    assert table.loc["pam", "fatigue_final"] == 0.0 and table.loc["pam", "J_fatigue"] == 0.0
    assert table.loc["fes", "fatigue_final"] > 0.0 and table.loc["hybrid", "fatigue_final"] > 0.0
    assert table.loc["fes", "J_pressure"] < 1e-3
    for column in ("J", "accuracy_mean", "accuracy_first", "accuracy_last", "accuracy_change"):
        assert np.isfinite(table[column]).all(), column
    assert (table["accuracy_mean"] <= 100.0).all()
    assert (table["violations"] == 0).all()
    assert np.allclose(table["J"], table["J_tracking"] + table["J_fatigue"]
                       + table["J_pressure"])


def test_three_cycles_cannot_show_a_plateau(table3_study):
    """A plateau needs the change over the last 10 cycles: never claimed from 3."""
    _, table = table3_study
    assert not table["plateau_reached"].any()
    assert table["fatigue_plateau"].isna().all()


def _optimum_csv(path, controller: str, values: dict) -> None:
    """A file laid out as ``dropfoot optimize`` writes it (optimum row, then Table 3 row)."""
    paper = paper_parameters(controller)
    pd.DataFrame([{"controller": controller, **values, "J": 1.0, "J_cosim": 1.1,
                   "accuracy_mean": 50.0, "accuracy_cosim": 49.0, "evaluations": 7},
                  {"controller": f"{controller} (Table 3)", **paper, "J": 2.0,
                   "accuracy_mean": 40.0}]).to_csv(path, index=False)


def test_tiny_optimisation_with_parameter_files(tmp_path, fmu_dir, capsys):
    """PAM optimised with a tiny budget (1 cycle per evaluation, 1 generation); FES and hybrid
    read from optimum_<c>.csv files; a 2-cycle co-simulation of each."""
    fes = {"kp": 200.0, "ki_sample": 1.0, "kd_sample": 50.0}
    hybrid = {"kp": 20.0, "ki_sample": 2.0, "kd_sample": 300.0, "t_pc": 0.1, "t_pr": 0.5}
    _optimum_csv(tmp_path / "optimum_fes.csv", "fes", fes)
    _optimum_csv(tmp_path / "optimum_hybrid.csv", "hybrid", hybrid)
    out = tmp_path / "study"
    rc = run("--cycles", "2", "--out", str(out), "--gains", str(tmp_path / "optimum_fes.csv"),
             str(tmp_path / "optimum_hybrid.csv"), "--optimize-cycles", "1", "--popsize", "1",
             "--maxiter", "1", "--workers", "1", "--fmu-dir", str(fmu_dir))
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    table = pd.read_csv(out / "study.csv").set_index("controller")
    assert sorted(table.index) == ["fes", "hybrid", "pam"]
    for name, values in (("fes", fes), ("hybrid", hybrid)):
        assert table.loc[name, "parameter_source"].startswith("file ")
        for column, value in values.items():
            assert table.loc[name, column] == value
    pam = table.loc["pam"]
    assert pam["parameter_source"].startswith("optimized")
    period = make_params(GAIT).cycle_period
    assert 0.0 <= pam["t_pc"] <= pam["t_pr"] <= period
    assert math.isnan(pam["kp"]) and math.isnan(table.loc["fes", "t_pc"])
    assert math.isfinite(pam["J_tuning"]) and pam["tuning_cycles"] == 1
    assert pam["fatigue_final"] == 0.0
    assert all((out / name).is_file() for name in FIGURE_FILES)
    assert "pam: parameters from optimized" in captured.out


# ------------------------------------------------------------------------------ user errors
def _assert_clean_error(rc: int, err: str, *needles: str) -> None:
    assert rc == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_missing_parameter_file(tmp_path, capsys):
    rc = run("--out", str(tmp_path / "o"), "--gains", str(tmp_path / "nope.csv"))
    _assert_clean_error(rc, capsys.readouterr().err, "nope.csv", "does not exist")


def test_parameter_file_with_valves_out_of_order(tmp_path, capsys):
    _optimum_csv(tmp_path / "optimum_pam.csv", "pam", {"t_pc": 0.6, "t_pr": 0.2})
    rc = run("--out", str(tmp_path / "o"), "--gains", str(tmp_path / "optimum_pam.csv"))
    _assert_clean_error(rc, capsys.readouterr().err, "t_pc", "t_pr")


def test_parameter_file_without_an_optimum_row(tmp_path, capsys):
    pd.DataFrame([{"controller": "fes (Table 3)", "kp": 1.0, "ki_sample": 1.0,
                   "kd_sample": 1.0}]).to_csv(tmp_path / "x.csv", index=False)
    rc = run("--out", str(tmp_path / "o"), "--gains", str(tmp_path / "x.csv"))
    _assert_clean_error(rc, capsys.readouterr().err, "x.csv", "no row")


def test_same_controller_in_two_files(tmp_path, capsys):
    for name in ("a.csv", "b.csv"):
        _optimum_csv(tmp_path / name, "pam", {"t_pc": 0.1, "t_pr": 0.5})
    rc = run("--out", str(tmp_path / "o"), "--gains", str(tmp_path / "a.csv"),
             "--gains", str(tmp_path / "b.csv"), "--no-optimize")
    _assert_clean_error(rc, capsys.readouterr().err, "pam", "a.csv", "b.csv")


@pytest.mark.parametrize("option", ["--cycles", "--optimize-cycles", "--workers"])
def test_non_positive_counts(tmp_path, capsys, option):
    rc = run("--out", str(tmp_path / "o"), option, "0")
    _assert_clean_error(rc, capsys.readouterr().err, option)


def test_output_path_that_is_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    rc = run("--out", str(tmp_path / "f"), "--no-optimize")
    _assert_clean_error(rc, capsys.readouterr().err, "not a folder")


# ---------------------------------------------------------------------------------- plateau
def test_plateau_of_a_flat_sequence_and_its_onset():
    values = [0.1, 0.2, 0.3] + [0.4] * 20
    result = fatigue_plateau(values)
    assert result.reached and result.plateau == 0.4 and result.final == 0.4
    assert result.cycle == 3  # fatigue is 0.4 from the end of cycle 3 (0-based) on


def test_no_stimulation_is_a_plateau_at_zero():
    result = fatigue_plateau([0.0] * 15)
    assert result.reached and result.plateau == 0.0 and result.extrapolated == 0.0


def test_rising_fatigue_has_no_plateau_but_an_extrapolated_asymptote():
    """A cycle repeated identically approaches its periodic state geometrically (eq. 1 is
    linear in fitness), where the extrapolation is exact."""
    n = np.arange(1, 61)
    values = 0.5 * (1.0 - 0.97 ** n)
    result = fatigue_plateau(values)
    assert not result.reached and math.isnan(result.plateau)
    assert result.final == pytest.approx(values[-1])
    assert result.change_window > 0.02
    assert result.extrapolated == pytest.approx(0.5, rel=1e-9)


def test_linear_rise_cannot_be_extrapolated_and_short_runs_are_not_judged():
    assert math.isnan(fatigue_plateau(np.linspace(0.01, 0.6, 60)).extrapolated)
    short = fatigue_plateau([0.2] * PLATEAU_WINDOW)
    assert not short.reached and math.isnan(short.change_window)
    assert fatigue_plateau([0.2] * (PLATEAU_WINDOW + 1)).reached


def test_hybrid_is_optimised_last_and_seeded_with_the_other_settings(monkeypatch):
    """obtain_parameters runs FES and PAM first whatever the order asked, hands their settings
    to the hybrid search as starts, says so in the source, and returns the order asked."""
    import dropfoot.studies.tuning as tuning
    from dropfoot.studies.study import obtain_parameters
    from dropfoot.studies.tuning import OptimizationResult

    calls = []

    def fake_optimize(name, cycles, *, starts, **_):
        calls.append((name, [dict(s) for s in starts]))
        gains = {"kp": 7.0, "ki_sample": 1.0, "kd_sample": 2.0}
        found = {"fes": gains, "pam": {"t_pc": 0.8, "t_pr": 0.9},
                 "hybrid": {**gains, "t_pc": 0.8, "t_pr": 0.9}}[name]
        return OptimizationResult(name, found, 1.0, 50.0, 1)

    monkeypatch.setattr(tuning, "optimize", fake_optimize)
    settings = obtain_parameters(("hybrid", "fes", "pam"), optimize_cycles=1)
    assert list(settings) == ["hybrid", "fes", "pam"]
    assert [name for name, _ in calls] == ["fes", "pam", "hybrid"]
    hybrid_starts = calls[-1][1]
    assert {"pid_form": 1.0, "kp": 7.0, "ki_sample": 1.0, "kd_sample": 2.0, "t_pc": 0.8,
            "t_pr": 0.9} in hybrid_starts
    assert "FES and PAM settings" in settings["hybrid"].source
    alone = obtain_parameters(("hybrid",), optimize_cycles=1)
    assert "settings" not in alone["hybrid"].source and len(calls[-1][1]) == 1


def test_optimiser_tunes_over_the_study_cycles_on_the_chosen_engine(tmp_path, fmu_dir,
                                                                    monkeypatch):
    """Without --optimize-cycles the optimiser scores candidates over --cycles (tuning over
    fewer cycles than the study scores inverted the ranking), on --engine; study.json says so."""
    import json

    import dropfoot.studies.tuning as tuning
    from dropfoot.studies.tuning import OptimizationResult

    calls = []

    def fake_optimize(name, cycles, *, engine, **_):
        calls.append((name, cycles, engine))
        return OptimizationResult(name, paper_parameters(name), 1.0, 50.0, 1)

    monkeypatch.setattr(tuning, "optimize", fake_optimize)
    out = tmp_path / "study"
    rc = run("--cycles", "2", "--out", str(out), "--engine", "reference", "--workers", "1",
             "--fmu-dir", str(fmu_dir), "--no-progress")
    assert rc == 0
    assert sorted(calls) == [("fes", 2, "reference"), ("hybrid", 2, "reference"),
                             ("pam", 2, "reference")]
    info = json.loads((out / "study.json").read_text())
    assert info["optimizer"]["optimize_cycles"] == 2
    assert info["optimizer"]["engine"] == "reference"
    assert "reference engine" in info["controllers"]["pam"]["source"]


def test_without_mpc_the_study_has_no_mpc_row_or_file(table3_study):
    """The MPC is optional: a study not asked for it writes the three rows and files only."""
    out, table = table3_study
    assert "mpc" not in table.index and not (out / "cycles_mpc.csv").exists()
    assert "mpc" not in __import__("json").loads((out / "study.json").read_text())


def test_with_mpc_the_study_adds_an_mpc_row_scored_alike(tmp_path, fmu_dir):
    """``with_mpc``: a row ``mpc`` after the others, its J the mean per cycle (the other rows'
    reading) of its own per-cycle table, that table the one the MPC gives on the same patient
    through :func:`dropfoot.sim.mpc_loop.sampled_closed_loop` (the study's patient reached its
    prediction model), and its settings recorded in study.json."""
    import json

    from dropfoot.control.mpc.controller import MpcController
    from dropfoot.model.parameter_sets import physiological
    from dropfoot.sim.evaluation import reference_table
    from dropfoot.sim.metrics import cycle_metrics
    from dropfoot.sim.mpc_loop import sampled_closed_loop
    from dropfoot.studies.study import run_study

    patient = {"muscle": {"tau_fat": 20.0, "u_threshold": 60.0}}
    params = physiological().with_values(patient, "a test patient")
    result = run_study(tmp_path, 1, controllers=("pam",), optimize=False, fmu_dir=fmu_dir,
                       with_mpc=True, params=params)
    table = result.table.set_index("controller")
    assert list(table.index) == ["pam", "mpc"]
    cycles = pd.read_csv(tmp_path / "cycles_mpc.csv")
    assert table.loc["mpc", "J"] == pytest.approx(cycles["J"].mean(), rel=1e-12)
    assert table.loc["mpc", "J_horizon"] == table.loc["pam", "J_horizon"] == "mean"
    assert table.loc["mpc", "violations"] == 0 and np.isnan(table.loc["mpc", "kp"])
    controller = MpcController(plant=patient)
    run_, _ = sampled_closed_loop(controller.sample, 1, plant=patient)
    alone = cycle_metrics(reference_table(run_), make_params(GAIT))
    np.testing.assert_allclose(cycles["J"], alone["J"], rtol=1e-9)
    assert json.loads((tmp_path / "study.json").read_text())["mpc"]["overrides"] == {}
