"""Numeric options: one declaration (dropfoot.cli.options.add_number), a range per option, and
one line naming the option and the range for every value outside it, before anything runs."""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from dropfoot.cli.app import build_parser, main
from dropfoot.cli.options import Bounds, component_assignments
from dropfoot.errors import UserError

SCRIPT = Path(sys.executable).parent / "dropfoot"


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def _one_error_line(rc: int, err: str, *needles: str) -> str:
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# ------------------------------------------------------------------------------------ Bounds
def test_out_of_range_message_names_option_value_and_range():
    with pytest.raises(UserError) as info:
        Bounds(1, 100_000, integer=True).parse("--cycles", "cycles", "0")
    assert str(info.value) == "--cycles: 0 is out of range: allowed 1 <= cycles <= 100000"


@pytest.mark.parametrize("text, needle", [
    ("0", "allowed 0 < step <= 0.1"), ("-1e-3", "out of range"), ("0.2", "out of range"),
    ("nan", "not a finite number"), ("inf", "not a finite number"),
    ("-inf", "not a finite number"), ("fast", "'fast' is not a number"),
])
def test_float_bounds_refuse_non_finite_and_out_of_range(text, needle):
    with pytest.raises(UserError, match=needle):
        Bounds(0.0, 0.1, open_lower=True).parse("--step", "step", text)


def test_bounds_accept_their_ends_and_defaults():
    assert Bounds(1, 10, integer=True).parse("--n", "n", "10") == 10
    assert Bounds(1, 10, integer=True).parse("--n", "n", 1) == 1
    assert Bounds(0.0, 1.0).parse("--x", "x", " 0 ") == 0.0
    with pytest.raises(UserError, match="'2.5' is not a whole number"):
        Bounds(1, 10, integer=True).parse("--n", "n", "2.5")


# ------------------------------------------------------------------ every option, every command
def test_every_numeric_option_is_declared_with_a_range():
    """No option of any command parses numbers by itself (type=int/float): each goes through
    add_number, so each has a range, stated in its help."""
    for command, parser in _subparsers().items():
        numbers = parser.get_default("_numbers") or {}
        for action in parser._actions:
            assert action.type not in (int, float), (command, action.option_strings)
            if action.dest in numbers:
                assert "allowed:" in action.help, (command, action.dest)


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--cycles", "0"], "--cycles: 0 is out of range: allowed 1 <= cycles <= "),
    (["simulate", "--cycles", "1e9"], "--cycles: '1e9' is not a whole number"),
    (["simulate", "--base-step", "0"], "--base-step: 0 is out of range"),
    (["simulate", "--base-step", "inf"], "--base-step: 'inf' is not a finite number"),
    (["simulate", "--cycles", "10000", "--base-step", "1e-5"], "macro steps"),
    (["optimize", "--controller", "fes", "--popsize", "0"], "--popsize"),
    (["optimize", "--controller", "fes", "--maxiter", "100000"], "--maxiter"),
    (["optimize", "--controller", "fes", "--seed", "-1"], "--seed"),
    (["optimize", "--controller", "fes", "--cycles", "1001"], "--cycles"),
    (["optimize", "--controller", "fes", "--workers", "0"], "--workers"),
    (["sweep", "--table", "4", "--workers", "257"], "--workers"),
    (["sweep", "--table", "4", "--cycles", "nan"], "--cycles"),
    (["sweep", "--table", "4", "--x", "kp=" + ",".join(["1"] * 101)], "at most 100"),
    (["study", "--cycles", "20000"], "--cycles"),
    (["study", "--optimize-cycles", "0"], "--optimize-cycles"),
    (["study", "--popsize", "51"], "--popsize"),
    (["study", "--seed", str(2**32)], "--seed"),
    (["experiment", "--probe-s", "-1"], "--probe-s: -1 is out of range: allowed 0 < probe_s"),
    (["experiment", "--probe-us", "301"], "--probe-us"),
    (["experiment", "--cycles", "0"], "--cycles"),
    (["experiment", "--base-step", "1"], "--base-step"),
    (["experiment", "--workers", "0"], "--workers"),
    (["cohort", "--n", "0"], "--n"),
    (["cohort", "--n", "1000001"], "--n"),
    (["cohort", "--cycles", "-3"], "--cycles"),
    (["cohort", "--seed", "x"], "--seed"),
    (["export-ssp", "--cycles", "0"], "--cycles"),
    (["export-ssp", "--base-step", "0.5"], "--base-step"),
    (["run-ssp", "missing.ssp", "--stop-time", "inf"], "--stop-time: 'inf' is not a finite"),
    (["run-ssp", "missing.ssp", "--stop-time", "0"], "--stop-time"),
    (["run-ssp", "missing.ssp", "--base-step", "100"], "--base-step"),
    (["size-pam", "--r0-mm", "nan"], "--r0-mm"),
])
def test_out_of_range_values_are_refused_in_one_line_before_anything_runs(
        argv, needle, tmp_path, capsys):
    out = tmp_path / ("out.ssp" if argv[0] == "export-ssp" else "out")
    extra = [] if argv[0] == "size-pam" else ["--out", str(out)]
    rc = main([*argv, *extra])
    _one_error_line(rc, capsys.readouterr().err, f"dropfoot {argv[0]}: error: ", needle)
    assert list(tmp_path.iterdir()) == []  # nothing created, not even a lock


