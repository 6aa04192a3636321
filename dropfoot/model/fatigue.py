"""Eq. (1) in closed form over piecewise-constant stimulation: the fatigue a cycle that repeats
for ever settles to.

Fatigue's time constants are tens of seconds, so a long walk reaches a periodic steady state in
which each gait cycle leaves the fitness where it found it. With the stimulation of one cycle
known (piecewise constant, as a 40 Hz stimulator delivers it), eq. (1) is linear in the fitness on
each interval (:func:`dropfoot.model.equations.muscle.fatigue_decay`) and the cycle is an
affine map whose fixed point is that steady state: a cohort or an experiment can report the
plateau of Fig. 9 without simulating hundreds of cycles.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from dropfoot.model.backend import MATH
from dropfoot.model.equations.muscle import fatigue_decay, fatigue_drive, recruitment
from dropfoot.model.parameters import MUSCLE, make_params

__all__ = ["fatigue_fixed_point"]


def fatigue_fixed_point(durations: Sequence[float], pulse_width_us: Sequence[float],
                        muscle: Mapping[str, float] | None = None) -> float:
    """Fatigue ``1 - f`` at the end of a cycle that repeats for ever .

    On each interval the pulse width, hence the recruitment ``w = h_IRC(u)``, is constant, and
    eq. (1), ``df/dt = (f_min - f) lambda w / tau_fat + (1 - f)(1 - lambda w) / tau_rec``, is
    solved exactly: ``f -> e f + (g / k)(1 - e)`` with ``k = lambda w / tau_fat + (1 - lambda
    w) / tau_rec``, ``g = f_min lambda w / tau_fat + (1 - lambda w) / tau_rec``, ``e = exp(-k
    h)``. Composing the intervals gives ``f_end = A f_start + B``, whose fixed point is
    ``B / (1 - A)``.

    Parameters
    ----------
    durations
        Length of each interval of one cycle [s].
    pulse_width_us
        The pulse width applied over each interval [us] (same length).
    muscle
        Muscle parameter overrides (the patient's).

    Returns
    -------
    float
        The fatigue at the fixed point, in ``[0, 1 - f_min]``; 0 without stimulation.
    """
    p = make_params(MUSCLE, muscle)
    spans = np.asarray(durations, float)
    pulses = np.asarray(pulse_width_us, float)
    if spans.shape != pulses.shape or spans.size == 0:
        raise ValueError("durations and pulse widths must be non-empty and of one length")
    a, b = 1.0, 0.0
    for h, u in zip(spans, pulses):
        w = recruitment(float(u), p, MATH)
        k, g = fatigue_decay(w, p), fatigue_drive(w, p)
        e = math.exp(-k * h)
        a, b = a * e, b * e + g / k * (1.0 - e)
    return float(min(max(1.0 - b / (1.0 - a), 0.0), 1.0 - p.f_min))  # round-off only
