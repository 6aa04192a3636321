"""The run log: every tick of a device run in one SQLite file, safe against a crash.

Schema (``run.sqlite`` in the run's folder)

* ``meta(key TEXT PRIMARY KEY, value TEXT)``: JSON values: the controller FMU's GUID and
  sha256, the limits, the versions, the start time, the ports... (:meth:`RunLog.write_meta`);
  the log itself adds ``schema``, ``created``, ``python``, ``sqlite`` and ``tick_units``.
* ``ticks``: one row per control tick, the columns of :data:`TICK_COLUMNS` (timing, sensor
  values and their age, the controller's inputs and raw outputs, the clamped commands, the
  supervisor's state, reasons and clamps, the stimulator's acknowledgement latency).
* ``events(id INTEGER PRIMARY KEY, t REAL, wall REAL, kind TEXT, detail TEXT)``: state changes,
  faults, operator actions; ``detail`` is JSON.

Crash safety
    The database is in WAL mode (``journal_mode=WAL``) and each tick is its own transaction,
    committed before :meth:`RunLog.append_tick` returns. With ``synchronous=NORMAL`` a commit
    appends the transaction to the write-ahead log with ``write()`` and returns without
    ``fsync``: the data is then in the operating system's page cache, which survives the death
    of the process (a ``kill -9``, a segfault, an abort), so every tick committed before a crash
    of the runtime is in the file when it is next opened (SQLite replays the WAL). A power
    loss or a kernel crash can lose the last commits not yet written to the disk (the file
    stays consistent: WAL frames are checksummed). ``synchronous=FULL`` would survive that too,
    at the price of an ``fsync`` per tick (milliseconds on an SD card, in a 25 ms loop).

A NaN cannot be stored in SQLite (it becomes NULL); :func:`read_ticks` gives NaN for NULL in
the numeric columns, so a NaN output reads back as NaN (the ``controller_fault`` column says
why it was there).
"""
from __future__ import annotations

import enum
import json
import platform
import sqlite3
import time
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from dropfoot._version import __version__

__all__ = ["RunLog", "TICK_COLUMNS", "LOG_FILE", "read_ticks", "read_meta", "read_events",
           "SCHEMA_VERSION"]

LOG_FILE = "run.sqlite"
SCHEMA_VERSION = 2
"""2: the ``controller_reports``, ``in_sensor_age`` and ``in_last_send_delay`` columns (1:
without them; read_ticks reads both)."""

