"""Results as CSV with units in the header.

Format: one header row in which every column is written ``name [unit]`` (``time [s]``,
``ankle.theta [rad]``, ``pam_valve.strain [1]``); a column without a unit is written as its bare
name. Values are written with Python's shortest round-trip representation, so
:func:`read_csv` gives back the same numbers. The units travel in ``DataFrame.attrs["units"]``
(``{column: unit}``), which :meth:`cosim.master.Master.run` fills and :func:`read_csv` restores.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping

import pandas as pd

__all__ = ["write_csv", "read_csv", "header", "parse_header"]

# pandas 3 parses floats exactly by default and deprecates the option pandas 2 needs for it.
_EXACT = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
_HEADER = re.compile(r"^(?P<name>.*\S)\s+\[(?P<unit>[^\[\]]*)\]$")


def header(name: str, unit: str | None) -> str:
    """The CSV header of one column: ``name [unit]``, or ``name`` when there is no unit."""
    return f"{name} [{unit}]" if unit else name


def parse_header(text: str) -> tuple[str, str | None]:
    """Inverse of :func:`header`: ``"ankle.theta [rad]" -> ("ankle.theta", "rad")``."""
    match = _HEADER.match(text.strip())
    if match is None:
        return text.strip(), None
    return match.group("name"), match.group("unit")


def write_csv(df: pd.DataFrame, path: Path | str, units: Mapping[str, str | None] | None = None
              ) -> Path:
    """Write a result table with ``name [unit]`` headers.

    Parameters
    ----------
    df
        Result of :meth:`cosim.master.Master.run` (or any table with named columns).
    path
        Target ``.csv``.
    units
        ``{column: unit}``; default ``df.attrs["units"]``. Columns missing from it get no unit.

    Returns
    -------
    Path
        ``path``.
    """
    units = dict(df.attrs.get("units", {}) if units is None else units)
    path = Path(path)
    out = df.copy()
    out.columns = [header(str(c), units.get(c)) for c in df.columns]
    out.to_csv(path, index=False)
    return path


def read_csv(path: Path | str) -> pd.DataFrame:
    """Read a table written by :func:`write_csv`.

    Returns
    -------
    pandas.DataFrame
        Columns named without their units; ``attrs["units"]`` maps each column to its unit
        (None for a bare header).
    """
    df = pd.read_csv(path, **_EXACT)
    parsed = [parse_header(str(c)) for c in df.columns]
    df.columns = [name for name, _ in parsed]
    df.attrs["units"] = {name: unit for name, unit in parsed}
    return df
