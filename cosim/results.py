"""Results as CSV with plain column names and the units in a JSON sidecar.

Format, as fmpy's own CSV: one header row of plain names (``time``, ``ankle.theta``,
``pam_valve.pressure``), so ``pandas.read_csv(path)["time"]`` works; values in Python's shortest
round-trip representation, so :func:`read_csv` gives back the same numbers. The units go beside
it in ``<stem>.units.json`` (``{"time": "s", "ankle.theta": "rad", ...}``, a column without a
unit maps to null). The units travel in ``DataFrame.attrs["units"]`` (``{column: unit}``),
which :meth:`cosim.master.Master.run` fills and :func:`read_csv` restores.

:func:`read_csv` also reads the older format, with every header written ``name [unit]``.
"""
from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Mapping

import pandas as pd

__all__ = ["write_csv", "read_csv", "units_path", "parse_header"]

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
    sidecar = {str(c): units.get(c) for c in df.columns}
    units_path(path).write_text(json.dumps(sidecar, indent=1) + "\n", encoding="utf-8")
    return path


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