TICK_COLUMNS: dict[str, tuple[str, str, str]] = {
    # name: (SQLite type, unit, description)
    "tick": ("INTEGER", "1", "Tick index k (the controller's time is k * sample_period)"),
    "t": ("REAL", "s", "Device time of the tick's start (monotonic; wall time times the clock "
                       "scale)"),
    "lateness": ("REAL", "s", "Start of the tick after its deadline"),
    "missed_ticks": ("INTEGER", "1", "Deadlines skipped before this tick"),
    "sensor_age": ("REAL", "s", "Age of the newest sensor frame at the tick"),
    "shank_pitch": ("REAL", "rad", "Shank IMU pitch"),
    "foot_pitch": ("REAL", "rad", "Foot IMU pitch"),
    "shank_rate": ("REAL", "rad/s", "Shank IMU pitch rate"),
    "foot_rate": ("REAL", "rad/s", "Foot IMU pitch rate"),
    "footswitch": ("INTEGER", "1", "Heel contact (1) or not (0)"),
    "pressure": ("REAL", "Pa", "Measured PAM gauge pressure"),
    "theta": ("REAL", "rad", "Ankle angle from the IMUs"),
    "theta_dot": ("REAL", "rad/s", "Ankle angular velocity"),
    "cycle_time": ("REAL", "s", "Time into the gait cycle (NULL before the first cycle)"),
    "cycle_index": ("INTEGER", "1", "Gait cycle number (-1 before the first)"),
    "in_theta": ("REAL", "rad", "Controller input theta"),
    "in_theta_dot": ("REAL", "rad/s", "Controller input theta_dot"),
    "in_cycle_time": ("REAL", "s", "Controller input cycle_time"),
    "in_pressure": ("REAL", "Pa", "Controller input pressure"),
    "in_sensor_age": ("REAL", "s", "Loop timing for the controller: the angle's age at the "
                                   "tick (device time)"),
    "in_last_send_delay": ("REAL", "s", "Loop timing for the controller: the last tick's "
                                        "pulse written to the stimulator's port (else its "
                                        "commands sent) this long after its start"),
    "out_pulse_width": ("REAL", "us", "Controller output pulse_width, raw"),
    "out_valve_inflate": ("REAL", "1", "Controller output valve_inflate, raw"),
    "out_valve_exhaust": ("REAL", "1", "Controller output valve_exhaust, raw"),
    "out_theta_ref": ("REAL", "rad", "Controller output theta_ref, raw"),
    "controller_call": ("REAL", "s", "Duration of the controller call (wall time)"),
    "controller_fault": ("TEXT", "", "The controller host's fault, if any"),
    "controller_reports": ("TEXT", "", "JSON object: the controller FMU's other Real outputs "
                                       "(an MPC's fitness estimate, solve time...), not sent "
                                       "to any device"),
    "cmd_pulse_width": ("REAL", "us", "Pulse width sent to the stimulator"),
    "cmd_current": ("REAL", "mA", "Current sent to the stimulator"),
    "cmd_inflate": ("REAL", "1", "Inflate valve duty sent to the board"),
    "cmd_exhaust": ("REAL", "1", "Exhaust valve duty sent to the board"),
    "state": ("TEXT", "", "Supervisor state after the tick"),
    "reasons": ("TEXT", "", "JSON list: faults found at the tick"),
    "clamps": ("TEXT", "", "JSON list: rules that changed a command"),
    "stim_ack_latency": ("REAL", "s", "Stimulator round trip of the last acknowledged command "
                                      "(wall time)"),
    "board_errors": ("INTEGER", "1", "CRC/sequence errors of the board link at this tick"),
    "board_flags": ("INTEGER", "1", "The newest sensor frame's flags (bit 0: the board's "
                                    "failsafe, 1: inflate open, 2: exhaust open)"),
    "tick_work": ("REAL", "s", "From the tick's start to its commands sent and its row ready"),
    "trial_test": ("TEXT", "", "A protocol run: the test being played"),
    "trial_index": ("INTEGER", "1", "A protocol run: the trial of that test"),
    "trial_time": ("REAL", "s", "A protocol run: time into the trial"),
}
"""The ``ticks`` table: every key :meth:`RunLog.append_tick` accepts (missing ones are NULL)."""

_JSON_COLUMNS = ("reasons", "clamps", "controller_reports")


def _json(value: Any) -> str:
    return json.dumps(value, default=str, allow_nan=True)


