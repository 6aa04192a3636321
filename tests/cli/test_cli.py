"""The ``dropfoot`` command line: exit codes, messages for user mistakes, generated output.

Most tests call :func:`dropfoot.cli.app.main` in-process (fast, output through capsys); a few run
the installed console script as a subprocess, which is what users get (real exit codes, and a
real traceback on stderr if an exception escapes).
"""
from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description

from dropfoot.cli.app import build_parser, main
from dropfoot.model.parameters import ALL_TABLES, PAM_VALVE
from dropfoot.model.statics import minimal_pam_radius
from dropfoot.model.subsystems import SUBSYSTEMS

SCRIPT = Path(sys.executable).parent / "dropfoot"
R0 = next(p for p in PAM_VALVE if p.name == "r0")


def run(capsys, *argv: str):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def run_script(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(SCRIPT), *argv], capture_output=True, text=True, timeout=120)


def assert_clean_error(rc: int, err: str, *needles: str) -> None:
    """A user mistake: non-zero exit that is not the 'does not satisfy' code 1, one line on
    stderr naming what is wrong, no traceback."""
    assert rc not in (0, 1), rc
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


# ----------------------------------------------------------------------------------- size-pam
def test_size_pam_default_radius_satisfies(capsys):
    rc, out, err = run(capsys, "size-pam")
    assert rc == 0
    assert "satisfies" in out and "does NOT satisfy" not in out
    assert f"{R0.default * 1e3:.2f} mm" in out
    assert err == ""


def test_size_pam_reports_the_minimal_radius(capsys):
    rc, out, _ = run(capsys, "size-pam")
    match = re.search(r"smallest radius that satisfies it: ([0-9.]+) mm", out)
    assert match, out
    assert float(match.group(1)) == pytest.approx(minimal_pam_radius() * 1e3, abs=0.006)


def test_size_pam_undersized_radius_exits_1(capsys):
    rc, out, err = run(capsys, "size-pam", "--r0-mm", "2")
    assert rc == 1
    assert "does NOT satisfy" in out
    assert "Traceback" not in err


def test_size_pam_override_through_pam_option(capsys):
    rc, out, _ = run(capsys, "size-pam", "--pam", "r0=0.002")
    assert rc == 1 and "2.00 mm does NOT satisfy" in out


def test_size_pam_heavier_foot_still_reports(capsys):
    rc, out, _ = run(capsys, "size-pam", "--ankle", "foot_mass=2.0")
    assert rc in (0, 1) and "theta_eq(0)" in out


def test_size_pam_out_of_range_value_names_parameter_and_range(capsys):
    rc, out, err = run(capsys, "size-pam", "--pam", "r0=-1")
    assert_clean_error(rc, err, "'r0'", R0.allowed())


@pytest.mark.parametrize("mm", ["-1", "0", "100", "nan"])
def test_size_pam_out_of_range_r0_mm(capsys, mm):
    """--r0-mm is checked as every numeric option is, against the table's r0 range in mm."""
    rc, out, err = run(capsys, "size-pam", "--r0-mm", mm)
    allowed = "finite" if mm == "nan" else (f"{R0.lower * 1e3:g} < r0_mm <= "
                                            f"{R0.upper * 1e3:g}")
    assert_clean_error(rc, err, "--r0-mm", allowed)


def test_size_pam_unknown_parameter_is_named(capsys):
    rc, out, err = run(capsys, "size-pam", "--pam", "nope=1")
    assert_clean_error(rc, err, "nope", "unknown")


def test_size_pam_unknown_ankle_parameter_is_named(capsys):
    rc, out, err = run(capsys, "size-pam", "--ankle", "r0=0.004")
    assert_clean_error(rc, err, "'r0'", "unknown")


def test_size_pam_assignment_without_equals_gives_clear_message(capsys):
    rc, out, err = run(capsys, "size-pam", "--pam", "r0")
    # The message must name the option the user actually typed and the expected form.
    assert_clean_error(rc, err, "r0", "NAME=VALUE", "--pam")


def test_size_pam_assignment_with_non_number_gives_clear_message(capsys):
    rc, out, err = run(capsys, "size-pam", "--ankle", "foot_mass=heavy")
    assert_clean_error(rc, err, "foot_mass", "heavy", "--ankle")


def test_size_pam_allowed_but_extreme_ankle_value_fails_without_traceback():
    """foot_mass has no upper bound in the table; a value for which no equilibrium exists in the
    anatomical range must still end with a message, not a traceback (cli.py's promise)."""
    proc = run_script("size-pam", "--ankle", "foot_mass=1e5")
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode != 0
    assert "foot_mass" in proc.stderr or "equilibrium" in proc.stderr


