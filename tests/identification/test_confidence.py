"""Confidence intervals of tests 2-3 against a known patient, and the bootstrap's mechanics.

What was measured (docs/identification.md, "Confidence intervals"): the intervals of irc and
fatigue were too narrow mainly because one extra pass of their alternating fits left a bias of
5-40 times the interval; fitted until they settle, the truth lies within about one interval.
The bootstrap did not do systematically better than the joint fit's Jacobian on the patients
measured, so no test claims it does.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_identify import TRUTH  # tests/identification is on sys.path (pytest)

from dropfoot.identification.clinic import run_clinic, write_clinic
from dropfoot.identification.data import read_protocol
from dropfoot.identification.fit import block_length, block_resample
from dropfoot.identification.procedure import bootstrap_fit, fit_test, identify
from dropfoot.model.parameter_sets import physiological

COUPLED = ("irc", "fatigue")


@pytest.fixture(scope="module")
def protocol(tmp_path_factory):
    folder = tmp_path_factory.mktemp("clinic")
    truth = physiological().with_values(TRUTH, "test patient", name="truth")
    write_clinic(run_clinic(truth, seed=5, tests=list(COUPLED)), folder, {})
    return read_protocol(folder)


def _errors(results) -> dict[str, float]:
    """|estimate - truth| in units of the 95 % half-width, per irc/fatigue parameter."""
    out = {}
    for name in COUPLED:
        fit = results[name].fit
        for key in fit.names:
            if "." in key:
                component, parameter = key.split(".")
                true = TRUTH[component][parameter]
                out[key] = abs(fit.values[key] - true) / fit.half_width[key]
    return out


def test_tests_2_and_3_fitted_until_they_settle_cover_the_truth(protocol):
    values = {c: dict(v) for c, v in physiological().overrides().items()}
    one_pass = {}
    for name in COUPLED + COUPLED:  # the first version: one extra pass
        one_pass[name], values = fit_test(name, protocol[name], values)
    settled = identify(protocol)
    before, after = _errors(one_pass), _errors(settled.results)
    assert settled.coupled_converged and settled.coupled_passes > 2
    assert max(before.values()) > 5.0 and sum(e <= 1.0 for e in before.values()) <= 2, before
    assert max(after.values()) < 1.5 and sum(e <= 1.0 for e in after.values()) >= 7, after
    assert "joint fit" in settled.results["irc"].fit.ci


def test_a_bootstrap_is_seeded_and_says_what_it_resampled(tmp_path):
    truth = physiological().with_values(TRUTH, "test patient", name="truth")
    write_clinic(run_clinic(truth, seed=1, tests=["pam_volume"]), tmp_path, {})
    data = read_protocol(tmp_path)["pam_volume"]
    result, _ = fit_test("pam_volume", data, truth.overrides())
    first, again = (bootstrap_fit(result, data, samples=20, seed=3) for _ in range(2))
    other = bootstrap_fit(result, data, samples=20, seed=4)
    assert first.bounds == again.bounds and first.bounds != other.bounds
    assert first.ci.startswith("bootstrap of residuals in") and "20 samples" in first.ci
    for key in first.names:
        low, high = first.interval(key)
        assert low <= first.values[key] <= high
        assert first.half_width[key] == pytest.approx(max(high - first.values[key],
                                                          first.values[key] - low))


def test_blocks_outlast_the_residuals_correlation():
    rng = np.random.default_rng(0)
    white = rng.normal(size=2000)
    smooth = np.convolve(white, np.ones(40) / 40, mode="same")  # correlated over ~40 samples
    segments = [slice(0, 1000), slice(1000, 2000)]
    assert block_length(white, segments) == math.ceil(1000 ** (1 / 3))
    assert block_length(smooth, segments) >= 30
    resampled = block_resample(smooth, segments, 50, rng)
    assert resampled.shape == smooth.shape
    assert set(np.round(resampled[:1000], 12)) <= set(np.round(smooth[:1000], 12))