class RunLog:
    """An open run log (see the module docstring). Create with :meth:`create`."""

    def __init__(self, path: Path, connection: sqlite3.Connection) -> None:
        self.path = path
        self._db = connection
        self._insert = (f"INSERT INTO ticks ({', '.join(TICK_COLUMNS)}) VALUES "
                        f"({', '.join('?' for _ in TICK_COLUMNS)})")

    @classmethod
    def create(cls, directory: Path | str) -> "RunLog":
        """Create ``directory/run.sqlite`` (and the folder) and open it.

        Raises
        ------
        FileExistsError
            A run log is already there (a log is never overwritten).
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / LOG_FILE
        if path.exists():
            raise FileExistsError(f"run log {path} exists; choose a new folder")
        # isolation_level=None: each INSERT is its own transaction, committed when it returns.
        db = sqlite3.connect(path, isolation_level=None)
        mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if str(mode).lower() != "wal":  # e.g. a file system without shared memory
            db.close()
            raise OSError(f"run log {path}: SQLite refused WAL mode (got '{mode}')")
        db.execute("PRAGMA synchronous=NORMAL")
        columns = ", ".join(f"{name} {kind}" for name, (kind, _, _) in TICK_COLUMNS.items())
        db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)")
        db.execute(f"CREATE TABLE ticks ({columns})")
        db.execute("CREATE TABLE events (id INTEGER PRIMARY KEY, t REAL, wall REAL, "
                   "kind TEXT NOT NULL, detail TEXT)")
        log = cls(path, db)
        log.write_meta({"schema": SCHEMA_VERSION, "created": time.time(),
                        "dropfoot": __version__, "python": platform.python_version(),
                        "sqlite": sqlite3.sqlite_version,
                        "tick_units": {k: unit for k, (_, unit, _) in TICK_COLUMNS.items()}})
        return log

    def write_meta(self, values: Mapping[str, Any]) -> None:
        """Store each ``key: value`` (JSON; an existing key is replaced), in one commit."""
        rows = [(str(k), _json(v)) for k, v in values.items()]
        with self._transaction():
            self._db.executemany("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", rows)

    def append_tick(self, row: Mapping[str, Any]) -> None:
        """Append and commit one tick.

        Parameters
        ----------
        row
            ``{column: value}`` with columns of :data:`TICK_COLUMNS` (missing ones are NULL);
            ``reasons`` and ``clamps`` may be lists (stored as JSON), booleans are stored as 0
            or 1.

        Raises
        ------
        KeyError
            A key that is not a column (a misspelt column must not be dropped silently).
        """
        unknown = [k for k in row if k not in TICK_COLUMNS]
        if unknown:
            raise KeyError(f"run log: unknown tick column(s) {', '.join(map(repr, unknown))} "
                           f"(known: {', '.join(TICK_COLUMNS)})")
        values = []
        for name in TICK_COLUMNS:
            value = row.get(name)
            if name in _JSON_COLUMNS and value is not None and not isinstance(value, str):
                value = _json(dict(value) if isinstance(value, Mapping) else list(value))
            elif isinstance(value, bool):
                value = int(value)
            elif isinstance(value, enum.Enum):
                value = value.value  # the supervisor's State
            values.append(value)
        self._db.execute(self._insert, values)

    def event(self, kind: str, detail: Any = None, t: float | None = None) -> None:
        """Append and commit one event (``detail`` as JSON; ``t`` the monotonic time)."""
        self._db.execute("INSERT INTO events (t, wall, kind, detail) VALUES (?, ?, ?, ?)",
                         (t, time.time(), str(kind), _json(detail)))

    def close(self) -> None:
        """Checkpoint the WAL into the database file and close it."""
        try:
            self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        finally:
            self._db.close()

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _transaction(self) -> "_Transaction":
        return _Transaction(self._db)


class _Transaction:
    """``BEGIN`` ... ``COMMIT`` (``ROLLBACK`` on an exception) on an autocommit connection."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN")

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self._db.execute("ROLLBACK" if exc_type is not None else "COMMIT")


def _open(path: Path | str) -> sqlite3.Connection:
    path = Path(path)
    if path.is_dir():
        path = path / LOG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"run log {path} not found")
    return sqlite3.connect(path)


def read_ticks(path: Path | str) -> pd.DataFrame:
    """Every tick of a run log (its file or folder) as a table, one row per tick in order.

    NULL numbers are NaN; ``reasons`` and ``clamps`` are lists, ``controller_reports`` dicts
    (empty where NULL); ``attrs["units"]`` holds the
    units of the columns. A column a log of an older schema lacks is there, all NULL.
    """
    db = _open(path)
    try:
        frame = pd.read_sql_query("SELECT * FROM ticks ORDER BY rowid", db)
    finally:
        db.close()
    for name in TICK_COLUMNS:
        if name not in frame:
            frame[name] = None
    for name in _JSON_COLUMNS:
        empty = dict if name == "controller_reports" else list
        frame[name] = [json.loads(v) if isinstance(v, str) else empty() for v in frame[name]]
    for name, (kind, _, _) in TICK_COLUMNS.items():
        if kind == "REAL":
            frame[name] = pd.to_numeric(frame[name], errors="coerce").astype(float)
        elif kind == "INTEGER":  # int64, or float with NaN where NULL
            frame[name] = pd.to_numeric(frame[name], errors="coerce")
    frame.attrs["units"] = {k: unit for k, (_, unit, _) in TICK_COLUMNS.items()}
    return frame


def read_meta(path: Path | str) -> dict[str, Any]:
    """The ``meta`` table of a run log as ``{key: value}``."""
    db = _open(path)
    try:
        rows = db.execute("SELECT key, value FROM meta").fetchall()
    finally:
        db.close()
    return {k: json.loads(v) for k, v in rows}


def read_events(path: Path | str) -> pd.DataFrame:
    """The ``events`` table (``t``, ``wall``, ``kind``, ``detail`` decoded from JSON)."""
    db = _open(path)
    try:
        frame = pd.read_sql_query("SELECT t, wall, kind, detail FROM events ORDER BY id", db)
    finally:
        db.close()
    frame["detail"] = [json.loads(v) if isinstance(v, str) else None for v in frame["detail"]]
    return frame

