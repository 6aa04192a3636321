"""Has per-cycle fatigue reached a plateau (Fig. 9), from which cycle, and where would it settle;
and the fitted change of a per-cycle measure over a run (definitions in
:mod:`dropfoot.studies.study`)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pandas as pd

PLATEAU_WINDOW = 10
"""Cycles over which fatigue must stay flat to count as a plateau."""
PLATEAU_TOLERANCE = 0.02
"""Largest change over :data:`PLATEAU_WINDOW` cycles, relative to the final fatigue."""
@dataclass(frozen=True)
class FatiguePlateau:
    """Where the per-cycle fatigue ends up (definitions in the module docstring)."""

    final: float
    """Fatigue at the end of the last cycle."""
    plateau: float
    """``final`` when the plateau is reached, else NaN."""
    reached: bool
    cycle: int | None
    """Onset of the plateau: the first cycle (0-based, as ``cycles.csv``) of the first of the
    flat windows that run on to the end; None if not reached."""
    change_window: float
    """Change over the last window relative to ``final`` (NaN when it cannot be judged)."""
    extrapolated: float
    """Geometric extrapolation of the asymptote (NaN when the increments do not allow it)."""

__all__ = ["PLATEAU_WINDOW", "PLATEAU_TOLERANCE", "FatiguePlateau", "fatigue_plateau",
           "fitted_change"]


def _window_change(values: np.ndarray, end: int, window: int) -> float:
    chunk = values[end - window:end + 1]
    return float(chunk.max() - chunk.min())


def _flat(values: np.ndarray, end: int, window: int, tolerance: float) -> bool:
    return _window_change(values, end, window) <= tolerance * abs(float(values[end]))


def _extrapolate(values: np.ndarray, window: int, limit: float | None) -> float:
    if values.size < 4:
        return math.nan
    d = np.diff(values)[-window:]
    if np.all(d == 0.0):
        return float(values[-1])
    if not (np.all(d > 0.0) or np.all(d < 0.0)):
        return math.nan
    k = np.arange(d.size, dtype=float)
    slope, _ = np.polyfit(k, np.log(np.abs(d)), 1)
    r = math.exp(slope)
    if not 0.0 < r < 1.0 - 1e-6:  # r = 1 within round-off: a straight line, no asymptote
        return math.nan
    asymptote = float(values[-1] + d[-1] * r / (1.0 - r))
    if limit is not None and not 0.0 <= asymptote <= limit:
        return math.nan
    return asymptote


def fatigue_plateau(fatigue: Sequence[float], window: int = PLATEAU_WINDOW,
                    tolerance: float = PLATEAU_TOLERANCE,
                    limit: float | None = None) -> FatiguePlateau:
    """Judge whether per-cycle fatigue has reached a plateau (see the module docstring).

    Parameters
    ----------
    fatigue
        Fatigue ``1 - fitness`` at the end of each cycle, in cycle order.
    window
        Cycles over which the change is measured (``window + 1`` values are needed).
    tolerance
        Largest change over the window, relative to the final fatigue.
    limit
        Largest possible fatigue (``1 - f_min``): an extrapolation beyond ``[0, limit]`` is
        reported as NaN.

    Returns
    -------
    FatiguePlateau
    """
    values = np.asarray(fatigue, dtype=float)
    if values.size == 0:
        return FatiguePlateau(math.nan, math.nan, False, None, math.nan, math.nan)
    final = float(values[-1])
    extrapolated = _extrapolate(values, window, limit)
    if values.size < window + 1 or not np.all(np.isfinite(values)):
        return FatiguePlateau(final, math.nan, False, None, math.nan, extrapolated)
    last = values.size - 1
    change = _window_change(values, last, window)
    relative = change / abs(final) if final != 0.0 else (0.0 if change == 0.0 else math.inf)
    if not _flat(values, last, window, tolerance):
        return FatiguePlateau(final, math.nan, False, None, relative, extrapolated)
    onset = last
    while onset - 1 >= window and _flat(values, onset - 1, window, tolerance):
        onset -= 1
    return FatiguePlateau(final, final, True, onset - window, relative, extrapolated)


def fitted_change(values: pd.Series) -> float:
    """Change from the first to the last value along a least-squares line (NaN-tolerant)."""
    y = values.to_numpy(dtype=float)
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return math.nan
    x = np.arange(y.size, dtype=float)
    slope, _ = np.polyfit(x[ok], y[ok], 1)
    return float(slope * (y.size - 1))
