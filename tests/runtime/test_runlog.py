"""The run log: round trips of ticks, meta and events, and every committed tick still there
after the writing process is killed with SIGKILL."""
from __future__ import annotations

import math
import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from dropfoot.runtime.runlog import (
    LOG_FILE,
    TICK_COLUMNS,
    RunLog,
    read_events,
    read_meta,
    read_ticks,
)
from dropfoot.runtime.supervisor import State

ROOT = Path(__file__).resolve().parents[2]


def test_ticks_meta_and_events_round_trip(tmp_path):
    with RunLog.create(tmp_path / "run") as log:
        log.write_meta({"fmu_guid": "{1234}", "fmu_sha256": "ab" * 32,
                        "limits": {"current_mA": 20.0, "inflate_slew": None}})
        log.append_tick({"tick": 0, "t": 10.0, "theta": -0.1, "footswitch": True,
                         "state": State.RUN, "reasons": [], "clamps": ["fes_window"],
                         "out_pulse_width": math.nan, "out_valve_inflate": math.inf,
                         "controller_reports": {"fitness_estimate": 0.98}})
        log.append_tick({"tick": 1, "t": 10.025, "state": "SAFE_STOP",
                         "reasons": ["sensors: no data"], "cycle_index": -1})
        log.event("state", {"from": "RUN", "to": "SAFE_STOP"}, t=10.025)
    ticks = read_ticks(tmp_path / "run")
    assert list(ticks.columns) == list(TICK_COLUMNS)
    assert ticks["tick"].tolist() == [0, 1] and ticks["t"].tolist() == [10.0, 10.025]
    assert ticks["state"].tolist() == ["RUN", "SAFE_STOP"]
    assert ticks["clamps"].tolist() == [["fes_window"], []]
    assert ticks["reasons"].tolist() == [[], ["sensors: no data"]]
    assert ticks["controller_reports"].tolist() == [{"fitness_estimate": 0.98}, {}]
    assert ticks["footswitch"].iloc[0] == 1 and math.isnan(ticks["theta"].iloc[1])
    assert math.isnan(ticks["out_pulse_width"].iloc[0])  # SQLite's NULL, read back as NaN
    assert ticks["out_valve_inflate"].iloc[0] == math.inf
    assert ticks.attrs["units"]["cmd_pulse_width"] == "us"
    meta = read_meta(tmp_path / "run" / LOG_FILE)
    assert meta["fmu_guid"] == "{1234}" and meta["limits"]["inflate_slew"] is None
    assert meta["schema"] == 2 and meta["tick_units"]["pressure"] == "Pa"
    events = read_events(tmp_path / "run")
    assert events["kind"].tolist() == ["state"]
    assert events["detail"].iloc[0] == {"from": "RUN", "to": "SAFE_STOP"}


def test_a_log_is_never_overwritten_and_unknown_columns_are_refused(tmp_path):
    log = RunLog.create(tmp_path)
    with pytest.raises(KeyError, match="unknown tick column.*'thetaa'"):
        log.append_tick({"thetaa": 1.0})
    log.close()
    with pytest.raises(FileExistsError, match="run.sqlite exists"):
        RunLog.create(tmp_path)


def test_the_log_is_in_wal_mode_with_normal_sync(tmp_path):
    log = RunLog.create(tmp_path)
    assert log._db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert log._db.execute("PRAGMA synchronous").fetchone()[0] == 1  # NORMAL
    log.close()


WRITER = """
import sys
from dropfoot.runtime.runlog import RunLog
log = RunLog.create(sys.argv[1])
log.write_meta({"fmu_guid": "{writer}"})
log.event("state", {"to": "RUN"}, t=0.0)
k = 0
while True:
    log.append_tick({"tick": k, "t": k * 0.025, "theta": 0.001 * k, "state": "RUN",
                     "clamps": ["pulse_width_slew"] if k % 3 == 0 else []})
    print(k, flush=True)  # after the commit: the parent knows tick k is committed
    k += 1
"""


def test_every_committed_tick_survives_a_kill_9(tmp_path):
    """A child writes ticks as fast as it can and reports each after its commit; the parent
    kills it with SIGKILL once it has read 300 reports, while the child goes on writing. The
    log opens (the WAL is replayed) and holds every reported tick and the ticks committed
    since, in order, each with its values, none torn."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], env=env,
                             stdout=subprocess.PIPE, text=True)
    reported = -1
    try:
        for line in child.stdout:
            reported = int(line)
            if reported >= 300:
                break
        assert (tmp_path / f"{LOG_FILE}-wal").exists()  # the ticks are in the WAL
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
    assert child.returncode == -signal.SIGKILL and reported >= 300
    ticks = read_ticks(tmp_path)
    assert ticks["tick"].tolist() == list(range(len(ticks)))
    assert len(ticks) >= reported + 1
    assert ticks["theta"].tolist() == pytest.approx([0.001 * k for k in range(len(ticks))])
    assert ticks["clamps"].iloc[300] == ["pulse_width_slew"]
    assert read_meta(tmp_path)["fmu_guid"] == "{writer}"
    assert read_events(tmp_path)["kind"].tolist() == ["state"]
    with sqlite3.connect(tmp_path / LOG_FILE) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
