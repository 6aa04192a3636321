"""Results as CSV with plain column names and the units in a JSON sidecar.

Format, as fmpy's own CSV: one header row of plain names (``time``, ``ankle.theta``,
``pam_valve.pressure``), so ``pandas.read_csv(path)["time"]`` works; values in Python's shortest
round-trip representation, so :func:`read_csv` gives back the same numbers. The units go beside
it in ``<stem>.units.json`` (``{"time": "s", "ankle.theta": "rad", ...}``, a column without a
unit maps to null). The units travel in ``DataFrame.attrs["units"]`` (``{column: unit}``),
which :meth:`cosim.master.Master.run` fills and :func:`read_csv` restores.

:class:`CsvWriter` writes the same file chunk by chunk (the chunks of
``Master.run(..., sink=writer.append)``), so a long run needs no table in memory.

:func:`read_csv` also reads the older format, with every header written ``name [unit]``.
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from types import TracebackType
from typing import IO, Mapping

import pandas as pd

__all__ = ["write_csv", "read_csv", "units_path", "parse_header", "CsvWriter"]

# pandas 3 parses floats exactly by default and deprecates the option pandas 2 needs for it.
_EXACT = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
_HEADER = re.compile(r"^(?P<name>.*\S)\s+\[(?P<unit>[^\[\]]*)\]$")


def units_path(path: Path | str) -> Path:
    """The units sidecar of a CSV file: ``timeseries.csv`` -> ``timeseries.units.json``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.units.json")


def parse_header(text: str) -> tuple[str, str | None]:
    """A header of the older format: ``"ankle.theta [rad]" -> ("ankle.theta", "rad")``; a
    plain name has no unit."""
    match = _HEADER.match(text.strip())
    if match is None:
        return text.strip(), None
    return match.group("name"), match.group("unit")


def write_csv(df: pd.DataFrame, path: Path | str, units: Mapping[str, str | None] | None = None
              ) -> Path:
    """Write a result table with plain headers and its units sidecar.

    Parameters
    ----------
    df
        Result of :meth:`cosim.master.Master.run` (or any table with named columns).
    path
        Target ``.csv``; the units go to :func:`units_path` of it.
    units
        ``{column: unit}``; default ``df.attrs["units"]``. Columns missing from it get null.

    Returns
    -------
    Path
        ``path``.
    """
    units = dict(df.attrs.get("units", {}) if units is None else units)
    path = Path(path)
    df.to_csv(path, index=False)
    _write_units(path, df.columns, units)
    return path


def _write_units(path: Path, columns: pd.Index, units: Mapping[str, str | None]) -> None:
    sidecar = {str(c): units.get(c) for c in columns}
    units_path(path).write_text(json.dumps(sidecar, indent=1) + "\n", encoding="utf-8")


class CsvWriter:
    """Write a result table in chunks, in the format of :func:`write_csv`.

    The file holds the same bytes as ``write_csv`` of all the chunks concatenated: the header
    comes with the first chunk, each chunk is written by the same ``DataFrame.to_csv`` call (no
    index, floats in their shortest round-trip form), and the units sidecar is written with the
    first chunk, so a file cut short by an interrupted run is still read by :func:`read_csv`.

    Usage::

        with CsvWriter("run.csv", master.units()) as writer:
            master.run(600.0, sink=writer.append)

    Parameters
    ----------
    path
        Target ``.csv`` (created or truncated now); the units go to :func:`units_path` of it.
    units
        ``{column: unit}``; default ``attrs["units"]`` of the first chunk. Columns missing from
        it get null. If no chunk is appended, :meth:`close` writes a header of its keys.
    """

    def __init__(self, path: Path | str, units: Mapping[str, str | None] | None = None):
        self.path = Path(path)
        self.units = None if units is None else dict(units)
        self.columns: list[str] | None = None
        # newline="" as pandas opens a path itself: its line terminator is written unchanged
        self._file: IO[str] | None = open(self.path, "w", encoding="utf-8", newline="")

    def append(self, df: pd.DataFrame) -> None:
        """Write the rows of ``df``; every chunk must have the columns of the first.

        Raises
        ------
        ValueError
            If the columns differ from those of the first chunk, or the writer is closed.
        """
        if self._file is None:
            raise ValueError(f"CsvWriter of {self.path} is closed")
        first = self.columns is None
        if first:
            self.columns = [str(c) for c in df.columns]
            units = df.attrs.get("units", {}) if self.units is None else self.units
            _write_units(self.path, df.columns, units)
        elif [str(c) for c in df.columns] != self.columns:
            raise ValueError(f"CsvWriter of {self.path}: columns {list(df.columns)} differ from "
                             f"those of the first chunk {self.columns}")
        df.to_csv(self._file, index=False, header=first)

    def close(self) -> None:
        """Finish the file (a header only if nothing was appended); closing twice is allowed."""
        if self._file is None:
            return
        if self.columns is None:
            self.append(pd.DataFrame(columns=list(self.units or {})))
        self._file.close()
        self._file = None

    def __enter__(self) -> "CsvWriter":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def read_csv(path: Path | str) -> pd.DataFrame:
    """Read a table written by :func:`write_csv` (or of the older ``name [unit]`` format).

    Returns
    -------
    pandas.DataFrame
        Columns named without units; ``attrs["units"]`` maps each column to its unit (from the
        sidecar, else from the headers; None where none is known).
    """
    df = pd.read_csv(path, **_EXACT)
    parsed = [parse_header(str(c)) for c in df.columns]
    df.columns = [name for name, _ in parsed]
    units = {name: unit for name, unit in parsed}
    sidecar = units_path(path)
    if sidecar.is_file():
        known = json.loads(sidecar.read_text(encoding="utf-8"))
        units.update({name: known.get(name, units[name]) for name in units})
    df.attrs["units"] = units
    return df
