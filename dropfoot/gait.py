"""Gait reference: the normative sagittal ankle angle over one gait cycle (Figure 6).

The curve is Schwartz et al. (2008), typically developing children at self-selected speed,
dorsiflexion positive, every 2 % of the cycle starting at heel strike (``dropfoot/data/``). It
is interpolated linearly and periodically; the 0 % and 100 % samples differ by 0.2°, so both are
replaced by their mean to make the curve periodic.
"""
from __future__ import annotations

from functools import lru_cache
from importlib import resources

import numpy as np

__all__ = ["normative_curve", "reference_angle"]

_CURVE_FILE = "schwartz2008_free_ankle_sagittal.csv"


@lru_cache(maxsize=1)
def normative_curve() -> tuple[np.ndarray, np.ndarray]:
    """Cycle fraction (0..1) and mean ankle angle [rad] of the normative curve, made periodic."""
    text = resources.files("dropfoot.data").joinpath(_CURVE_FILE).read_text(encoding="utf-8")
    rows = [line.split(",") for line in text.splitlines()
            if line and not line.startswith("#") and not line.startswith("pct")]
    pct = np.array([float(r[0]) for r in rows])
    deg = np.array([float(r[1]) for r in rows])
    deg[0] = deg[-1] = 0.5 * (deg[0] + deg[-1])
    return pct / 100.0, np.radians(deg)


def reference_angle(cycle_time: float, cycle_period: float) -> float:
    """Normative ankle angle [rad] at ``cycle_time`` [s] into a cycle of ``cycle_period`` [s]."""
    fraction, angle = normative_curve()
    phase = (cycle_time / cycle_period) % 1.0
    return float(np.interp(phase, fraction, angle))
