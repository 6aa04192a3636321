"""Time grids: is a time a whole number of steps, and which sample instant is it.

The one definition of "this time is on that grid", used by the run checks (macro step,
recording interval, controller period), the experiments, the references and the controller
FMUs' sampling. Times are floats summed by masters, so each check allows for round-off.
"""
from __future__ import annotations

import math

__all__ = ["GRID_TOLERANCE", "SAMPLE_TOLERANCE", "steps_in", "sample_at", "first_sample_from"]

GRID_TOLERANCE = 1e-9
"""A duration within this fraction of itself (or of 1 s, if shorter) of ``n * step`` is ``n``
steps: round-off of decimal step sizes, far below any step a run takes."""

SAMPLE_TOLERANCE = 1e-6
"""A time within this fraction of ``sample_period`` of ``k * sample_period`` is that sample
instant (25 ns at 40 Hz). It absorbs the round-off of masters that sum their steps (1 ms steps
summed drift by about 1e-8 s over 660 s, ten minutes of gait) and stays far below any step a
master would take (a 1 us step is 40 times larger)."""


def steps_in(duration: float, step: float) -> int | None:
    """``duration / step`` when ``duration`` is a whole number of steps, else None.

    Parameters
    ----------
    duration, step : float
        Seconds; ``step > 0``.

    Returns
    -------
    int or None
        The number of steps (may be 0 or negative: callers say which they accept).
    """
    n = round(duration / step)
    if abs(n * step - duration) > GRID_TOLERANCE * max(1.0, abs(duration)):
        return None
    return int(n)


def sample_at(time: float, period: float) -> int | None:
    """Index ``k`` of the sample instant ``time`` is (within :data:`SAMPLE_TOLERANCE`), or None."""
    k = round(time / period)
    return k if abs(time - k * period) <= SAMPLE_TOLERANCE * period else None


def first_sample_from(time: float, period: float) -> int:
    """Index of the first sample instant at or after ``time`` (an instant within
    :data:`SAMPLE_TOLERANCE` before ``time`` counts as at it).

    The samples of a step ``[t, t + h)`` are ``range(first_sample_from(t), first_sample_from(t +
    h))``: an instant at the step's end belongs to the next step.
    """
    return math.ceil(time / period - SAMPLE_TOLERANCE)
