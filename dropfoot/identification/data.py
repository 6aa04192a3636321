"""The clinical test data: one documented CSV format per test of Definition 1, strict readers.

A protocol is a folder holding one file per test, named after it (``passive.csv``, ``irc.csv``
...). Each file is plain CSV: optional ``# key: value`` comment lines first (metadata), then a
header of column names, then one row per sample. Units are fixed by the format (SI, listed in
:data:`FORMATS` and ``docs/identification.md``); columns a format does not name are ignored; an
optional ``trial`` column separates trials (contiguous rows, any label). Angles and torques are
dorsiflexion positive; ``torque`` is what the foot exerts on the rig (minus the applied ``h``).

Every problem is reported as one :class:`DataError` naming the file, the line and the column:
a missing column, a field that is not a finite number, time not increasing within a trial, a
value whose range betrays another unit (degrees for radians, kPa for Pa ...), too few samples.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from dropfoot.errors import DropfootError

__all__ = ["Column", "TestFormat", "FORMATS", "TestData", "DataError", "read_test",
           "read_protocol", "TRIAL"]

TRIAL = "trial"
"""The optional column that separates trials."""


class DataError(DropfootError, ValueError):
    """Bad clinical data: one line naming the file, the line and the column."""

    def __init__(self, path: Path | str, message: str, line: int | None = None,
                 column: str | None = None):
        self.path, self.line, self.column = str(path), line, column
        where = [f"'{self.path}'"]
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column '{column}'")
        super().__init__(f"{', '.join(where)}: {message}")


@dataclass(frozen=True)
class Column:
    """One column of a format: SI unit, meaning, and the range a value in that unit lies in.

    ``lower``/``upper`` are wide plausibility limits: a value outside them is read as a unit
    mistake and reported with ``hint`` (e.g. "degrees? theta is in rad").
    """

    name: str
    unit: str
    description: str
    lower: float
    upper: float
    hint: str
    small_max: float | None = None
    """If given, a column whose largest magnitude is positive but at most this is also a unit
    mistake (pulse width in ms, pressure in kPa or bar)."""
    small_hint: str = ""


def _c(*args, **kwargs) -> Column:
    return Column(*args, **kwargs)


TIME = _c("time", "s", "Time since the start of the trial (or record)", -1e6, 1e6,
          "not a time in seconds")
THETA = _c("theta", "rad", "Ankle angle, dorsiflexion positive", -math.pi / 2, math.pi / 2,
           "beyond +-90 deg: degrees? theta is in rad")
TORQUE = _c("torque", "N.m", "Torque the foot exerts on the rig, dorsiflexion positive",
            -300.0, 300.0, "beyond +-300 N.m: N.mm? torque is in N.m")
PULSE = _c("pulse_width", "us", "FES pulse width (40 Hz)", 0.0, 1000.0,
           "outside 0-1000 us: pulse_width is in us", small_max=1.0,
           small_hint="at most 1: ms or s? pulse_width is in us")
PRESSURE = _c("pressure", "Pa", "PAM pressure, gauge", -1.2e5, 1.0e6,
              "outside -120 kPa..1 MPa gauge: pressure is in Pa", small_max=1000.0,
              small_hint="at most 1000: kPa or bar? pressure is in Pa (gauge)")
CONTRACTION = _c("contraction", "m", "PAM contraction z = l0 epsilon", -0.1, 0.5,
                 "outside -0.1..0.5 m: mm? contraction is in m")
VOLUME = _c("volume", "m3", "PAM volume", 0.0, 1e-3, "outside 0..1 L: mL? volume is in m3")
INFLATE = _c("valve_inflate", "1", "Duty cycle of valve 1 (supply to PAM)", 0.0, 1.0,
             "outside 0..1: percent? duty cycles are fractions")
EXHAUST = _c("valve_exhaust", "1", "Duty cycle of valve 2 (PAM to atmosphere)", 0.0, 1.0,
             "outside 0..1: percent? duty cycles are fractions")
MASS_FLOW = _c("mass_flow", "kg/s", "Mass flow into the PAM", -0.5, 0.5,
               "beyond 0.5 kg/s: g/s? mass_flow is in kg/s")


@dataclass(frozen=True)
class TestFormat:
    """The CSV format of one test: its columns, the signal its fit is scored on (eq. 22)."""

    name: str
    test: int
    description: str
    columns: tuple[Column, ...]
    score: str
    min_samples: int
    timed: bool = True

    @property
    def names(self) -> tuple[str, ...]:
        """The required column names, in order."""
        return tuple(c.name for c in self.columns)


FORMATS: dict[str, TestFormat] = {f.name: f for f in (
    TestFormat("passive", 1, "foot moved through a prescribed motion, no FES or valve input",
               (TIME, THETA, TORQUE), "torque", 50),
    TestFormat("irc", 2, "foot fixed at theta = 0, slow FES ramp (and steps)",
               (TIME, PULSE, TORQUE), "torque", 50),
    TestFormat("irc_free", 2, "Section 4.2 shortcut of test 2: foot free, theta recorded "
               "in place of h", (TIME, PULSE, THETA), "theta", 50),
    TestFormat("fatigue", 3, "foot fixed at theta = 0, fatiguing FES pattern",
               (TIME, PULSE, TORQUE), "torque", 50),
    TestFormat("active", 4, "prescribed motion with a fixed FES level",
               (TIME, PULSE, THETA, TORQUE), "torque", 50),
    TestFormat("pam_joint", 5, "prescribed motion with a fixed valve input (PAM inflated)",
               (TIME, PRESSURE, THETA, TORQUE), "torque", 50),
    TestFormat("pam_volume", 6, "PAM on the compressor alone, pressure varied",
               (PRESSURE, CONTRACTION, VOLUME), "volume", 5, timed=False),
    TestFormat("valve_flow", 7, "valves on the bench, inflate and exhaust duty varied",
               (TIME, INFLATE, EXHAUST, PRESSURE, MASS_FLOW), "mass_flow", 20),
)}
"""The formats, in the paper's order (Definition 1); ``irc_free`` is the Section 4.2 variant."""


