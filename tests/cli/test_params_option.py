"""``--params NAME|FILE.ssv`` on every command that simulates, ``--gains`` for controller gains,
and the parameter set recorded in every output (summary.json, the .ssd, study.json,
cohort.json, tableN.json, optimum_<controller>.ssv)."""
from __future__ import annotations

import hashlib
import json
import zipfile
from dataclasses import replace
from pathlib import Path

import pandas as pd
import pytest
from lxml import etree

import dropfoot
from cosim.ssp import read_ssd
from cosim.ssv import SSC_NS
from dropfoot.cli.app import build_parser, main
from dropfoot.model.parameter_sets import physiological
from dropfoot.studies.gains import read_gains
from dropfoot.system.parameter_files import (
    PARAMETER_SET,
    read_parameter_set,
    write_paper_fit_placeholder,
    write_parameter_set,
)
from dropfoot.system.scenario import Scenario

SIMULATING = ["simulate", "optimize", "sweep", "study", "experiment", "cohort", "export-ssp",
              "size-pam"]
WITH_GAINS = ["study", "experiment", "cohort"]


def run(capsys, *argv: str):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(rc: int, err: str, *needles: str) -> str:
    assert rc == 2 and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture
def patient(tmp_path) -> Path:
    """A set that differs from physiological in three values (stated as such)."""
    base = physiological()
    changed = [replace(base.entry(c, n), value=v, provenance="test patient")
               for c, n, v in (("muscle", "tau_fat", 20.0), ("ankle", "damping", 0.9),
                               ("pam_valve", "r0", 0.005))]
    return write_parameter_set(base.with_entries(changed, name="patient"),
                               tmp_path / "patient.ssv")


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _subparser(command: str):
    action = next(a for a in build_parser()._actions
                  if a.__class__.__name__ == "_SubParsersAction")
    return action.choices[command]


# ------------------------------------------------------------------------------- the options
@pytest.mark.parametrize("command", SIMULATING)
def test_every_command_that_simulates_takes_params(command):
    params = next(a for a in _subparser(command)._actions if "--params" in a.option_strings)
    assert params.default == "physiological" and "FILE.ssv" in params.metavar


@pytest.mark.parametrize("command", WITH_GAINS)
def test_study_experiment_and_cohort_take_gains_under_one_name(command):
    gains = next(a for a in _subparser(command)._actions if "--gains" in a.option_strings)
    assert "optimum_<controller>.csv" in gains.help and ".ssv" in gains.help


@pytest.mark.parametrize("command", WITH_GAINS)
def test_the_old_params_csv_points_to_gains(capsys, tmp_path, command):
    rc, _, err = run(capsys, command, "--out", tmp_path / "o", "--params",
                     tmp_path / "optimum_fes.csv")
    one_line_error(rc, err, "--params", "optimum_fes.csv", "--gains")
    assert not (tmp_path / "o").exists()


def test_a_bad_set_file_is_one_line_naming_file_parameter_and_range(capsys, tmp_path):
    text = write_parameter_set(physiological(), tmp_path / "base.ssv").read_text()
    bad = tmp_path / "bad.ssv"
    bad.write_text(text.replace('<ssv:Real value="30.0" unit="s"/>',
                                '<ssv:Real value="-3.0" unit="s"/>', 1))
    rc, _, err = run(capsys, "simulate", "--cycles", "1", "--out", tmp_path / "o",
                     "--params", bad)
    one_line_error(rc, err, str(bad), "tau_fat", "allowed 0 < tau_fat [s]")


def test_a_placeholder_set_is_refused_with_one_line(capsys, tmp_path):
    placeholder = write_paper_fit_placeholder(tmp_path / "placeholder.ssv")
    rc, _, err = run(capsys, "sweep", "--table", "5", "--out", tmp_path / "o",
                     "--params", placeholder)
    one_line_error(rc, err, "placeholder.ssv", "not calibrated")
    assert not (tmp_path / "o").exists()


def test_size_pam_checks_the_sets_pam(capsys, patient):
    rc, out, _ = run(capsys, "size-pam", "--params", patient)
    assert rc in (0, 1) and "r0 = 5.00 mm" in out
    rc, out, _ = run(capsys, "size-pam", "--params", patient, "--pam", "r0=0.004")
    assert "r0 = 4.00 mm" in out  # --pam overrides the set


# ------------------------------------------------------------------- a set reaches the engines
def test_a_set_scores_as_its_values_given_as_overrides(patient):
    """The set is nothing but values: J on it equals J with the same values as overrides, and
    differs from physiological's."""
    on_set = dropfoot.evaluate(Scenario("fes", cycles=1), engine="compiled", params=patient)
    as_overrides = dropfoot.evaluate(
        Scenario("fes", {"muscle": {"tau_fat": 20.0}, "ankle": {"damping": 0.9},
                         "pam_valve": {"r0": 0.005}}, cycles=1), engine="compiled")
    plain = dropfoot.evaluate(Scenario("fes", cycles=1), engine="compiled")
    assert on_set.J == as_overrides.J and on_set.J != plain.J