@pytest.mark.parametrize("argv, needle", [
    (["sweep", "--table", "6"], "invalid choice"),
    (["simulate"], "--out"),
    (["simulate", "--out", "x", "--bogus"], "--bogus"),
    (["optimize", "--controller", "none", "--out", "x"], "invalid choice"),
])
def test_argparse_errors_are_one_line(argv, needle, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    _one_error_line(2, capsys.readouterr().err, needle, "--help")


def test_run_ssp_on_a_missing_file_says_so(tmp_path, capsys):
    missing = tmp_path / "nope.ssp"
    rc = main(["run-ssp", str(missing), "--out", str(tmp_path / "out")])
    line = _one_error_line(rc, capsys.readouterr().err, f"no such file: {missing}")
    assert "wiring" not in line


def test_run_ssp_checks_the_run_length(tmp_path):
    """Both given: the number of recorded rows is bounded."""
    args = build_parser().parse_args(["run-ssp", __file__, "--out", str(tmp_path / "o"),
                                      "--stop-time", "80000", "--base-step", "1e-6"])
    with pytest.raises(UserError, match="macro steps"):
        args.func(args)


@pytest.mark.parametrize("argv, needle", [
    (["run-ssp", "x.ssp", "--stop-time", "inf"], "--stop-time: 'inf' is not a finite number"),
    (["simulate", "--cycles", "0"], "--cycles: 0 is out of range"),
])
def test_console_script_refuses_bad_values_without_traceback(argv, needle, tmp_path):
    proc = subprocess.run([str(SCRIPT), *argv, "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    _one_error_line(proc.returncode, proc.stderr, needle)


# ---------------------------------------------------------------------- NAME=VALUE settings
def test_component_assignments_use_the_scenario_parser():
    assert component_assignments(["r0=0.005", " d0 = 1 "], "--pam", "pam_valve") == {
        "r0": 0.005, "d0": 1.0}
    with pytest.raises(UserError, match=r"^--pam expects NAME=VALUE, got 'r0'$"):
        component_assignments(["r0"], "--pam", "pam_valve")
    with pytest.raises(UserError, match=r"^--ankle foot_mass: 'heavy' is not a number$"):
        component_assignments(["foot_mass=heavy"], "--ankle", "ankle")
    with pytest.raises(UserError, match="not a finite number"):
        component_assignments(["kp=inf"], "--fixed", "controller")