@dataclass
class TestData:
    """The checked content of one test file.

    Attributes
    ----------
    format
        Its :class:`TestFormat`.
    path
        The file.
    values
        ``{column: float array}`` of the format's columns (SI units).
    trial
        Integer trial index per row (0, 1, ... in file order; all 0 without a trial column).
    lines
        The file line of each row (for messages).
    metadata
        The ``# key: value`` header.
    """

    format: TestFormat
    path: Path
    values: dict[str, np.ndarray]
    trial: np.ndarray
    lines: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.trial)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    @property
    def n_trials(self) -> int:
        """Number of trials."""
        return int(self.trial.max()) + 1 if len(self.trial) else 0

    def trial_slices(self) -> list[slice]:
        """The rows of each trial (contiguous by construction)."""
        edges = np.flatnonzero(np.diff(self.trial)) + 1
        bounds = np.concatenate([[0], edges, [len(self.trial)]])
        return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _metadata(lines: list[str]) -> tuple[dict[str, str], int]:
    """The leading ``# key: value`` lines and the index of the first other line."""
    meta: dict[str, str] = {}
    i = 0
    while i < len(lines) and (lines[i].lstrip().startswith("#") or not lines[i].strip()):
        text = lines[i].lstrip().lstrip("#").strip()
        key, colon, value = text.partition(":")
        if colon and key.strip():
            meta[key.strip()] = value.strip()
        i += 1
    return meta, i