# --------------------------------------------------------------------- provenance in outputs
def test_simulate_records_the_set_and_set_beats_it(capsys, tmp_path, fmu_dir, patient):
    out = tmp_path / "run"
    rc, stdout, err = run(capsys, "simulate", "--controller", "fes", "--cycles", "1", "--out", out,
                          "--params", patient, "--set", "muscle.tau_fat=25", "--fmu-dir",
                          fmu_dir, "--no-progress")
    assert rc == 0, err
    settings = json.loads((out / "summary.json").read_text())["settings"]
    assert settings["parameter_set"]["name"] == "patient"
    assert settings["parameter_set"]["path"] == str(patient)
    assert settings["parameter_set"]["sha256"] == _sha(patient)
    assert settings["parameters"]["muscle"] == {"tau_fat": 25.0}  # --set beats --params
    assert settings["parameters"]["ankle"] == {"damping": 0.9}
    assert str(patient) in stdout
    system = read_ssd(out / "SystemStructure.ssd")
    notes = [n for n in system.annotations if n.type == PARAMETER_SET]
    assert json.loads(notes[0].text)["sha256"] == _sha(patient)
    assert system.components["muscle"].parameters["tau_fat"] == 25.0


def test_export_ssp_binds_the_set_and_annotates_it(capsys, tmp_path, fmu_dir, patient):
    archive = tmp_path / "system.ssp"
    rc, _, err = run(capsys, "export-ssp", "--controller", "fes", "--cycles", "1", "--out",
                     archive, "--params", patient, "--fmu-dir", fmu_dir)
    assert rc == 0, err
    with zipfile.ZipFile(archive) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription", "ssc": SSC_NS,
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}
    damping = root.find(".//ssd:Component[@name='ankle']//ssv:Parameter[@name='damping']/"
                        "ssv:Real", ns)
    assert float(damping.get("value")) == 0.9
    note = root.find(f"ssd:System/ssd:Annotations/ssc:Annotation[@type='{PARAMETER_SET}']", ns)
    assert json.loads("".join(note.itertext()))["sha256"] == _sha(patient)


def test_sweep_and_cohort_record_the_set(capsys, tmp_path, patient):
    sweep = tmp_path / "sweep"
    rc, _, err = run(capsys, "sweep", "--table", "5", "--x", "t_pc=0.1", "--y", "t_pr=0.5",
                     "--cycles", "1", "--workers", "1", "--no-progress", "--out", sweep,
                     "--params", patient)
    assert rc == 0, err
    assert json.loads((sweep / "table5.json").read_text())["parameter_set"]["sha256"] == \
        _sha(patient)
    cohort = tmp_path / "cohort"
    rc, _, err = run(capsys, "cohort", "--n", "1", "--cycles", "1", "--controllers", "fes",
                     "--workers", "1", "--no-progress", "--out", cohort, "--params", patient)
    assert rc == 0, err
    record = json.loads((cohort / "cohort.json").read_text())
    assert record["parameter_set"]["path"] == str(patient) and "commit" in record
    patients = pd.read_csv(cohort / "cohort.csv")
    assert len(patients) == 1


def test_optimize_writes_a_tuned_set_that_other_commands_take(capsys, tmp_path, fmu_dir,
                                                              patient):
    """optimum_pam.ssv: the tuned valve times (as in the CSV) with their provenance, on the set
    it was tuned on; simulate runs it (its controller by default), study takes it as --gains
    and records --params in study.json."""
    opt = tmp_path / "opt"
    rc, _, err = run(capsys, "optimize", "--controller", "pam", "--cycles", "1", "--popsize",
                     "1", "--maxiter", "1", "--no-confirm", "--workers", "1", "--no-progress",
                     "--out", opt, "--params", patient)
    assert rc == 0, err
    row = pd.read_csv(opt / "optimum_pam.csv").iloc[0]
    tuned = read_parameter_set(opt / "optimum_pam.ssv")
    assert tuned.controller == "pam" and tuned.name == "optimum_pam"
    for name in ("t_pc", "t_pr"):
        assert tuned.entry("controller", name).value == pytest.approx(row[name], rel=1e-12)
        assert tuned.entry("controller", name).provenance.startswith("dropfoot optimize")
    assert tuned.entry("muscle", "tau_fat").value == 20.0  # the set it was tuned on
    assert str(patient) in tuned.description and _sha(patient) in tuned.description
    gains = read_gains([opt / "optimum_pam.ssv"], ["fes", "pam"])
    assert set(gains) == {"pam"} and gains["pam"].parameters["t_pc"] == tuned.entry(
        "controller", "t_pc").value

    run_dir = tmp_path / "run"
    rc, _, err = run(capsys, "simulate", "--cycles", "1", "--out", run_dir, "--params",
                     opt / "optimum_pam.ssv", "--fmu-dir", fmu_dir, "--no-progress")
    assert rc == 0, err
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["controller"] == "pam"
    assert summary["settings"]["parameters"]["controller"]["t_pr"] == tuned.entry(
        "controller", "t_pr").value

    study = tmp_path / "study"
    rc, _, err = run(capsys, "study", "--cycles", "1", "--no-optimize", "--workers", "1",
                     "--no-progress", "--out", study, "--params", patient, "--gains",
                     opt / "optimum_pam.ssv", "--fmu-dir", fmu_dir)
    assert rc == 0, err
    table = pd.read_csv(study / "study.csv").set_index("controller")
    assert table.loc["pam", "parameter_source"] == f"file {opt / 'optimum_pam.ssv'}"
    assert table.loc["fes", "parameter_source"] == "paper Table 3"
    record = json.loads((study / "study.json").read_text())
    assert record["parameter_set"]["sha256"] == _sha(patient)
