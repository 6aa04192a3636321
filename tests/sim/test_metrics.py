"""Metrics of eqs. (20), (22), (23)."""
from __future__ import annotations

import numpy as np
import pytest

from dropfoot.sim.metrics import W1, W2, cycle_cost, model_accuracy, tracking_accuracy


def test_perfect_tracking_is_100_percent_and_baseline_is_0():
    """Eq. (23): θ_out = θ_ref gives 100 %; staying at θ_base when θ_ref moves gives <= 0."""
    ref = np.linspace(-0.3, 0.05, 50)
    assert tracking_accuracy(ref, ref, ref[0]) == pytest.approx(100.0)
    flat = np.full_like(ref, ref[0])
    assert tracking_accuracy(flat, ref, ref[0]) < -1e6  # vanishing spread: guarded, hugely negative


@pytest.mark.parametrize("alpha", [0.1, 0.25, 0.5, 0.7])
def test_scaled_tracking_matches_closed_form(alpha):
    """θ_out = (1 - α) θ_ref with θ_base = 0: error α||θ_ref||, spread (1 - α)||θ_ref||, so
    accuracy = 100 (1 - α / (1 - α))."""
    ref = np.linspace(0.0, 0.4, 40)
    got = tracking_accuracy((1.0 - alpha) * ref, ref, 0.0)
    assert got == pytest.approx(100.0 * (1.0 - alpha / (1.0 - alpha)), rel=1e-12)


def test_model_accuracy_mean_predictor_is_zero_and_exact_is_100():
    """Eq. (22): predicting the mean scores 0 %, predicting θ exactly scores 100 %."""
    theta = np.sin(np.linspace(0, 6, 200))
    assert model_accuracy(theta, np.full_like(theta, theta.mean())) == pytest.approx(0.0, abs=1e-12)
    assert model_accuracy(theta, theta) == pytest.approx(100.0)


def test_cost_terms_closed_form_for_constant_signals():
    """Constant fitness f and pressure p over T: J_f = w1 (1-f)² T and J_p = w2 (p/kPa)² T;
    a constant 2-degree error over a swing of length T_s gives 4 T_s."""
    t = np.linspace(0.0, 1.1, 1101)
    swing = t >= 0.66 - 1e-9  # the swing starts on a sample
    theta_ref = np.zeros_like(t)
    theta = np.where(swing, np.radians(-2.0), 0.0)
    terms = cycle_cost(t, theta, theta_ref, np.full_like(t, 0.8), np.full_like(t, 300e3), swing)
    assert terms.fatigue == pytest.approx(W1 * 0.2 ** 2 * 1.1, rel=1e-9)
    assert terms.pressure == pytest.approx(W2 * 300.0 ** 2 * 1.1, rel=1e-9)
    assert terms.tracking == pytest.approx(4.0 * (1.1 - 0.66), rel=1e-9)
    assert terms.total == pytest.approx(terms.tracking + terms.fatigue + terms.pressure)
