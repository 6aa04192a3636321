"""Definition 1 as a procedure: each test's fitted parameters and model, fitted in the paper's
order, each later test using the earlier tests' results.

Order: passive (1) -> irc or irc_free (2) -> fatigue (3) -> irc and fatigue again, alternately,
until their values settle (test 2 ran with the literature fatigue constants before test 3
existed, and each test's values bias the other's: one pass left biases of 5-40 times the
Jacobian CI on a clinic patient) -> active (4) -> pam_joint (5) -> pam_volume (6) ->
valve_flow (7).

For each test the data are split (by trial where there are two or more, else by time): the
fit to one part gives the fitting accuracy of eq. (22), its prediction of the other part the
prediction accuracy (the analogues of Tables 1 and 2); the values kept, with their confidence
intervals, are then fitted to all of the test's data.

Confidence intervals (``ci``): ``jacobian`` (:func:`~dropfoot.identification.fit.least_squares_fit`,
assumes independent residuals) or ``bootstrap``: refits to resampled data, seeded. With
:data:`MIN_TRIALS_RESAMPLED` or more trials the trials are resampled with replacement;
otherwise the residuals of the final fit are resampled in blocks (moving-block bootstrap,
blocks outlasting their correlation) and added to the fitted model. ``auto`` bootstraps where
there are at least three trials or blocks. Tests 2-3 get theirs from a joint fit of both (its
Jacobian, or both resampled and refitted together); every other test's are conditional on the
earlier tests' values (they are not refitted per sample).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

import numpy as np

from dropfoot.errors import DropfootError, ParameterError
from dropfoot.identification import models
from dropfoot.identification.data import TestData
from dropfoot.identification.fit import (
    MIN_UNITS,
    Bounded,
    FitResult,
    accuracy,
    block_length,
    block_resample,
    least_squares_fit,
    provenance_text,
    split_rows,
    with_bootstrap,
)
from dropfoot.model.parameter_sets import Entry, ParameterSet, physiological
from dropfoot.system.parameter_checks import validate_parameters

__all__ = ["Fitted", "TestSpec", "SPECS", "ORDER", "TestResult", "Identification",
           "IdentificationError", "identify", "fit_test", "subset", "identified_set", "OFFSET",
           "FATIGUE_WITH_LAMBDA", "CI_METHODS", "BOOTSTRAP_SAMPLES", "MAX_COUPLED_PASSES",
           "bootstrap_fit", "check_closed_loop", "CHECK_CYCLES"]

DEG = math.pi / 180.0
OFFSET = "torque_offset"
"""Nuisance of the fixed-foot tests: the rig's torque reading at rest beyond the model's
passive and gravity moments at theta = 0 (sensor zero, and test 1's error there). Fitted, not
written to the parameter set."""


class IdentificationError(DropfootError, ValueError):
    """A test that cannot be fitted (no convergence, a fit no better than the mean)."""


@dataclass(frozen=True)
class Fitted:
    """A parameter a test fits, with the window searched (inside its allowed range)."""

    component: str
    name: str
    lower: float
    upper: float


Model = Callable[[TestData, dict, Mapping[str, float]], np.ndarray]
"""``model(data, values, nuisance)``: the test's score signal for every row of ``data``."""


@dataclass(frozen=True)
class TestSpec:
    """One test: what it fits, its model, and its nuisance parameters ``(name, lo, hi)``."""

    name: str
    fitted: tuple[Fitted, ...]
    model: Model
    nuisance: tuple[tuple[str, float, float], ...] = ()
    unit: str = ""


# ----------------------------------------------------------------------------- the test models
def _motion(data: TestData) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Smoothed angle, rate and acceleration of each trial (kept on ``data``: no parameter
    is in it, and a fit evaluates the model hundreds of times)."""
    cached = data.__dict__.get("_motion")
    if cached is None:
        cached = [models.smooth_motion(data["time"][s], data["theta"][s])
                  for s in data.trial_slices()]
        data.__dict__["_motion"] = cached
    return cached


def _passive_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    pa = models.namespaces(values)["ankle"]
    return np.concatenate([models.rig_torque(th, rate, acc, 0.0, pa)
                           for th, rate, acc in _motion(data)])


def _fixed_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    ns = models.namespaces(values)
    out = []
    for s in data.trial_slices():
        a, _ = models.fes_response(data["time"][s], data["pulse_width"][s], ns["muscle"])
        fes = models.fes_torque(a, 0.0, 0.0, ns["muscle"])
        out.append(models.rig_torque(0.0, 0.0, 0.0, fes, ns["ankle"]) + nuisance[OFFSET])
    return np.concatenate(out)


def _free_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    ns = models.namespaces(values)
    out = []
    for s, (th, rate, _) in zip(data.trial_slices(), _motion(data)):
        t = data["time"][s]
        a, _ = models.fes_response(t, data["pulse_width"][s], ns["muscle"])
        # f_FL, f_FV at the measured (smoothed) motion: test 4 comes later and they are
        # identity by default (Section 4.2)
        fes = models.fes_torque(a, th, rate, ns["muscle"])
        out.append(models.free_foot_angle(t, fes, ns["ankle"]))
    return np.concatenate(out)


def _active_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    ns = models.namespaces(values)
    out = []
    for s, (th, rate, acc) in zip(data.trial_slices(), _motion(data)):
        a, _ = models.fes_response(data["time"][s], data["pulse_width"][s], ns["muscle"])
        fes = models.fes_torque(a, th, rate, ns["muscle"])
        out.append(models.rig_torque(th, rate, acc, fes, ns["ankle"]))
    return np.concatenate(out)


def _pam_joint_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    ns = models.namespaces(values)
    out = []
    for s, (th, rate, acc) in zip(data.trial_slices(), _motion(data)):
        torque = models.pam_torque(th, rate, data["pressure"][s], ns["pam_valve"])
        out.append(models.rig_torque(th, rate, acc, torque, ns["ankle"]))
    return np.concatenate(out)


def _volume_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    return models.pam_volume(data["contraction"], models.namespaces(values)["pam_valve"])


def _flow_model(data: TestData, values: dict, nuisance: Mapping[str, float]) -> np.ndarray:
    pp = models.namespaces(values)["pam_valve"]
    return models.valve_mass_flow(data["valve_inflate"], data["valve_exhaust"],
                                  data["pressure"], pp)


_IRC = (Fitted("muscle", "u_threshold", 0.0, 150.0), Fitted("muscle", "u_saturation", 160.0, 800.0),
        Fitted("muscle", "force_max", 20.0, 3000.0), Fitted("muscle", "omega_n", 2.0, 60.0),
        Fitted("muscle", "zeta", 0.3, 3.0))
_TORQUE_OFFSET = ((OFFSET, -30.0, 30.0),)

SPECS: dict[str, TestSpec] = {s.name: s for s in (
    TestSpec("passive", (
        Fitted("ankle", "passive_a1", -20.0, 2.0), Fitted("ankle", "passive_b1", 0.5, 40.0),
        Fitted("ankle", "passive_a2", -3.0, 6.0), Fitted("ankle", "passive_b2", 0.5, 15.0),
        Fitted("ankle", "passive_c", -15.0, 15.0), Fitted("ankle", "damping", 0.0, 5.0),
        Fitted("ankle", "inertia", 1e-3, 0.1)), _passive_model, unit="N.m"),
    TestSpec("irc", _IRC, _fixed_model, _TORQUE_OFFSET, unit="N.m"),
    TestSpec("irc_free", _IRC, _free_model, unit="rad"),
    TestSpec("fatigue", (
        Fitted("muscle", "f_min", 0.0, 0.95), Fitted("muscle", "tau_fat", 1.0, 600.0),
        Fitted("muscle", "tau_rec", 1.0, 1200.0)),
        _fixed_model, _TORQUE_OFFSET, unit="N.m"),
    TestSpec("active", (
        Fitted("muscle", "fl_weight", 0.0, 0.95), Fitted("muscle", "fl_theta_opt", -0.8, 0.8),
        Fitted("muscle", "fl_width", 0.1, 2.0), Fitted("muscle", "fv_weight", 0.0, 0.95),
        Fitted("muscle", "fv_omega", 0.5, 30.0)), _active_model, unit="N.m"),
    TestSpec("pam_joint", (
        Fitted("pam_valve", "alpha0", 10.0 * DEG, 50.0 * DEG),
        Fitted("pam_valve", "k_shape", 0.5, 3.0),
        Fitted("pam_valve", "contact_fraction", 0.0, 0.5)), _pam_joint_model, unit="N.m"),
    TestSpec("pam_volume", (
        Fitted("pam_valve", "v0", 1e-7, 5e-4), Fitted("pam_valve", "v1", 0.0, 5e-3)),
        _volume_model, unit="m3"),
    TestSpec("valve_flow", (
        Fitted("pam_valve", "m1", 0.0, 1e-4), Fitted("pam_valve", "m2", 0.0, 1e-4),
        Fitted("pam_valve", "m3", 0.0, 1e-4), Fitted("pam_valve", "m4", 0.0, 1e-4)),
        _flow_model, unit="kg/s"),
)}
"""The tests and what each fits (the rest of the model comes from the earlier tests or the
base parameter set). Not fitted, by choice (Section 4.2 and identifiability): the moment arm
(only its product with force_max is seen; literature), foot mass and centre of mass (their
gravity moment is nearly constant over the range, so confounded with passive_c; the paper's
ref. [44], our literature values), static joint friction, PAM geometry (measured: r0, l0, l_s,
l_f, theta0), the Stribeck friction coefficients (only their product with contact_fraction
is seen) and the fatigue's lambda_f: eq. (1) is affine in the recruitment w, so any pattern of
w determines only three combinations of (lambda_f, f_min, tau_fat, tau_rec): 1/tau_rec,
lambda (1/tau_fat - 1/tau_rec) and lambda (f_min/tau_fat - 1/tau_rec). lambda_f depends on the
stimulation frequency only (40 Hz, fixed) and keeps its literature value; fitting it too
reports the three as not identifiable (tests/identification)."""

FATIGUE_WITH_LAMBDA = replace(SPECS["fatigue"], fitted=(
    Fitted("muscle", "lambda_f", 0.02, 1.0),) + SPECS["fatigue"].fitted)
"""Test 3 fitting lambda_f too: its confounding made visible (infinite CIs)."""

ORDER = ("passive", "irc", "irc_free", "fatigue", "active", "pam_joint", "pam_volume",
         "valve_flow")
LINEAR_EXHAUST = {"m3": "m3_linear", "m4": "m4_linear"}


def _spec_for(name: str, values: Mapping[str, Mapping[str, float]],
              specs: Mapping[str, TestSpec] | None = None) -> TestSpec:
    """The test's spec; test 7 fits the exhaust coefficients of the exhaust law in use."""
    spec = (specs or SPECS)[name]
    if name == "valve_flow" and values.get("pam_valve", {}).get("exhaust_law", 1.0) == 0.0:
        fitted = tuple(replace(f, name=LINEAR_EXHAUST.get(f.name, f.name), upper=1e-6)
                       if f.name in LINEAR_EXHAUST else f for f in spec.fitted)
        spec = replace(spec, fitted=fitted)
    return spec


# ------------------------------------------------------------------------------------- results
@dataclass
class TestResult:
    """One test's outcome: the fit to all its data and its split accuracies."""

    name: str
    source: str
    fit: FitResult
    fitted: tuple[Fitted, ...]
    fit_accuracy: float
    prediction_accuracy: float
    split: str
    time: np.ndarray
    measured: np.ndarray
    model: np.ndarray
    trial: np.ndarray
    unit: str
    spec: TestSpec | None = None
    context: dict = field(default_factory=dict)
    """The values the final fit started from (the earlier tests'): a bootstrap refits from
    them."""
    nuisance: dict = field(default_factory=dict)

    @property
    def accuracy_all(self) -> float:
        """Eq. (22) of the final fit on all rows."""
        return accuracy(self.measured, self.model)


@dataclass
class Identification:
    """Every test's result and the values they leave (``{component: {name: value}}``)."""

    results: dict[str, TestResult] = field(default_factory=dict)
    values: dict[str, dict[str, float]] = field(default_factory=dict)
    base: ParameterSet | None = None
    coupled_passes: int = 0
    """Passes over tests 2-3 until their values settled (0: not both fitted)."""
    coupled_converged: bool = True


def subset(data: TestData, rows: np.ndarray) -> TestData:
    """The rows ``rows`` (a boolean mask) of ``data`` as test data of their own."""
    trial = data.trial[rows]
    _, trial = np.unique(trial, return_inverse=True)
    return TestData(data.format, data.path, {k: v[rows] for k, v in data.values.items()},
                    trial, data.lines[rows], data.metadata)


def _fit(spec: TestSpec, data: TestData, values: dict, start_nuisance: Mapping[str, float],
         max_nfev: int) -> tuple[FitResult, dict, dict]:
    """Fit ``spec``'s parameters on ``data`` from ``values``: the result, ``values`` with
    the fitted ones in place, and the fitted nuisance parameters."""
    measured = data[data.format.score]
    params = [Bounded(f"{f.component}.{f.name}",
                      float(values.get(f.component, {}).get(f.name, _default(f))),
                      f.lower, f.upper) for f in spec.fitted]
    params += [Bounded(n, float(start_nuisance.get(n, 0.0)), lo, hi)
               for n, lo, hi in spec.nuisance]
    nuisance_names = {n for n, _, _ in spec.nuisance}

    def split_values(x: Mapping[str, float]) -> tuple[dict, dict]:
        new = {c: dict(v) for c, v in values.items()}
        for key, v in x.items():
            if key not in nuisance_names:
                component, name = key.split(".")
                new.setdefault(component, {})[name] = v
        return new, {k: x[k] for k in nuisance_names}

    scale = float(np.std(measured)) or 1.0

    def residuals(x: Mapping[str, float]) -> np.ndarray:
        new, nuisance = split_values(x)
        return (spec.model(data, new, nuisance) - measured) / scale

    result = least_squares_fit(residuals, params, max_nfev=max_nfev)
    rescaled = replace(result, rms=result.rms * scale)
    return (rescaled, *split_values(result.values))


def _default(f: Fitted) -> float:
    return next(p.default for p in models.TABLES[f.component] if p.name == f.name)


def _check(result: FitResult, name: str, data: TestData, acc: float, unit: str) -> None:
    if not result.converged:
        raise IdentificationError(
            f"'{data.path}': the {name} fit did not converge after {result.nfev} evaluations "
            f"(residual RMS {result.rms:.3g} {unit}): {result.message}")
    if not acc > 0.0:
        raise IdentificationError(
            f"'{data.path}': the {name} fit is no better than the mean (eq. 22 accuracy "
            f"{acc:.1f} %, residual RMS {result.rms:.3g} {unit}): wrong data or model")


def fit_test(name: str, data: TestData, values: dict, split: float = 0.5,
             max_nfev: int = 200, specs: Mapping[str, TestSpec] | None = None,
             split_accuracy: bool = True) -> tuple[TestResult, dict]:
    """Fit one test: split accuracies, then all rows; returns the result and new values.

    ``specs`` replaces :data:`SPECS` (e.g. ``{"fatigue": FATIGUE_WITH_LAMBDA}``). Without
    ``split_accuracy`` (the passes of tests 2-3 before they settle) only all rows are fitted,
    from ``values``, and the split accuracies are ``nan``.

    Raises
    ------
    IdentificationError
        A fit that does not converge, or is no better than the mean.
    """
    spec = _spec_for(name, values, {**SPECS, **(specs or {})})
    score = data[data.format.score]
    fit_rows, predict_rows, how = split_rows(data.trial, split)
    half_values, nuisance = values, {}
    fit_acc = pred_acc = math.nan
    if split_accuracy:
        part = subset(data, fit_rows)
        _, half_values, nuisance = _fit(spec, part, values, {}, max_nfev)
        fit_acc = accuracy(part[part.format.score], spec.model(part, half_values, nuisance))
        predicted = spec.model(data, half_values, nuisance)
        pred_acc = accuracy(score[predict_rows], predicted[predict_rows])
    # all rows, from the half's values
    final, new_values, nuisance = _fit(spec, data, half_values, nuisance, max_nfev)
    model = spec.model(data, new_values, nuisance)
    acc_all = accuracy(score, model)
    _check(final, name, data, acc_all, spec.unit)
    t = data["time"] if "time" in data.values else np.arange(len(data), dtype=float)
    return TestResult(name, str(data.path), final, spec.fitted, fit_acc, pred_acc, how, t,
                      score, model, data.trial, spec.unit, spec, values, nuisance), new_values


MAX_COUPLED_PASSES = 12
"""Most passes over tests 2-3; each pass shrinks the change about 2-3 fold."""
SETTLED = 0.05
"""Tests 2-3 have settled when no value moved by more than this share of its Jacobian CI."""
CI_METHODS = ("auto", "bootstrap", "jacobian")
BOOTSTRAP_SAMPLES = 100
"""Refits per test of a bootstrap: the 2.5 and 97.5 percentiles to about +-1 sample."""


def _coupled(names: list[str]) -> str | None:
    """Test 2's variant when tests 2 and 3 are both fitted (they bias each other)."""
    irc = next((n for n in ("irc", "irc_free") if n in names), None)
    return irc if irc and "fatigue" in names else None


def _moved(before: TestResult, after: TestResult) -> bool:
    """Whether a value moved by more than :data:`SETTLED` of its CI between two passes."""
    for key in after.fit.names:
        h, old = before.fit.half_width[key], before.fit.values[key]
        tolerance = SETTLED * h if math.isfinite(h) and h > 0 else 1e-6 * abs(old)
        if abs(after.fit.values[key] - old) > tolerance:
            return True
    return False


def identify(protocol: Mapping[str, TestData], base: ParameterSet | None = None,
             split: float = 0.5, progress: Callable[[str], None] | None = None,
             max_nfev: int = 200, specs: Mapping[str, TestSpec] | None = None,
             ci: str = "jacobian", samples: int = BOOTSTRAP_SAMPLES, seed: int = 0
             ) -> Identification:
    """Fit the tests of ``protocol`` in the paper's order.

    Parameters
    ----------
    protocol
        ``{test: data}`` (:func:`~dropfoot.identification.data.read_protocol`). When both
        ``irc`` and ``irc_free`` are given, ``irc`` is fitted (it measures the torque).
    base
        The parameter set whose values start the fits and stay where nothing is identified
        (default ``physiological``).
    split
        Share of the trials (or rows) fitted for the fitting accuracy; the rest is predicted.
    progress
        Called with a line saying what starts (``fitting irc``, ``bootstrapping irc ...``).
    specs
        Replacements of :data:`SPECS` by test name.
    ci
        ``jacobian``, ``bootstrap`` or ``auto`` (see the module doc); ``samples`` refits per
        test, seeded by ``seed``.

    Raises
    ------
    IdentificationError
        A test that cannot be fitted.
    """
    if ci not in CI_METHODS:
        raise ValueError(f"ci must be one of {', '.join(CI_METHODS)}, got {ci!r}")
    base = base or physiological()
    values = {c: dict(v) for c, v in base.overrides().items()}
    names = [n for n in protocol if not (n == "irc_free" and "irc" in protocol)]
    out = Identification(base=base)

    def fit(name: str, split_accuracy: bool = True) -> None:
        nonlocal values
        if progress:
            progress(f"fitting {name}")
        out.results[name], values = fit_test(name, protocol[name], values, split, max_nfev,
                                             specs, split_accuracy)

    coupled = _coupled(names)
    for name in [n for n in ORDER if n in names]:
        fit(name)
        if coupled and name == "fatigue":  # alternate tests 2 and 3 until they settle
            out.coupled_passes, out.coupled_converged = 1, False
            while out.coupled_passes < MAX_COUPLED_PASSES:
                before = {n: out.results[n] for n in (coupled, "fatigue")}
                fit(coupled, split_accuracy=False)  # the split's fits only on the last pass
                fit("fatigue", split_accuracy=False)
                out.coupled_passes += 1
                if not any(_moved(before[n], out.results[n]) for n in before):
                    out.coupled_converged = True
                    break
            fit(coupled)  # settled (or out of passes): the last pass with its accuracies
            fit("fatigue")
            out.coupled_passes += 1
    out.values = values
    pair = (coupled, "fatigue") if coupled else ()
    if pair:
        if progress and ci != "jacobian":
            progress(f"bootstrapping {' and '.join(pair)} jointly ({samples} refits)")
        _coupled_intervals(out, protocol, pair, ci, samples, seed, max_nfev)
    if ci != "jacobian":
        for k, (name, result) in enumerate(out.results.items()):
            if name in pair:
                continue
            if progress:
                progress(f"bootstrapping {name} ({samples} refits)")
            result.fit = bootstrap_fit(result, protocol[name], samples, seed + 1000 * (k + 1),
                                       max_nfev)
    return out


def _take_trials(data: TestData, picks: np.ndarray) -> TestData:
    """The trials ``picks`` (with repeats) of ``data``, renumbered, as test data."""
    rows = [np.flatnonzero(data.trial == k) for k in picks]
    index = np.concatenate(rows)
    trial = np.concatenate([np.full(r.size, i) for i, r in enumerate(rows)])
    return TestData(data.format, data.path, {c: v[index] for c, v in data.values.items()},
                    trial, data.lines[index], data.metadata)


def _with_score(data: TestData, score: np.ndarray) -> TestData:
    values = dict(data.values)
    values[data.format.score] = score
    return TestData(data.format, data.path, values, data.trial, data.lines, data.metadata)


MIN_TRIALS_RESAMPLED = 10
"""Fewest trials that are resampled as units; with fewer, residual blocks are. Three trials
give only 10 distinct resamples: on a clinic patient their spread was 3-8 times narrower than
the Jacobian's interval, and missed the truth (docs/identification.md)."""


def _estimates(result: TestResult) -> dict:
    """``result.context`` with the test's own estimates in it: where refits start."""
    start = {c: dict(v) for c, v in result.context.items()}
    for key, v in result.fit.values.items():
        if "." in key:
            c, n = key.split(".")
            start.setdefault(c, {})[n] = v
    return start


def _resampler(result: TestResult, data: TestData, rng: np.random.Generator
               ) -> tuple[Callable[[], TestData] | None, str]:
    """A function drawing one resampled data set of a test, and what it resamples; None with
    the reason when there are too few units (trials or blocks)."""
    segments = data.trial_slices()
    if data.n_trials >= MIN_TRIALS_RESAMPLED:
        def trials() -> TestData:
            return _take_trials(data, rng.integers(0, data.n_trials, data.n_trials))
        return trials, f"{data.n_trials} trials"
    residuals = result.measured - result.model
    length = block_length(residuals, segments)
    blocks = sum(math.ceil((s.stop - s.start) / length) for s in segments)
    if blocks < MIN_UNITS:
        return None, f"{data.n_trials} trial(s), {blocks} block(s): too few to bootstrap"

    def blocks_of_residuals() -> TestData:
        return _with_score(data, result.model + block_resample(residuals, segments, length,
                                                               rng))
    return blocks_of_residuals, f"residuals in {blocks} blocks of {length} samples"


def bootstrap_fit(result: TestResult, data: TestData, samples: int = BOOTSTRAP_SAMPLES,
                  seed: int = 0, max_nfev: int = 200) -> FitResult:
    """``result.fit`` with bootstrap intervals (:func:`_resampler`: trials where there are
    :data:`MIN_TRIALS_RESAMPLED` or more, else blocks of residuals added to the fitted model).

    Each refit starts from the estimates, the earlier tests' values held (``result.context``).
    With too few trials and blocks the Jacobian's intervals are kept, ``ci`` saying why.
    """
    spec = result.spec
    draw, what = _resampler(result, data, np.random.default_rng(seed))
    if spec is None or draw is None:
        return replace(result.fit, ci=f"jacobian ({what})")
    start = _estimates(result)
    draws = [_fit(spec, draw(), start, result.nuisance, max_nfev)[0].values
             for _ in range(samples)]
    return with_bootstrap(result.fit, draws, f"bootstrap of {what}, {samples} samples")


def _joint_fit(results: Mapping[str, TestResult], datas: Mapping[str, TestData],
               max_nfev: int) -> dict[str, FitResult]:
    """Tests 2 and 3 fitted together (stacked residuals, each scaled by its signal's spread)
    from their settled estimates; returned per test, under the tests' own keys.

    Their alternating fits reach the joint optimum, but each one's Jacobian holds the other's
    values fixed: the joint Jacobian carries the uncertainty each passes to the other.
    """
    first = next(iter(results.values()))
    values = _estimates(first)
    for r in results.values():
        values = {c: {**values.get(c, {}), **v} for c, v in _estimates(r).items()}
    params: list[Bounded] = []
    for name, r in results.items():
        assert r.spec is not None
        params += [Bounded(f"{f.component}.{f.name}", values[f.component][f.name], f.lower,
                           f.upper) for f in r.spec.fitted]
        params += [Bounded(f"{name}:{n}", r.nuisance[n], lo, hi) for n, lo, hi in r.spec.nuisance]
    scales = {n: float(np.std(d[d.format.score])) or 1.0 for n, d in datas.items()}

    def residuals(x: Mapping[str, float]) -> np.ndarray:
        new = {c: dict(v) for c, v in values.items()}
        for key, v in x.items():
            if ":" not in key:
                c, n = key.split(".")
                new[c][n] = v
        parts = []
        for name, r in results.items():
            assert r.spec is not None
            d = datas[name]
            nuisance = {n: x[f"{name}:{n}"] for n, _, _ in r.spec.nuisance}
            parts.append((r.spec.model(d, new, nuisance) - d[d.format.score]) / scales[name])
        return np.concatenate(parts)

    joint = least_squares_fit(residuals, params, max_nfev=max_nfev)
    out = {}
    for name, r in results.items():
        keys = {k: (f"{name}:{k}" if "." not in k else k) for k in r.fit.names}
        out[name] = replace(r.fit, values={k: joint.values[j] for k, j in keys.items()},
                            half_width={k: joint.half_width[j] for k, j in keys.items()})
    return out


def _coupled_intervals(ident: Identification, protocol: Mapping[str, TestData],
                       pair: tuple[str, str], ci: str, samples: int, seed: int,
                       max_nfev: int) -> None:
    """Intervals of tests 2-3 from their joint fit: its Jacobian, or a bootstrap that resamples
    both and refits them jointly (values stay the settled estimates)."""
    results = {n: ident.results[n] for n in pair}
    datas = {n: protocol[n] for n in pair}
    joint = _joint_fit(results, datas, max_nfev)
    for n, r in results.items():
        r.fit = replace(r.fit, half_width=joint[n].half_width,
                        ci=f"jacobian of the joint fit of {' and '.join(pair)}")
    if ci == "jacobian":
        return
    rng = np.random.default_rng(seed)
    draws = {n: _resampler(r, datas[n], rng) for n, r in results.items()}
    if any(d is None for d, _ in draws.values()):
        return
    kept: dict[str, list] = {n: [] for n in pair}
    for _ in range(samples):
        sample = _joint_fit(results, {n: d() for n, (d, _) in draws.items()}, max_nfev)
        for n in pair:
            kept[n].append(sample[n].values)
    for n, r in results.items():
        r.fit = with_bootstrap(r.fit, kept[n], f"bootstrap of {draws[n][1]}, {samples} "
                                               f"samples, {' and '.join(pair)} refitted jointly")


def identified_set(ident: Identification, name: str = "identified",
                   description: str = "") -> ParameterSet:
    """The parameter set of an identification: identified values with their provenance
    (test, file, 95 % CI), every other value the base set's (or the table default), its
    provenance saying that it was not identified.

    Raises
    ------
    IdentificationError
        Identified values inconsistent with each other or the rest (e.g. u_saturation below
        u_threshold + 2 u_corner).
    """
    base = ident.base or physiological()
    done: dict[str, Entry] = {}
    for test, result in ident.results.items():
        for f in result.fitted:
            key = f"{f.component}.{f.name}"
            unit = next(e.unit for e in physiological().entries if e.qualified == key)
            method = "bootstrap" if result.fit.bounds is not None else "Jacobian"
            done[key] = Entry(f.component, f.name, result.fit.values[key], unit, provenance_text(
                f"test {test}, least squares, {method} CI", result.fit.values[key],
                result.fit.half_width[key], unit, result.source))
    entries = []
    for e in physiological().entries:
        own = base.entry(e.component, e.name) or e
        entries.append(done.get(e.qualified) or replace(
            own, provenance=f"not identified, kept from '{base.name}': {own.provenance}"))
    params = ParameterSet(name, tuple(entries), description or
                          f"identified from clinical tests ({', '.join(ident.results)}); the "
                          f"rest from '{base.name}'")
    try:
        validate_parameters(params.overrides(), None)
    except ParameterError as exc:
        raise IdentificationError("the identified values are inconsistent: "
                                  + "; ".join(exc.problems)) from None
    return params


CHECK_CYCLES = 2
"""Gait cycles of the closed-loop check of an identified set."""


def check_closed_loop(params: ParameterSet, controller: str = "hybrid",
                      cycles: int = CHECK_CYCLES) -> float:
    """Run ``controller`` on the identified set in the compiled closed loop
    (:func:`dropfoot.sim.compiled.run_compiled`) and return J of eq. (20).

    A set whose values are each in range may still not walk: a fit can land where the
    closed loop diverges. Checked before the set is written.

    Raises
    ------
    IdentificationError
        The run fails or its J is not finite.
    """
    from dropfoot.sim.evaluation import evaluate
    from dropfoot.system.scenario import Scenario

    try:
        J = float(evaluate(Scenario(controller, cycles=cycles, params=params),
                           engine="compiled").J)
    except (ParameterError, ValueError, ArithmeticError) as exc:
        raise IdentificationError(f"the identified set does not run in closed loop "
                                  f"({controller}, {cycles} cycles): {exc}") from None
    if not math.isfinite(J):
        raise IdentificationError(f"the identified set does not run in closed loop "
                                  f"({controller}, {cycles} cycles): J = {J}")
    return J
