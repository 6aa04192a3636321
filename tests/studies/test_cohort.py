"""Virtual-patient cohorts: seeded sampling inside the allowed ranges, executor-independent
tables, the summary, the fatigue fixed point and the command line."""
from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
import pytest

import dropfoot.studies.cohort as co
from dropfoot.cli.cohort import add_cohort_parser
from dropfoot.model.parameters import ALL_TABLES
from dropfoot.sim.reference import plant_params
from dropfoot.studies import population
from dropfoot.studies.executor import LocalExecutor, SerialExecutor

CONTROLLERS = ("fes", "hybrid")


@pytest.fixture(scope="module")
def serial():
    return co.run_cohort(3, 1, 1, CONTROLLERS, executor=SerialExecutor())


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dropfoot")
    add_cohort_parser(parser.add_subparsers(dest="command"))
    return parser


def test_sampling_is_seeded_and_prefix_stable():
    """Same seed, same patients; another seed, other patients; the first patients of a larger
    cohort are those of a smaller one (seeds_for depends on the index only)."""
    a, b = population.sample_cohort(5, 1), population.sample_cohort(5, 1)
    other = population.sample_cohort(5, 2)
    pd.testing.assert_frame_equal(a, b)
    names = [d.name for d in population.DISTRIBUTIONS]
    assert not np.any(np.isclose(a[names].to_numpy(), other[names].to_numpy()))
    pd.testing.assert_frame_equal(population.sample_cohort(3, 1), a.iloc[:3])


def test_every_sampled_value_is_allowed():
    """Over many patients every value set is inside its parameter's allowed range, the
    muscle's and ankle's consistency checks pass, and each sampled quantity stays in its clip
    interval; the spread is the documented one (clipping is rare)."""
    cohort = population.sample_cohort(300, 7)
    tables = {"muscle": ALL_TABLES["muscle"], "ankle": ALL_TABLES["ankle"]}
    for _, row in cohort.iterrows():
        values = {d.name: float(row[d.name]) for d in population.DISTRIBUTIONS}
        overrides = population.patient_overrides(values)
        for component, params in overrides.items():
            for p in tables[component]:
                if p.name in params:
                    assert p.problem(params[p.name]) is None, (component, p.name)
        plant_params(overrides)  # raises on an inconsistent patient
    for d in population.DISTRIBUTIONS:
        lo, hi = d.interval()
        assert cohort[d.name].between(lo, hi).all(), d.name
        x = cohort[d.name].to_numpy()
        observed = np.std(np.log(x / d.center)) if d.kind == "lognormal" else np.std(x)
        assert 0.8 * d.spread < observed < 1.2 * d.spread, d.name
    assert all(d.source for d in population.DISTRIBUTIONS)


def test_serial_and_local_executors_give_identical_tables(serial):
    """Seeded per patient and deterministic per evaluation: the same tables from 2 processes;
    another seed gives other results."""
    with LocalExecutor(workers=2) as executor:
        patients, results = co.run_cohort(3, 1, 1, CONTROLLERS, executor=executor)
    pd.testing.assert_frame_equal(patients, serial[0])
    pd.testing.assert_frame_equal(results, serial[1])
    _, again = co.run_cohort(1, 2, 1, ("fes",))
    first = serial[1][serial[1]["controller"] == "fes"].iloc[0]
    assert again["J"].iloc[0] != first["J"]


def test_tables_and_summary(serial, tmp_path):
    """One row per patient x controller, the parameters used, a summary row per controller
    whose statistics match the table, and the files."""
    patients, results = serial
    assert len(results) == 3 * len(CONTROLLERS)
    assert list(results["controller"]) == list(CONTROLLERS) * 3
    assert (results.loc[results["controller"] == "fes", "controller.kp"] == 1000.0).all()
    assert np.isfinite(results[["J", "accuracy_mean", "fatigue_final"]].to_numpy()).all()
    summary = co.summarize(results)
    assert list(summary["controller"]) == list(CONTROLLERS)
    for _, row in summary.iterrows():
        part = results[results["controller"] == row["controller"]]
        assert row["n"] == 3
        assert row["J_mean"] == pytest.approx(part["J"].mean())
        assert row["accuracy_sd"] == pytest.approx(part["accuracy_mean"].std(ddof=1))
        assert row["fatigue_p50"] == pytest.approx(part["fatigue_final"].median())
        assert row["J_p5"] <= row["J_p50"] <= row["J_p95"]
    paths = co.write_cohort(patients, results, tmp_path, cycles=1)
    assert {p.name for p in paths} == {"cohort.csv", "cohort_summary.csv", "cohort_patients.csv",
                                       "cohort_distributions.csv", "cohort_boxplots.png"}
    assert len(pd.read_csv(tmp_path / "cohort_summary.csv")) == len(CONTROLLERS)