# ------------------------------------------------------------------------------ subprocess
@pytest.mark.parametrize("argv, code", [
    (["size-pam"], 0),
    (["size-pam", "--r0-mm", "2"], 1),
    (["size-pam", "--pam", "r0=-1"], None),
    (["build", "--out", "/proc/forbidden"], None),
    (["--version"], 0),
])
def test_console_script_exit_codes(argv, code):
    proc = run_script(*argv)
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    if code is None:  # a user mistake
        assert proc.returncode not in (0, 1)
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    else:
        assert proc.returncode == code, proc.stderr
    if argv == ["size-pam", "--pam", "r0=-1"]:
        assert "'r0'" in proc.stderr and R0.allowed() in proc.stderr


# ------------------------------------------------------------------------------------ params
def _sections(markdown: str) -> dict[str, list[list[str]]]:
    """``{table name: [row cells]}`` of every ``## `name``` section's table body."""
    sections: dict[str, list[list[str]]] = {}
    current = None
    for line in markdown.splitlines():
        head = re.match(r"^## `(\w+)`", line)
        if head:
            current = sections.setdefault(head.group(1), [])
        elif current is not None and line.startswith("| `"):
            current.append([c.strip() for c in line.strip().strip("|").split("|")])
    return sections


def test_params_lists_every_parameter_with_its_source(capsys):
    rc, out, err = run(capsys, "params")
    assert rc == 0 and err == ""
    sections = _sections(out)
    assert set(sections) == set(ALL_TABLES)
    for table_name, table in ALL_TABLES.items():
        rows = {cells[0].strip("`"): cells for cells in sections[table_name]}
        assert set(rows) == {p.name for p in table}, table_name
        for p in table:
            cells = rows[p.name]
            tuned_column = any(q.tunable for q in table)  # "tuned over" in controller tables
            assert len(cells) == 6 + tuned_column, (table_name, p.name, cells)  # no stray '|'
            assert cells[2] == p.unit
            assert cells[3] == p.allowed()
            assert cells[-1] == p.source, (table_name, p.name)
            assert float(cells[1]) == pytest.approx(p.default, rel=1e-5)


@pytest.mark.parametrize("name", list(ALL_TABLES))
def test_params_of_one_subsystem(capsys, name):
    rc, out, _ = run(capsys, "params", name)
    assert rc == 0
    sections = _sections(out)
    assert list(sections) == [name]
    assert {c[0].strip("`") for c in sections[name]} == {p.name for p in ALL_TABLES[name]}


def test_params_unknown_subsystem_is_rejected(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["params", "gearbox"])
    assert exc.value.code != 0
    assert "gearbox" in capsys.readouterr().err


# ------------------------------------------------------------------------------------- build
def test_build_writes_the_three_fmus(capsys, tmp_path):
    out_dir = tmp_path / "new" / "fmus"  # does not exist yet
    rc, out, err = run(capsys, "build", "--out", str(out_dir))
    assert rc == 0, err
    for name in ("muscle", "pam_valve", "ankle"):
        fmu = out_dir / f"{name}.fmu"
        assert fmu.is_file(), name
        assert str(fmu) in out
        with zipfile.ZipFile(fmu) as zf:
            assert "modelDescription.xml" in zf.namelist()
        # The file holds that subsystem: its inputs and outputs are the FMU's.
        md = read_model_description(str(fmu))
        causality = {v.name: v.causality for v in md.modelVariables}
        sub = SUBSYSTEMS[name]
        for s in sub.inputs:
            assert causality.get(s.name) == "input", (name, s.name)
        for s in sub.outputs:
            assert causality.get(s.name) == "output", (name, s.name)


def test_build_into_forbidden_folder_fails_cleanly(capsys):
    rc, out, err = run(capsys, "build", "--out", "/proc/forbidden")
    assert_clean_error(rc, err, "/proc/forbidden")


def test_build_onto_a_file_fails_cleanly(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    rc, out, err = run(capsys, "build", "--out", str(blocker))
    assert_clean_error(rc, err, str(blocker))


# -------------------------------------------------------------------------------------- help
def _subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return sorted(action.choices)


def test_expected_subcommands_exist():
    assert {"build", "params", "size-pam"} <= set(_subcommands())


@pytest.mark.parametrize("command", [None] + _subcommands())
def test_help_of_every_subcommand(capsys, command):
    argv = ["--help"] if command is None else [command, "--help"]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code in (0, None)
    out = capsys.readouterr().out
    assert out.startswith("usage: dropfoot")
    if command is not None:
        assert f"dropfoot {command}" in out


def test_missing_subcommand_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main([])
    assert exc.value.code not in (0, None)
    assert "usage" in capsys.readouterr().err
