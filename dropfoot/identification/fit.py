"""Generic fitting machinery: named bounded parameters, bounded least squares with confidence
intervals from the Jacobian, the accuracy of eq. (22), and the fit/prediction split.

Nothing here knows the orthosis: a fit is a residual function of ``{name: value}``; the
calibration of the paper's targets can use :class:`Bounded`, :func:`least_squares_fit` and
:func:`provenance_text` as they are.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy import optimize, stats

__all__ = ["Bounded", "FitResult", "least_squares_fit", "accuracy", "split_rows",
           "provenance_text", "RANK_TOLERANCE", "block_length", "block_resample",
           "with_bootstrap", "MIN_UNITS"]

RANK_TOLERANCE = 1e-7
"""Singular values of the column-scaled Jacobian below this fraction of the largest are
directions the data do not determine: their parameters get an infinite confidence interval."""


@dataclass(frozen=True)
class Bounded:
    """A parameter to fit: its name, start value and bounds (``lower < upper``)."""

    name: str
    start: float
    lower: float
    upper: float

    def clipped_start(self) -> float:
        """The start moved strictly inside the bounds (least_squares needs it so)."""
        span = self.upper - self.lower
        return float(min(max(self.start, self.lower + 1e-6 * span), self.upper - 1e-6 * span))


@dataclass(frozen=True)
class FitResult:
    """A least-squares fit: values, 95 % confidence half-widths, and how it went.

    ``half_width[name]`` is ``inf`` for a parameter the data do not determine (it lies in a
    near-null direction of the Jacobian). ``correlation`` is the parameters' correlation matrix
    (``nan`` rows for undetermined ones).
    """

    names: tuple[str, ...]
    values: dict[str, float]
    half_width: dict[str, float]
    correlation: np.ndarray
    rms: float
    n: int
    nfev: int
    status: int
    message: str
    bounds: dict[str, tuple[float, float]] | None = None
    """Bootstrap percentile intervals (:func:`with_bootstrap`); None: the Jacobian's."""
    ci: str = "jacobian"
    """How the intervals were found: ``jacobian`` or ``bootstrap over <units>``."""

    @property
    def converged(self) -> bool:
        """Whether the optimiser stopped on a tolerance (not on its evaluation budget)."""
        return self.status > 0

    def interval(self, name: str) -> tuple[float, float]:
        """The 95 % confidence interval of ``name`` (a bootstrap's may be asymmetric)."""
        v, h = self.values[name], self.half_width[name]
        if self.bounds is not None and math.isfinite(h):
            return self.bounds[name]
        return v - h, v + h

    def identified(self, name: str, relative: float = 0.5) -> bool:
        """Whether ``name`` is determined: a finite CI with half-width at most ``relative``
        times its value's magnitude."""
        h = self.half_width[name]
        return math.isfinite(h) and h <= relative * abs(self.values[name])


def least_squares_fit(residuals: Callable[[Mapping[str, float]], np.ndarray],
                      parameters: Sequence[Bounded], *, max_nfev: int = 200,
                      loss: str = "linear") -> FitResult:
    """Minimise ``sum(residuals(values)**2)`` over the bounded ``parameters``.

    Parameters
    ----------
    residuals
        Weighted residuals (model minus data) for ``{name: value}``.
    parameters
        What to fit, with starts and bounds.
    max_nfev
        Evaluation budget of :func:`scipy.optimize.least_squares` (finite-difference Jacobian
        evaluations included).
    loss
        Its ``loss`` (``"linear"`` for ordinary least squares).

    Returns
    -------
    FitResult
        Confidence intervals are ``t(0.975, n - p) s sqrt(diag((J^T J)^+))`` with ``s`` the
        residual standard deviation: they assume independent residuals, so serially correlated
        residuals make them optimistic.
    """
    names = tuple(p.name for p in parameters)
    lower = np.array([p.lower for p in parameters], dtype=float)
    upper = np.array([p.upper for p in parameters], dtype=float)
    span = upper - lower

    def unit_residuals(x: np.ndarray) -> np.ndarray:  # fit on [0, 1]: conditioning
        return np.asarray(residuals(dict(zip(names, lower + x * span))), dtype=float)

    x0 = (np.array([p.clipped_start() for p in parameters]) - lower) / span
    result = optimize.least_squares(unit_residuals, x0, bounds=(0.0, 1.0), max_nfev=max_nfev,
                                    loss=loss, x_scale="jac", diff_step=1e-6)
    values = dict(zip(names, (lower + result.x * span).tolist()))
    r = np.asarray(result.fun, dtype=float)
    n, p = r.size, len(names)
    dof = max(n - p, 1)
    s2 = float(r @ r) / dof
    jac = np.asarray(result.jac, dtype=float) / span  # per physical unit
    half, corr = _intervals(jac, s2, dof)
    return FitResult(names, values, dict(zip(names, half.tolist())), corr,
                     float(np.sqrt(np.mean(r * r))) if n else 0.0, n, int(result.nfev),
                     int(result.status), str(result.message))


