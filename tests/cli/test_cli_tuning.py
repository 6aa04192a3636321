"""dropfoot sweep / optimize: outputs and clean failures (the heavy lifting is tested in
tests/studies/test_tuning.py)."""
from __future__ import annotations

import pandas as pd
import pytest

from dropfoot.cli.app import main


def test_sweep_writes_csv_grid_and_heat_map(tmp_path, capsys):
    """A 2 x 2 Table-5 grid with one N/A cell: long CSV, grid CSV and PNG, printed grid."""
    rc = main(["sweep", "--table", "5", "--x", "t_pc=0.3,0.7", "--y", "t_pr=0.5,0.9",
               "--cycles", "1", "--workers", "1", "--out", str(tmp_path), "--no-progress"])
    assert rc == 0
    long = pd.read_csv(tmp_path / "table5.csv")
    assert len(long) == 4 and long["J"].isna().sum() == 1  # t_pc 0.7 > t_pr 0.5
    grid = pd.read_csv(tmp_path / "table5_J.csv", index_col=0)
    assert grid.shape == (2, 2)
    assert (tmp_path / "table5.png").stat().st_size > 0
    assert "t_pr" in capsys.readouterr().out


@pytest.mark.parametrize("argv,needle", [
    (["--x", "kp"], "NAME=v1,v2"),
    (["--x", "kp=1,abc"], "not a comma-separated list"),
    (["--x", "nope=1,2"], "unknown parameter 'nope'"),
    (["--x", "kp=-5,10"], "'kp' = -5.0 is out of range"),
    (["--cycles", "0"], "--cycles"),
    (["--workers", "0"], "--workers"),
    (["--scheduler", "tcp://127.0.0.1:9"], "127.0.0.1:9"),
])
def test_sweep_bad_input_fails_cleanly(tmp_path, capsys, argv, needle):
    """Each mistake ends with exit code 2 and one line naming it, no traceback."""
    rc = main(["sweep", "--table", "4", "--out", str(tmp_path), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err


def test_optimize_refuses_a_controller_with_nothing_to_tune(tmp_path, capsys):
    """'none' is not offered (argparse usage error, exit 2)."""
    with pytest.raises(SystemExit) as info:
        main(["optimize", "--controller", "none", "--out", str(tmp_path)])
    assert info.value.code == 2
