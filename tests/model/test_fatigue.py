"""Eq. (1) in closed form: the steady state, the coefficients of its linear form, and the fixed
point of a repeated cycle, checked against the equation integrated step by step."""
from __future__ import annotations

import pytest

from dropfoot.model.equations.muscle import (
    fatigue_decay,
    fatigue_drive,
    fatigue_rate,
    fatigue_steady_state,
)
from dropfoot.model.fatigue import fatigue_fixed_point
from dropfoot.model.parameters import MUSCLE, make_params


def test_the_linear_form_is_eq_1():
    """``g - k f`` equals eq. (1)'s rate at any fitness and recruitment."""
    p = make_params(MUSCLE)
    for w in (0.0, 0.3, 1.0):
        k, g = fatigue_decay(w, p), fatigue_drive(w, p)
        for f in (0.2, 0.55, 1.0):
            assert g - k * f == pytest.approx(fatigue_rate(f, w, p), rel=1e-12, abs=1e-15)
        assert fatigue_rate(fatigue_steady_state(w, p), w, p) == pytest.approx(0.0, abs=1e-15)

def test_fatigue_fixed_point():
    """Constant full recruitment: the closed-form steady state of eq. (1); no stimulation: a
    rested muscle; a cycle repeated from its fixed point returns to it."""
    p = make_params(MUSCLE)
    steady = fatigue_fixed_point([0.5] * 4, [300.0] * 4)
    assert steady == pytest.approx(1.0 - fatigue_steady_state(1.0, p), rel=1e-12)
    assert fatigue_fixed_point([0.1] * 10, [0.0] * 10) == 0.0
    # A swing-like cycle: 0.5 s at 300 us, 0.6 s without; integrate eq. (1) from the fixed
    # point over one cycle with small Euler steps and come back to it.
    fixed = fatigue_fixed_point([0.5, 0.6], [300.0, 0.0])
    f, h = 1.0 - fixed, 1e-5
    for w, span in ((1.0, 0.5), (0.0, 0.6)):
        for _ in range(round(span / h)):
            f += h * fatigue_rate(f, w, p)
    assert 1.0 - f == pytest.approx(fixed, rel=1e-4)
    slower = fatigue_fixed_point([0.5, 0.6], [300.0, 0.0], {"tau_fat": 60.0})
    assert 0.0 < slower < fixed



def test_mismatched_intervals_are_refused():
    with pytest.raises(ValueError, match="one length"):
        fatigue_fixed_point([0.5, 0.6], [300.0])
