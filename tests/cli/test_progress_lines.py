"""Progress of the commands away from a terminal (a log, a pipe, CI): one line per stage on
stderr, the write phase included, and ``done in ... s``; nothing with --no-progress."""
from __future__ import annotations

import os
import re
import stat

from dropfoot.cli.app import main

DONE = re.compile(r"^done in \d+\.\d s$")
GRID = ["sweep", "--table", "5", "--x", "t_pc=0.3,0.7", "--y", "t_pr=0.5", "--cycles", "1",
        "--workers", "1"]


def _stage_lines(err: str) -> list[str]:
    """stderr without the notice of an FMU rebuild (when the work tree changed)."""
    return [line for line in err.splitlines() if not line.startswith("building the FMUs into ")]


def test_sweep_prints_a_line_per_stage(tmp_path, capsys):
    assert main([*GRID, "--out", str(tmp_path / "out")]) == 0
    lines = _stage_lines(capsys.readouterr().err)  # capsys: not a terminal
    assert lines[:2] == ["table 5: evaluating 2 grid points (2 eval)...", "writing results..."]
    assert DONE.match(lines[2]) and len(lines) == 3, lines


def test_no_progress_means_no_lines(tmp_path, capsys):
    assert main([*GRID, "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert capsys.readouterr().err == ""


def test_simulate_shows_simulating_scoring_writing_and_done(tmp_path, capsys, fmu_dir):
    old = os.umask(0o022)
    try:
        rc = main(["simulate", "--cycles", "1", "--controller", "fes", "--out",
                   str(tmp_path / "run"), "--fmu-dir", str(fmu_dir)])
    finally:
        os.umask(old)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    lines = _stage_lines(captured.err)
    assert lines[:3] == ["simulating 1 gait cycle (1.1 s)...", "scoring...",
                         "writing results..."], lines
    assert DONE.match(lines[3]) and len(lines) == 4, lines
    assert stat.S_IMODE((tmp_path / "run").stat().st_mode) == 0o755  # as mkdir, not 0700
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no staging, no lock left


def test_a_refused_run_prints_only_its_error(tmp_path, capsys, fmu_dir):
    """The simulation stage shows at the first step, after the checks: a refused controller
    is one line, not a stage line and then the error."""
    rc = main(["simulate", "--cycles", "1", "--controller", str(fmu_dir / "muscle.fmu"),
               "--out", str(tmp_path / "run"), "--fmu-dir", str(fmu_dir)])
    lines = _stage_lines(capsys.readouterr().err)
    assert rc == 2 and len(lines) == 1 and "wiring" in lines[0], lines
    assert list(tmp_path.iterdir()) == []
