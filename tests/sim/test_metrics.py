"""Metrics of eqs. (20), (22), (23)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dropfoot.sim.metrics import (
    J_HORIZONS,
    J_TERMS,
    MIN_SWING_EXCURSION,
    W1,
    W2,
    cycle_cost,
    horizon_cost,
    model_accuracy,
    tracking_accuracy,
)


def test_perfect_tracking_is_100_percent_and_baseline_is_0():
    """Eq. (23): θ_out = θ_ref gives 100 %; a foot that never leaves θ_base has no accuracy
    (NaN, the documented value below the minimum swing excursion), not -1e6 %."""
    ref = np.linspace(-0.3, 0.05, 50)
    assert tracking_accuracy(ref, ref, ref[0]) == pytest.approx(100.0)
    flat = np.full_like(ref, ref[0])
    assert np.isnan(tracking_accuracy(flat, ref, ref[0]))


@pytest.mark.parametrize("samples", [20, 2000])
def test_accuracy_is_undefined_below_the_minimum_excursion_whatever_the_sampling(samples):
    """A ramp from θ_base has RMS excursion ``a / sqrt(3)`` (large n): just below
    MIN_SWING_EXCURSION it is NaN, just above it is eq. (23)'s finite closed form, on a coarse
    and a fine grid alike (the bound is on the RMS, not the sample-count-dependent norm)."""
    s = np.linspace(0.0, 1.0, samples)
    rms_of_unit_ramp = np.sqrt(np.mean(s ** 2))
    ref = np.radians(20.0) * s
    for factor, defined in ((0.99, False), (1.01, True)):
        theta = factor * MIN_SWING_EXCURSION / rms_of_unit_ramp * s
        got = tracking_accuracy(theta, ref, 0.0)
        if defined:
            expected = 100.0 * (1.0 - np.linalg.norm(theta - ref) / np.linalg.norm(theta))
            assert got == pytest.approx(expected, rel=1e-12)
        else:
            assert np.isnan(got)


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


def _cycles(n: int, seed: int = 0) -> pd.DataFrame:
    """A per-cycle table with positive, different terms in every cycle, J their sum."""
    rng = np.random.default_rng(seed)
    table = pd.DataFrame({name: rng.uniform(1.0, 100.0, n) for name in J_TERMS})
    table["J"] = table[list(J_TERMS)].sum(axis=1)
    return table


def test_J_horizons_sum_is_n_times_mean_and_first_is_cycle_0():
    cycles = _cycles(7)
    mean, first, total = (horizon_cost(cycles, h) for h in ("mean", "first", "sum"))
    for name in ("J", *J_TERMS):
        assert total[name] == pytest.approx(len(cycles) * mean[name], rel=1e-12)
        assert first[name] == cycles[name].iloc[0]
    for costs in (mean, first, total):
        assert costs["J"] == pytest.approx(sum(costs[t] for t in J_TERMS), rel=1e-12)
    assert set(J_HORIZONS) == {"mean", "first", "sum"}


def test_J_horizon_of_no_cycle_or_a_nan_cycle_is_nan_and_unknown_is_refused():
    assert all(np.isnan(v) for v in horizon_cost(_cycles(0), "mean").values())
    broken = _cycles(3)
    broken.loc[1, "J_fatigue"] = np.nan
    assert np.isnan(horizon_cost(broken, "sum")["J"])
    assert np.isfinite(horizon_cost(broken, "first")["J"])  # cycle 0 is intact
    with pytest.raises(ValueError, match="J_horizon"):
        horizon_cost(broken, "max")
