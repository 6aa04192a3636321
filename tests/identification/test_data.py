"""The test-data formats: strict readers whose every error names file, line and column."""
from __future__ import annotations

import pytest

from dropfoot.cli.app import main
from dropfoot.identification.data import FORMATS, DataError, read_protocol, read_test

GOOD = "# patient: P1\n# note: anything\ntrial,time,pulse_width,torque,extra\n" + "".join(
    f"{1 + k // 30},{(k % 30) * 0.01:.2f},{3.0 * (k % 30)},{0.1 * (k % 30)},x\n"
    for k in range(60))


def _write(tmp_path, name, text):
    path = tmp_path / f"{name}.csv"
    path.write_text(text)
    return path


def test_a_good_file_is_read_with_metadata_trials_and_extra_columns_ignored(tmp_path):
    data = read_test(_write(tmp_path, "irc", GOOD))
    assert data.metadata == {"patient": "P1", "note": "anything"}
    assert data.n_trials == 2 and len(data) == 60
    assert set(data.values) == {"time", "pulse_width", "torque"}
    assert data.trial_slices() == [slice(0, 30), slice(30, 60)]


def _bad(tmp_path, text, name="irc"):
    with pytest.raises(DataError) as info:
        read_test(_write(tmp_path, name, text))
    return str(info.value)


@pytest.mark.parametrize("edit, expected", [
    (lambda s: s.replace("pulse_width,", "pw,"), ["missing column 'pulse_width'", "line 3"]),
    (lambda s: s.replace("\n1,0.05,15.0,", "\n1,0.05,nan,", 1),
     ["line 9", "column 'pulse_width'", "not a finite number"]),
    (lambda s: s.replace("\n1,0.05,15.0,", "\n1,0.05,abc,", 1),
     ["line 9", "'abc' is not a number"]),
    (lambda s: s.replace("\n1,0.05,", "\n1,0.03,", 1),
     ["line 9", "column 'time'", "not after"]),
    (lambda s: s.replace("\n1,0.05,15.0,", "\n1,0.05,1500.0,", 1),
     ["line 9", "column 'pulse_width'", "us"]),
    (lambda s: s.replace("\n1,0.05,15.0,0.5,", "\n1,0.05,15.0,900,", 1),
     ["line 9", "column 'torque'", "N.mm"]),
    (lambda s: "\n".join(s.splitlines()[:12]) + "\n", ["9 samples", "at least 50"]),
    (lambda s: s + "1,9.0,0,0,x\n", ["line 64", "trial '1' continues"]),
])
def test_bad_data_is_one_clear_error(tmp_path, edit, expected):
    message = _bad(tmp_path, edit(GOOD))
    assert "irc.csv" in message
    for text in expected:
        assert text in message, message


def test_degrees_for_radians_and_kpa_for_pa_are_detected_by_range(tmp_path):
    rows = "".join(f"{k * 0.01:.2f},{-20 + k * 0.1:.2f},1.0\n" for k in range(60))
    message = _bad(tmp_path, "time,theta,torque\n" + rows, "passive")
    assert "line 2" in message and "column 'theta'" in message and "degrees" in message
    rows = "".join(f"{k * 0.01:.2f},{k * 10.0},-0.2,1.0\n" for k in range(60))
    message = _bad(tmp_path, "time,pressure,theta,torque\n" + rows, "pam_joint")
    assert "column 'pressure'" in message and "kPa" in message


def test_protocol_reads_a_folder_and_refuses_unknown_or_missing_tests(tmp_path):
    _write(tmp_path, "irc", GOOD)
    assert list(read_protocol(tmp_path)) == ["irc"]
    with pytest.raises(DataError, match="no fatigue.csv"):
        read_protocol(tmp_path, ["fatigue"])
    with pytest.raises(DataError, match="no test format 'ramp'"):
        read_protocol([_write(tmp_path, "ramp", GOOD)])
    assert all(f.score in f.names for f in FORMATS.values())


def test_cli_bad_data_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    _write(tmp_path, "irc", GOOD.replace("\n1,0.05,15.0,", "\n1,0.05,nan,", 1))
    out = tmp_path / "out" / "p.ssv"
    assert main(["identify", str(tmp_path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "irc.csv" in err[0] and "line 9" in err[0]
    assert not out.exists() and not (tmp_path / "out" / "p_report").exists()