def test_gains_files(tmp_path):
    """An optimum CSV (as dropfoot optimize writes) sets its controller's parameters; rows such
    as 'fes (Table 3)' are ignored; a file without the controller, or with a value out of range,
    is refused naming the file."""
    from dropfoot.errors import GainsFileError

    good = tmp_path / "optimum_fes.csv"
    pd.DataFrame([{"controller": "fes", "pid_form": 0.0, "kp": 200.0, "ki": 4.0, "kd": 50.0,
                   "J": 9.0},
                  {"controller": "fes (Table 3)", "kp": 1000.0, "ki": 5.0, "kd": 100.0}]
                 ).to_csv(good, index=False)
    params = co.controller_parameters(["fes", "pam"], [good])
    assert params["fes"]["kp"] == 200.0 and params["fes"]["kd"] == 50.0
    assert params["fes"]["pid_form"] == 0.0  # continuous gains say so
    continuous = tmp_path / "continuous.csv"
    pd.DataFrame([{"controller": "fes", "kp": 200.0, "ki": 4.0, "kd": 50.0}]).to_csv(
        continuous, index=False)
    with pytest.raises(GainsFileError, match="ki_sample, kd_sample.*pid_form = 0"):
        co.controller_parameters(["fes"], [continuous])
    assert params["pam"]["t_pc"] == 0.03  # Table 3
    bad = tmp_path / "bad.csv"
    pd.DataFrame([{"controller": "fes", "pid_form": 0.0, "kp": -1.0, "ki": 4.0,
                   "kd": 50.0}]).to_csv(bad, index=False)
    with pytest.raises(GainsFileError, match="bad.csv.*kp"):
        co.controller_parameters(["fes"], [bad])
    with pytest.raises(GainsFileError, match="no row"):
        co.controller_parameters(["hybrid"], [good])


def test_command_line(tmp_path, capsys):
    """The subcommand writes its files; user mistakes are one UserError each."""
    from dropfoot.errors import UserError

    out = tmp_path / "cohort"
    args = _parser().parse_args(["cohort", "--n", "2", "--cycles", "1", "--controllers",
                                 "fes,pam", "--workers", "1", "--out", str(out),
                                 "--no-progress"])
    assert args.func(args) == 0
    assert "fes" in capsys.readouterr().out
    table = pd.read_csv(out / "cohort.csv")
    assert len(table) == 4 and (out / "cohort_boxplots.png").stat().st_size > 0
    for argv, needle in ((["--n", "0"], "--n"), (["--controllers", "fes,lqr"], "lqr"),
                         (["--gains", str(tmp_path / "missing.csv")], "missing.csv"),
                         (["--params", str(tmp_path / "optimum_fes.csv")], "--gains"),
                         (["--scheduler", " "], "scheduler")):
        args = _parser().parse_args(["cohort", "--out", str(out), *argv])
        with pytest.raises(UserError, match=needle):
            args.func(args)


@pytest.mark.parametrize("controller", ["hybrid", "fes"])
def test_a_cohort_patient_scores_alike_on_the_compiled_engine_and_the_reference(controller):
    """A sampled patient (not the defaults) through evaluate_patient on both engines: the same
    J (1e-5 relative, as the compiled engine's bound), accuracy and fatigue."""
    from dropfoot.studies.cohort import CohortTask, evaluate_patient
    from dropfoot.studies.executor import seeds_for
    from dropfoot.studies.population import patient_overrides, sample_patient
    from dropfoot.system.scenario import Scenario

    patient = patient_overrides(sample_patient(int(seeds_for(1, 3)[2])))
    scenario = Scenario(controller, patient, cycles=2)
    compiled = evaluate_patient(CohortTask(2, scenario, "compiled"))
    reference = evaluate_patient(CohortTask(2, scenario, "reference"))
    assert compiled["J"] == pytest.approx(reference["J"], rel=1e-5)
    assert compiled["accuracy_mean"] == pytest.approx(reference["accuracy_mean"], abs=1e-3)
    assert compiled["fatigue_final"] == pytest.approx(reference["fatigue_final"], abs=1e-6)
    assert compiled["violations"] == reference["violations"]


def test_the_mpc_is_an_optional_cohort_controller_predicting_each_patient():
    """``mpc`` among the controllers: one row per patient, scored by the same metrics; each
    patient's row is the MPC run on (and predicting) that patient alone, and two patients
    differ. Not asked for, the default controllers have no such row."""
    from dropfoot.studies.mpc_runs import MpcTask, run_mpc_task

    patients, results = co.run_cohort(2, 1, 1, ("hybrid", "mpc"))
    mpc = results[results["controller"] == "mpc"]
    assert list(mpc["patient"]) == [0, 1] and int(mpc["violations"].sum()) == 0
    assert np.isfinite(mpc[["J", "accuracy_mean", "fatigue_final",
                            "fatigue_fixed_point"]].to_numpy()).all()
    names = [d.name for d in population.DISTRIBUTIONS]
    plant = population.patient_overrides({k: float(patients.iloc[1][k]) for k in names})
    alone = run_mpc_task(MpcTask(plant, {}, 1))["cycles"]
    assert mpc["J"].iloc[1] == pytest.approx(float(alone["J"].mean()), rel=1e-9)
    assert mpc["J"].iloc[0] != mpc["J"].iloc[1]
    assert "mpc" not in set(co.run_cohort(1, 1, 1, ("pam",))[1]["controller"])
