"""dropfoot calibrate: outputs and clean failures (the fit: tests/studies/test_calibration.py)."""
from __future__ import annotations

import json

import pytest

from dropfoot.cli.app import main
from dropfoot.studies.calibration import READINGS, Reading
from dropfoot.system.parameter_files import load_parameter_set

QUICK = ["--budget", "0", "--j-cycles", "1", "--long-cycles", "11", "--workers", "1",
         "--no-progress"]
"""Screening only (a zero budget), on the shortest runs that define every target."""


@pytest.mark.parametrize("argv,needle", [
    (["--targets", "nope"], "unknown target set 'nope'"),
    (["--budget", "-5"], "--budget"),
    (["--popsize", "0"], "--popsize"),
    (["--params", "missing.ssv"], "no such file"),
])
def test_bad_input_fails_on_one_line_and_writes_nothing(tmp_path, capsys, argv, needle):
    out = tmp_path / "out"
    rc = main(["calibrate", "--out", str(out), *QUICK, *argv])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_unwritable_out_fails_on_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc = main(["calibrate", "--out", str(blocker / "out"), *QUICK])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert blocker.read_text() == "not a folder"


def test_screening_run_writes_a_usable_set_and_reports(tmp_path, capsys):
    """--budget 0: every reading screened, the start point reported, a readable set written."""
    rc = main(["calibrate", "--targets", "paper", "--out", str(tmp_path), *QUICK])
    assert rc == 0
    assert "results in" in capsys.readouterr().out
    record = json.loads((tmp_path / "calibration.json").read_text())
    assert len(record["screening"]) == len(READINGS) and record["stopped_by_budget"]
    fitted = Reading(**record["reading"])
    assert fitted.controller_defaults()  # a set can carry what was fitted
    assert any(not row["fittable"] for row in record["screening"])  # the rest are evidence
    assert {t["name"] for t in record["targets"]} >= {"table3.J", "fig9.fes"}
    assert all(not row["ours_defined"] for row in record["table5_na_cells"])
    params = load_parameter_set(tmp_path / "paper-fit.ssv")
    assert params.name == "paper-fit"
    assert params.entry("muscle", "tau_fat").provenance.startswith("fitted to paper targets")
    assert "Goals of issue 11" in (tmp_path / "calibration.md").read_text()
