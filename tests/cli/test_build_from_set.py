"""``dropfoot build --controller NAME --params FILE.ssv``: one controller FMU whose parameters
start from a tuned set (its controller values and gait timing), recorded in the FMU; and the
loop closed: clinic -> identify -> optimize -> build -> a valid controller FMU."""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.results import read_csv
from dropfoot.cli.app import main
from dropfoot.fmi.slave import START_VALUES_FILE
from dropfoot.model.parameter_sets import physiological
from dropfoot.system.parameter_files import read_parameter_set, write_parameter_set
from dropfoot.system.validate import validate

TUNED = {"kp": 20.0, "ki_sample": 4.0, "kd_sample": 300.0, "t_pc": 0.1, "t_pr": 0.35}
GAIT = {"cycle_period": 1.2, "t_swing": 0.7}


def run(capsys, *argv) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def tuned(tmp_path_factory) -> Path:
    """A tuned hybrid controller on a patient with a slower gait (what optimize writes)."""
    folder = tmp_path_factory.mktemp("tuned")
    params = physiological().with_values(
        {"gait": GAIT, "muscle": {"tau_fat": 20.0}}, "test patient").with_values(
        {"controller": TUNED}, "test tuning", controller="hybrid", name="tuned")
    return write_parameter_set(params, folder / "tuned.ssv")


@pytest.fixture(scope="module")
def built(tuned, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("built")
    assert main(["build", "--controller", "hybrid", "--params", str(tuned), "--out", str(out),
                 "--no-progress"]) == 0
    return out / "controller_hybrid_tuned.fmu"


def _starts(fmu: Path) -> dict[str, float]:
    md = read_model_description(str(fmu))
    return {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}


def test_the_fmu_starts_from_the_sets_controller_values_and_gait_timing(tuned, built):
    starts = _starts(built)
    for name, value in {**TUNED, **GAIT}.items():
        assert starts[name] == value, name
    assert starts["u_max"] == 300.0  # not in the set's controller values: the table default
    md = read_model_description(str(built))
    assert "'tuned'" in md.description and str(tuned) in md.description
    assert float(md.defaultExperiment.stopTime) == GAIT["cycle_period"]
    with zipfile.ZipFile(built) as zf:
        assert zf.read("resources/parameters.ssv") == tuned.read_bytes()  # provenance kept
        carried = json.loads(zf.read(f"resources/{START_VALUES_FILE}"))["parameters"]
    assert {k: carried[k] for k in TUNED} == TUNED
    assert validate(built).ok


def test_the_built_fmu_co_simulates_as_simulate_on_the_set(capsys, tmp_path, tuned, built,
                                                           fmu_dir):
    """The FMU alone (its own start values, the plant and gait of the set) gives the run of
    ``simulate --params tuned.ssv`` (the default FMU with the set's values bound)."""
    plant_only = write_parameter_set(read_parameter_set(tuned).without_controller(),
                                     tmp_path / "plant.ssv")
    runs = {}
    for label, extra in (("set", ["--params", tuned]),
                         ("fmu", ["--controller", built, "--params", plant_only])):
        out = tmp_path / label
        rc, _, err = run(capsys, "simulate", "--cycles", "1", "--out", out, "--fmu-dir",
                         fmu_dir, "--no-progress", *extra)
        assert rc == 0, err
        runs[label] = (read_csv(out / "timeseries.csv"),
                       json.loads((out / "summary.json").read_text()))
    (a, sa), (b, sb) = runs["set"], runs["fmu"]
    assert len(a) == len(b) and a["time"].iloc[-1] == pytest.approx(GAIT["cycle_period"])
    # tolerance: the 5 ms co-simulation's 0.3 deg (tests/integration); found identical
    np.testing.assert_allclose(b["ankle.theta"], a["ankle.theta"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(b["controller.pulse_width"], a["controller.pulse_width"],
                               rtol=0, atol=1e-9)
    assert sb["J"] == pytest.approx(sa["J"], rel=1e-9)


def test_a_set_for_another_controller_is_refused_naming_both(capsys, tmp_path, tuned):
    out = tmp_path / "out"
    rc, _, err = run(capsys, "build", "--controller", "fes", "--params", tuned, "--out", out)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "'hybrid'" in err and "--controller fes" in err and str(tuned) in err
    assert not out.exists()
    rc, _, err = run(capsys, "build", "--params", tuned, "--out", out)
    assert rc == 2 and "--controller" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_clinic_identify_optimize_build_closes_the_loop(capsys, tmp_path):
    """The three commands of the README on a known virtual patient, tiny budgets."""
    data, patient = tmp_path / "clinic", tmp_path / "patient.ssv"
    assert run(capsys, "clinic", "--patient", "3", "--out", data, "--tests",
               "pam_volume,valve_flow", "--no-progress")[0] == 0
    rc, _, err = run(capsys, "identify", data, "--out", patient, "--no-progress")
    assert rc == 0, err
    opt = tmp_path / "opt"
    rc, _, err = run(capsys, "optimize", "--controller", "hybrid", "--params", patient,
                     "--cycles", "1", "--popsize", "1", "--maxiter", "1", "--no-confirm",
                     "--workers", "1", "--out", opt, "--no-progress")
    assert rc == 0, err
    tuned = read_parameter_set(opt / "optimum_hybrid.ssv")
    assert tuned.values("pam_valve") == read_parameter_set(patient).values("pam_valve")
    fmus = tmp_path / "fmus"
    rc, out, err = run(capsys, "build", "--controller", "hybrid", "--params",
                       opt / "optimum_hybrid.ssv", "--out", fmus, "--no-progress")
    assert rc == 0, err
    fmu = fmus / "controller_hybrid_optimum_hybrid.fmu"
    assert f"built {fmu}" in out
    report = validate(fmu)
    assert report.ok and report.role == "controller", [str(p) for p in report.problems]
    starts = _starts(fmu)
    for name, value in tuned.values("controller").items():
        assert starts[name] == value, name