def _number(text: str, path: Path, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise DataError(path, f"'{text.strip()}' is not a number", line, column) from None
    if not math.isfinite(value):
        raise DataError(path, f"'{text.strip()}' is not a finite number", line, column)
    return value


def _trials(labels: list[str], lines: list[int], path: Path) -> np.ndarray:
    """Trial indices 0, 1, ... of contiguous labels; a label that comes back is an error."""
    index: dict[str, int] = {}
    out = np.empty(len(labels), dtype=int)
    previous = None
    for k, (label, line) in enumerate(zip(labels, lines)):
        if label != previous:
            if label in index:
                raise DataError(path, f"trial '{label}' continues after another trial: the "
                                      f"rows of a trial must be contiguous", line, TRIAL)
            index[label] = len(index)
            previous = label
        out[k] = index[label]
    return out


def _check_ranges(fmt: TestFormat, values: dict[str, np.ndarray], lines: np.ndarray,
                  path: Path) -> None:
    for col in fmt.columns:
        v = values[col.name]
        bad = np.flatnonzero((v < col.lower) | (v > col.upper))
        if bad.size:
            k = int(bad[0])
            raise DataError(path, f"{v[k]:g} {col.hint}", int(lines[k]), col.name)
        peak = float(np.max(np.abs(v))) if v.size else 0.0
        if col.small_max is not None and 0.0 < peak <= col.small_max:
            k = int(np.argmax(np.abs(v)))
            raise DataError(path, f"largest value {peak:g} is {col.small_hint}",
                            int(lines[k]), col.name)


def _check_time(values: dict[str, np.ndarray], trial: np.ndarray, lines: np.ndarray,
                path: Path) -> None:
    t = values["time"]
    same_trial = trial[1:] == trial[:-1]
    bad = np.flatnonzero(same_trial & (np.diff(t) <= 0.0))
    if bad.size:
        k = int(bad[0]) + 1
        raise DataError(path, f"time {t[k]:g} s is not after {t[k - 1]:g} s on the row before "
                              f"(time must increase within a trial)", int(lines[k]), "time")


def read_test(path: Path | str, name: str | None = None) -> TestData:
    """Read and check one test file.

    Parameters
    ----------
    path
        The CSV file.
    name
        Its format (a key of :data:`FORMATS`); default the file's stem.

    Raises
    ------
    DataError
        The first problem, naming the file, line and column.
    """
    path = Path(path)
    name = name or path.stem
    if name not in FORMATS:
        raise DataError(path, f"no test format '{name}' (known: {', '.join(FORMATS)}); name "
                              f"the file after its test")
    fmt = FORMATS[name]
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(path, f"cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    raw = text.splitlines()
    meta, first = _metadata(raw)
    if first >= len(raw):
        raise DataError(path, f"no header line (the {name} format needs columns "
                              f"{', '.join(fmt.names)})")
    header = [h.strip() for h in raw[first].split(",")]
    missing = [c for c in fmt.names if c not in header]
    if missing:
        raise DataError(path, f"missing column{'s' if len(missing) > 1 else ''} "
                              f"{', '.join(repr(m) for m in missing)} (the {name} format needs "
                              f"{', '.join(fmt.names)}; header is {', '.join(header)})",
                        first + 1, missing[0])
    where = {c: header.index(c) for c in fmt.names}
    columns: dict[str, list[float]] = {c: [] for c in fmt.names}
    labels: list[str] = []
    lines: list[int] = []
    for i in range(first + 1, len(raw)):
        row = raw[i]
        if not row.strip() or row.lstrip().startswith("#"):
            continue
        fields = row.split(",")
        if len(fields) != len(header):
            raise DataError(path, f"{len(fields)} fields, the header has {len(header)}", i + 1)
        for c, j in where.items():
            columns[c].append(_number(fields[j], path, i + 1, c))
        labels.append(fields[header.index(TRIAL)].strip() if TRIAL in header else "")
        lines.append(i + 1)
    values = {c: np.asarray(v, dtype=float) for c, v in columns.items()}
    line_numbers = np.asarray(lines, dtype=int)
    if len(lines) < fmt.min_samples:
        raise DataError(path, f"{len(lines)} samples: the {name} fit needs at least "
                              f"{fmt.min_samples}")
    trial = _trials(labels, lines, path)
    _check_ranges(fmt, values, line_numbers, path)
    if fmt.timed:
        _check_time(values, trial, line_numbers, path)
    return TestData(fmt, path, values, trial, line_numbers, meta)


def read_protocol(sources: Sequence[Path | str] | Path | str,
                  tests: Iterable[str] | None = None) -> dict[str, TestData]:
    """Read the tests of a protocol: a folder of ``<test>.csv`` files, or files.

    Parameters
    ----------
    sources
        A folder, or files each named after its test.
    tests
        Only these tests (each must be present); default every test found.

    Raises
    ------
    DataError
        No test file found, a requested test missing, or a bad file.
    """
    if isinstance(sources, (str, Path)):
        sources = [sources]
    files: dict[str, Path] = {}
    for source in map(Path, sources):
        if source.is_dir():
            files.update({n: source / f"{n}.csv" for n in FORMATS
                          if (source / f"{n}.csv").is_file()})
        elif source.is_file():
            if source.stem not in FORMATS:
                raise DataError(source, f"no test format '{source.stem}' (known: "
                                        f"{', '.join(FORMATS)}); name the file after its test")
            files[source.stem] = source
        else:
            raise DataError(source, "no such file or folder")
    wanted = list(tests) if tests is not None else [n for n in FORMATS if n in files]
    for n in wanted:
        if n not in FORMATS:
            raise DataError(", ".join(map(str, sources)),
                            f"unknown test '{n}' (known: {', '.join(FORMATS)})")
        if n not in files:
            raise DataError(", ".join(map(str, sources)), f"no {n}.csv for test '{n}'")
    if not wanted:
        raise DataError(", ".join(map(str, sources)),
                        f"no test file found (expected any of "
                        f"{', '.join(f'{n}.csv' for n in FORMATS)})")
    return {n: read_test(files[n], n) for n in wanted}
