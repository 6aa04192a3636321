"""``dropfoot.clinic`` and ``dropfoot.identify`` (the Python API of issue 12), the closed-loop
check of an identified set, and the CI options of ``dropfoot identify``."""
from __future__ import annotations

import json
import math

import pytest

import dropfoot
from dropfoot.cli.app import main
from dropfoot.system.parameter_files import read_parameter_set

SMALL = ["pam_volume", "valve_flow"]  # the fast tests: linear models


def test_the_api_has_identify_and_clinic_documented():
    assert {"identify", "clinic"} <= set(dropfoot.__all__)
    for function in (dropfoot.identify, dropfoot.clinic):
        assert "Parameters\n    ----------" in function.__doc__
        assert "Returns\n    -------" in function.__doc__


def test_clinic_then_identify_from_python(tmp_path):
    visit = dropfoot.clinic(3, tmp_path / "clinic", tests=SMALL)
    assert set(visit.records) == set(SMALL) and visit.truth.name == "patient-3"
    assert (tmp_path / "clinic" / "truth.ssv").is_file()
    found = dropfoot.identify(tmp_path / "clinic", tmp_path / "p.ssv")
    assert math.isfinite(found.J_check)
    loaded = read_parameter_set(tmp_path / "p.ssv")
    assert "bootstrap CI" in loaded.entry("pam_valve", "m1").provenance
    truth = visit.truth.entry("pam_valve", "v1").value
    low, high = found.identification.results["pam_volume"].fit.interval("pam_valve.v1")
    assert found.parameters.set_index("parameter").loc["pam_valve.v1", "ci_low"] == low
    assert low < loaded.entry("pam_valve", "v1").value < high
    assert truth == pytest.approx(loaded.entry("pam_valve", "v1").value, rel=0.05)
    record = json.loads((tmp_path / "p_report" / "identification.json").read_text())
    assert record["J_check"] == found.J_check
    # 2 trials each: blocks of residuals, not trials, are resampled (stated in the report)
    assert all(how.startswith("bootstrap of residuals in")
               for how in record["ci_by_test"].values())


def test_a_set_that_does_not_walk_is_refused_and_nothing_is_written(tmp_path, capsys,
                                                                    monkeypatch):
    from dropfoot.sim import evaluation

    dropfoot.clinic(3, tmp_path / "clinic", tests=["pam_volume"])

    class Diverged:
        J = math.nan

    monkeypatch.setattr(evaluation, "evaluate", lambda *a, **k: Diverged())
    out = tmp_path / "p.ssv"
    rc = main(["identify", str(tmp_path / "clinic"), "--out", str(out), "--no-progress",
               "--ci", "jacobian"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "closed loop" in err and "J = nan" in err
    assert not out.exists() and not (tmp_path / "p_report").exists()


def test_bad_ci_options_are_one_line(tmp_path, capsys):
    dropfoot.clinic(3, tmp_path / "clinic", tests=["pam_volume"])
    argv = ["identify", str(tmp_path / "clinic"), "--out", str(tmp_path / "p.ssv")]
    with pytest.raises(SystemExit) as exit_info:  # argparse's choices
        main(argv + ["--ci", "exact"])
    assert exit_info.value.code == 2
    assert "bootstrap" in capsys.readouterr().err.strip().splitlines()[-1]
    assert main(argv + ["--bootstrap-samples", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--bootstrap-samples" in err[0] and "20 <=" in err[0], err
    assert not (tmp_path / "p.ssv").exists()