def _intervals(jac: np.ndarray, s2: float, dof: int) -> tuple[np.ndarray, np.ndarray]:
    """95 % half-widths and correlation from the Jacobian, rank-revealing (SVD)."""
    p = jac.shape[1]
    norms = np.linalg.norm(jac, axis=0)
    scaled = jac / np.where(norms > 0.0, norms, 1.0)
    _, sing, vt = np.linalg.svd(scaled, full_matrices=False)
    keep = sing > RANK_TOLERANCE * (sing[0] if sing.size and sing[0] > 0 else 1.0)
    undetermined = np.zeros(p, dtype=bool)
    if not keep.all():  # parameters with weight in a null direction are undetermined
        null = vt[~keep]
        undetermined = np.max(np.abs(null), axis=0) > 1e-3
    undetermined |= norms == 0.0
    inv = (vt[keep].T / sing[keep] ** 2) @ vt[keep]
    cov = s2 * inv / np.outer(np.where(norms > 0, norms, 1.0), np.where(norms > 0, norms, 1.0))
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    half = stats.t.ppf(0.975, dof) * sd
    half[undetermined] = math.inf
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    corr[undetermined, :] = np.nan
    corr[:, undetermined] = np.nan
    return half, corr


MIN_UNITS = 3
"""Fewest resampling units (trials, or residual blocks) a bootstrap is run with."""


def block_length(residuals: np.ndarray, segments: Sequence[slice]) -> int:
    """Block length [samples] of a moving-block bootstrap of ``residuals``.

    The larger of ``n^(1/3)`` (the usual rate for a moving-block bootstrap, ``n`` the longest
    segment) and the lag at which the residuals' autocorrelation, pooled over ``segments``
    (trials), first drops below 0.1: blocks must outlast the correlation that the Jacobian's
    intervals ignore.
    """
    n = max(s.stop - s.start for s in segments)
    centred = [residuals[s] - residuals[s].mean() for s in segments]
    power = sum(float(r @ r) for r in centred)
    lag = 1
    while power > 0.0 and lag < n // 2:
        acf = sum(float(r[:-lag] @ r[lag:]) for r in centred if r.size > lag) / power
        if acf < 0.1:
            break
        lag += 1
    return max(int(math.ceil(n ** (1.0 / 3.0))), lag)


def block_resample(residuals: np.ndarray, segments: Sequence[slice], length: int,
                   rng: np.random.Generator) -> np.ndarray:
    """Residuals rebuilt segment by segment from random blocks of ``length`` consecutive
    residuals of the same segment (moving-block bootstrap: the serial correlation within a
    block is kept)."""
    out = np.empty_like(residuals)
    for s in segments:
        r = residuals[s]
        size = min(length, r.size)
        starts = rng.integers(0, r.size - size + 1, int(math.ceil(r.size / size)))
        out[s] = np.concatenate([r[k:k + size] for k in starts])[:r.size]
    return out


def with_bootstrap(fit: FitResult, draws: Sequence[Mapping[str, float]], how: str
                   ) -> FitResult:
    """``fit`` with the 95 % percentile intervals of bootstrap ``draws`` (refits to resampled
    data), ``half_width`` the larger side (so ``value +- half_width`` covers the interval).
    A parameter the Jacobian finds undetermined keeps its infinite interval: resampling cannot
    make it identifiable."""
    bounds, half = {}, {}
    for name in fit.names:
        v = fit.values[name]
        sample = np.array([d[name] for d in draws], dtype=float)
        lo, hi = (float(q) for q in np.percentile(sample, [2.5, 97.5]))
        lo, hi = min(lo, v), max(hi, v)
        bounds[name] = (lo, hi)
        half[name] = (max(hi - v, v - lo) if math.isfinite(fit.half_width[name])
                      else math.inf)
    return replace(fit, half_width=half, bounds=bounds, ci=how)


def accuracy(measured: np.ndarray, model: np.ndarray) -> float:
    """Eq. (22): ``100 (1 - ||y - y_hat|| / ||y - mean(y)||)`` [%] (100 is a perfect fit, 0
    no better than the mean); ``nan`` for a constant ``measured``."""
    measured = np.asarray(measured, dtype=float)
    spread = float(np.linalg.norm(measured - measured.mean()))
    if spread == 0.0:
        return math.nan
    return 100.0 * (1.0 - float(np.linalg.norm(measured - np.asarray(model))) / spread)


def split_rows(trial: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray, str]:
    """Rows to fit and rows to predict: by trial where there are two or more, else by time.

    Parameters
    ----------
    trial
        Trial index per row (0, 1, ...).
    fraction
        Share of the trials (rounded, at least one kept on each side) or of the rows that is
        fitted; the rest is predicted.

    Returns
    -------
    fit, predict, how
        Boolean masks and ``"trials 1-2 / 3-4"`` or ``"first 50 % of rows / rest"``.
    """
    n_trials = int(trial.max()) + 1 if trial.size else 0
    if n_trials >= 2:
        k = min(max(int(round(fraction * n_trials)), 1), n_trials - 1)
        fit = trial < k
        fitted = "trial 1" if k == 1 else f"trials 1-{k}"
        rest = f"trial {n_trials}" if k == n_trials - 1 else f"trials {k + 1}-{n_trials}"
        return fit, ~fit, f"{fitted} fitted, {rest} predicted"
    k = min(max(int(round(fraction * trial.size)), 1), trial.size - 1)
    fit = np.arange(trial.size) < k
    return fit, ~fit, f"first {100 * fraction:.0f} % of rows fitted, rest predicted"


def provenance_text(method: str, value: float, half_width: float, unit: str,
                    source: str) -> str:
    """How an identified value states where it came from, e.g. ``"identified from irc.csv
    (test 2, least squares): 62.1 +- 1.3 us (95 % CI)"``; an undetermined one says so."""
    if math.isfinite(half_width):
        ci = f"{value:.6g} +- {half_width:.3g} {unit} (95 % CI)"
    else:
        ci = f"{value:.6g} {unit}, NOT IDENTIFIABLE from these data (unbounded CI)"
    return f"identified from {source} ({method}): {ci}"
