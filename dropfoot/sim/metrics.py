"""Performance measures of the paper: eqs. (22), (23) and the cost J of eqs. (17)/(20).

The cost is computed in the paper's units (θ in degrees, p in kPa, t in s) so that our numbers are
comparable with its J = 606 and the weights w1 = 5.4e4, w2 = 1.35e-3 (§4.3; with kPa the fatigue
and pressure terms are of similar size, as the paper says they were chosen to be).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import pandas as pd

from dropfoot.model.parameters import PRESSURE_LIMITS_PA, PULSE_WIDTH_LIMITS_US

__all__ = ["model_accuracy", "tracking_accuracy", "MIN_SWING_EXCURSION", "CostTerms",
           "cycle_cost", "W1", "W2",
           "CYCLE_COLUMNS", "cycle_metrics", "cycle_segments", "swing_mask", "cost_swing_mask",
           "count_violations", "reference_column", "J_HORIZONS", "DEFAULT_J_HORIZON",
           "J_TERMS", "horizon_cost", "check_horizon", "PAM_WORKING_KPA"]

W1 = 5.4e4
"""Fatigue weight of eq. (20) (§4.3)."""
W2 = 1.35e-3
"""Pressure weight of eq. (20) (§4.3), with p in kPa."""
PAM_WORKING_KPA = 10.0
"""Gauge pressure [kPa] past which the PAM counts as working ("both actuators used"): a
vented PAM reads 0.1-0.3 kPa, and a puff of a few kPa at toe-off pulls nothing (the PID optima
with an empty valve window leave 3 kPa)."""


def _norm(x: np.ndarray) -> float:
    return float(np.sqrt(np.sum(np.square(x))))


def model_accuracy(theta: np.ndarray, theta_model: np.ndarray) -> float:
    """Eq. (22): ``100 (1 - ||θ - θ̂|| / ||θ - mean(θ)||)`` [%]; nan when θ is constant."""
    theta, theta_model = np.asarray(theta, float), np.asarray(theta_model, float)
    spread = _norm(theta - theta.mean())
    if spread == 0.0:
        return float("nan")
    return 100.0 * (1.0 - _norm(theta - theta_model) / spread)


MIN_SWING_EXCURSION = float(np.radians(1.0))
"""Smallest root-mean-square excursion ``θ_out - θ_base`` over the swing samples for which
eq. (23) is defined [rad] (1°; docs/equations.md §8, "Accuracy of a foot that does not swing").
"""


def tracking_accuracy(theta_out: np.ndarray, theta_ref: np.ndarray, theta_base: float,
                      min_excursion: float = MIN_SWING_EXCURSION) -> float:
    """Eq. (23): ``100 (1 - ||θ_out - θ_ref|| / ||θ_out - θ_base||)`` [%] over the swing phase.

    ``theta_base`` is the angle at swing onset. Eq. (23) measures the tracking error against the
    distance the foot travelled, so it is undefined (NaN) for a foot that has not swung: when the
    root-mean-square of ``θ_out - θ_base`` is below ``min_excursion`` (same unit as θ; an RMS
    rather than the norm, so that the bound does not depend on the number of samples). Without
    that guard a foot resting near θ_base gives accuracies of -10⁵ % that dominate any mean.
    Consumers average with NaN skipped, so a cycle without a swing leaves the mean unbiased.
    """
    theta_out, theta_ref = np.asarray(theta_out, float), np.asarray(theta_ref, float)
    if theta_out.size == 0:
        return float("nan")
    excursion = theta_out - theta_base
    if np.sqrt(np.mean(np.square(excursion))) < min_excursion:
        return float("nan")
    return 100.0 * (1.0 - _norm(theta_out - theta_ref) / _norm(excursion))


@dataclass(frozen=True)
class CostTerms:
    """The three terms of eq. (20) for one cycle and their weighted sum ``J``."""

    tracking: float
    """∫ over swing of (θ_ref - θ)² dt [deg² s]."""
    fatigue: float
    """w1 ∫ (1 - fitness)² dt."""
    pressure: float
    """w2 ∫ p² dt, p in kPa."""

    @property
    def total(self) -> float:
        """J = tracking + fatigue + pressure."""
        return self.tracking + self.fatigue + self.pressure


def cycle_cost(time: np.ndarray, theta: np.ndarray, theta_ref: np.ndarray, fitness: np.ndarray,
               pressure: np.ndarray, swing: np.ndarray, w1: float = W1, w2: float = W2
               ) -> CostTerms:
    """Cost of eq. (20) over one cycle from samples (trapezoidal rule).

    Parameters
    ----------
    time
        Sample times of one cycle [s].
    theta, theta_ref
        Ankle angle and reference [rad] (converted to degrees here).
    fitness
        Muscle fitness f_it [1].
    pressure
        PAM gauge pressure [Pa] (converted to kPa here).
    swing
        Boolean mask of the samples in the swing phase ``[t_swing, T]``, one contiguous run
        (include the sample at ``T`` so that the integral closes there).
    """
    time = np.asarray(time, float)
    swing = np.asarray(swing, bool)
    error_deg = np.degrees(np.asarray(theta_ref, float) - np.asarray(theta, float))
    # Over the swing samples only: zeroing the stance samples instead would add half a
    # sample of the first swing error to the integral.
    tracking = float(np.trapezoid(error_deg[swing] ** 2, time[swing]))
    fatigue = w1 * float(np.trapezoid((1.0 - np.asarray(fitness, float)) ** 2, time))
    p_kpa = np.asarray(pressure, float) / 1e3
    return CostTerms(tracking, fatigue, w2 * float(np.trapezoid(p_kpa ** 2, time)))


_PULSE_TOL_US = 1e-9
_PRESSURE_TOL_PA = 1e-3
"""Round-off allowed at the bounds of eq. (18) before a sample counts as a violation."""


def reference_column(df: pd.DataFrame) -> str:
    """The reference used by the metrics: ``gait.theta_ref``, else ``controller.theta_ref``."""
    for name in ("gait.theta_ref", "controller.theta_ref"):
        if name in df.columns:
            return name
    raise KeyError("the table has neither gait.theta_ref nor controller.theta_ref")


def cycle_segments(df: pd.DataFrame) -> list[tuple[int, np.ndarray]]:
    """Row indices of each complete gait cycle, the row at the cycle's end included.

    Cycle ``c`` is the rows with ``gait.cycle_index == c`` plus the first row of the next cycle
    (time ``(c + 1) T`` when the cycle period is on the recording grid), which closes the
    integrals at ``T``. A cycle without that end row (the row at ``t_end`` that opens a cycle
    never simulated) is left out.

    Returns
    -------
    list of (cycle, positional row indices)
    """
    index = df["gait.cycle_index"].to_numpy()
    segments = []
    for c in np.unique(index[index >= 0]):
        rows = np.flatnonzero(index == c)
        after = np.flatnonzero(index > c)
        if after.size == 0:
            continue
        segments.append((int(round(c)), np.append(rows, after[0])))
    return segments


def swing_mask(segment: pd.DataFrame, cycle_period: float) -> np.ndarray:
    """Swing samples of one cycle segment (as from :func:`cycle_segments`), end row excluded.

    A sample is in swing when ``gait.in_swing == 1`` and ``gait.cycle_time < cycle_period``.
    """
    in_swing = np.asarray(segment["gait.in_swing"]) == 1.0
    inside = np.asarray(segment["gait.cycle_time"]) < cycle_period
    mask = in_swing & inside
    mask[-1] = False
    return mask


def cost_swing_mask(segment: pd.DataFrame, cycle_period: float) -> np.ndarray:
    """Swing mask for the tracking integral of eq. (20): :func:`swing_mask` plus the end row,
    so that the integral over ``[t_swing, T]`` is closed at ``T``."""
    mask = swing_mask(segment, cycle_period)
    mask[-1] = bool(mask.any())
    return mask


def count_violations(pulse_width_us: np.ndarray, pressure_pa: np.ndarray) -> int:
    """Samples outside the constraints of eq. (18) (pulse width 0..300 us, pressure 0..600 kPa
    gauge), a round-off tolerance allowed at the bounds."""
    u = np.asarray(pulse_width_us, float)
    p = np.asarray(pressure_pa, float)
    u_min, u_max = PULSE_WIDTH_LIMITS_US
    bad_u = (u < u_min - _PULSE_TOL_US) | (u > u_max + _PULSE_TOL_US)
    bad_p = ((p < PRESSURE_LIMITS_PA[0] - _PRESSURE_TOL_PA)
             | (p > PRESSURE_LIMITS_PA[1] + _PRESSURE_TOL_PA))
    return int(np.count_nonzero(bad_u | bad_p | ~np.isfinite(u) | ~np.isfinite(p)))


def _one_cycle(segment: Mapping[str, Any] | pd.DataFrame, cycle: int, cycle_period: float,
               reference: str, w1: float, w2: float, last_row_of_run: bool) -> dict[str, float]:
    t = np.asarray(segment["time"])
    theta = np.asarray(segment["ankle.theta"])
    ref = np.asarray(segment[reference])
    swing = swing_mask(segment, cycle_period)
    if swing.any():
        accuracy = tracking_accuracy(theta[swing], ref[swing], float(theta[swing][0]))
    else:
        accuracy = float("nan")
    fitness = np.asarray(segment["muscle.fitness"])
    pressure = np.asarray(segment["pam_valve.pressure"])
    pulse = np.asarray(segment["controller.pulse_width"])
    terms = cycle_cost(t, theta, ref, fitness, pressure, cost_swing_mask(segment, cycle_period),
                       w1, w2)
    own = slice(None) if last_row_of_run else slice(None, -1)  # every row counted once
    return {
        "cycle": cycle,
        "t_start": float(t[0]),
        "accuracy": accuracy,
        "fatigue": float(1.0 - fitness[-1]),
        "J": terms.total,
        "J_tracking": terms.tracking,
        "J_fatigue": terms.fatigue,
        "J_pressure": terms.pressure,
        "peak_pulse_width_us": float(np.max(pulse[own])),
        "peak_pressure_kPa": float(np.max(pressure[own]) / 1e3),
        "violations": count_violations(pulse[own], pressure[own]),
    }


_METRIC_COLUMNS = ("time", "ankle.theta", "muscle.fitness", "pam_valve.pressure",
                   "controller.pulse_width", "gait.in_swing", "gait.cycle_time")
"""The columns :func:`cycle_metrics` reads besides the reference."""

CYCLE_COLUMNS = ("cycle", "t_start", "accuracy", "fatigue", "J", "J_tracking", "J_fatigue",
                 "J_pressure", "peak_pulse_width_us", "peak_pressure_kPa", "violations")

J_TERMS = ("J_tracking", "J_fatigue", "J_pressure")
"""The per-cycle terms of eq. (20) whose sum is the per-cycle ``J``."""

J_HORIZONS: dict[str, str] = {
    "mean": "mean over the gait cycles of the per-cycle cost",
    "first": "the per-cycle cost of the first gait cycle (from a rested muscle)",
    "sum": "sum over the gait cycles of the per-cycle cost",
}
"""The readings of J's horizon and normalisation (docs/equations.md §8, ``J_horizon``): how the
per-cycle costs of eq. (20) of a run make the one J a run reports and the tuner minimises."""

DEFAULT_J_HORIZON = "mean"
"""The mean per cycle: comparable between runs of different lengths, and the reading every
documented result (``docs/results.md``, ``STUDY_OPTIMA``) was obtained with."""


def check_horizon(horizon: str) -> str:
    """``horizon`` if it is one of :data:`J_HORIZONS`; ValueError otherwise."""
    if horizon not in J_HORIZONS:
        raise ValueError(f"J_horizon must be one of {', '.join(J_HORIZONS)}, got {horizon!r}")
    return horizon


def horizon_cost(cycles: pd.DataFrame, horizon: str = DEFAULT_J_HORIZON) -> dict[str, float]:
    """J of a run and its terms under one reading of the horizon (:data:`J_HORIZONS`).

    Parameters
    ----------
    cycles
        Per-cycle metrics (:func:`cycle_metrics`), in cycle order.
    horizon
        ``"mean"``, ``"first"`` or ``"sum"``.

    Returns
    -------
    dict
        ``J`` and :data:`J_TERMS`, each aggregated the same way, so ``J`` is the sum of its
        terms. NaN when there is no cycle; a NaN cycle makes the mean and the sum NaN (a cycle
        without a cost is not a cost of zero).
    """
    check_horizon(horizon)
    terms = {}
    for name in J_TERMS:
        values = cycles[name].to_numpy(float)
        if values.size == 0:
            terms[name] = float("nan")
        elif horizon == "first":
            terms[name] = float(values[0])
        else:
            terms[name] = float(values.sum() if horizon == "sum" else values.mean())
    return {"J": sum(terms.values()), **terms}


def cycle_metrics(df: pd.DataFrame, gait_params: Any, w1: float = W1, w2: float = W2
                  ) -> pd.DataFrame:
    """Per-cycle metrics of a closed-loop run.

    Parameters
    ----------
    df
        Result of the master (or :func:`cosim.results.read_csv` of it) with ``time``,
        ``gait.cycle_index``, ``gait.cycle_time``, ``gait.in_swing``, ``gait.theta_ref``,
        ``ankle.theta``, ``muscle.fitness``, ``pam_valve.pressure``, ``controller.pulse_width``.
    gait_params
        Gait parameters (``cycle_period``), e.g. ``make_params(GAIT, overrides)``.
    w1, w2
        Weights of eq. (20).

    Returns
    -------
    pandas.DataFrame
        One row per complete cycle, columns :data:`CYCLE_COLUMNS`: ``accuracy`` [%] of eq. (23)
        over the swing samples (``theta_base``: ankle angle at the first of them); ``fatigue``
        ``1 - fitness`` at the cycle's end; ``J`` and its terms of eq. (20) (deg, kPa, s; the
        tracking term over ``[t_swing, T]``); peaks of pulse width [us] and pressure [kPa];
        ``violations``: samples outside eq. (18), each recorded sample counted in one cycle.
    """
    reference = reference_column(df)
    segments = cycle_segments(df)
    last = len(df) - 1
    # the columns read, as arrays once (slicing a DataFrame per cycle cost more than the metrics)
    columns = {name: df[name].to_numpy() for name in _METRIC_COLUMNS + (reference,)}
    rows = [_one_cycle({name: values[rows] for name, values in columns.items()}, cycle,
                       gait_params.cycle_period, reference, w1, w2,
                       last_row_of_run=bool(rows[-1] == last))
            for cycle, rows in segments]
    return pd.DataFrame(rows, columns=list(CYCLE_COLUMNS))


class CycleScorer:
    """Per-cycle metrics of a run fed in chunks of rows, keeping only what is still needed.

    The same numbers as :func:`cycle_metrics` on the whole table (each cycle is scored by the
    same function on the same rows), with memory bounded by about one cycle plus one chunk:
    a cycle is scored as soon as the first row of the next one arrives, and dropped. The rows
    of the first cycle and of the last ``keep_last`` complete cycles are kept (with the rows
    closing them) for the figures: :attr:`preview`.

    Parameters
    ----------
    gait_params
        Gait parameters (``cycle_period``).
    w1, w2
        Weights of eq. (20).
    keep_last
        Complete cycles kept at the end of the run for :attr:`preview`.
    """

    def __init__(self, gait_params: Any, w1: float = W1, w2: float = W2, keep_last: int = 3):
        self.period = gait_params.cycle_period
        self.w1, self.w2 = w1, w2
        self.keep_last = keep_last
        self.rows: list[dict[str, float]] = []
        self.pending = pd.DataFrame()
        self.first: pd.DataFrame | None = None
        self.recent: list[pd.DataFrame] = []

    def feed(self, chunk: pd.DataFrame) -> None:
        """Add the next rows of the run (in order, as ``Master.run(sink=...)`` hands them)."""
        frames = [self.pending, chunk] if len(self.pending) else [chunk]
        table = pd.concat(frames) if len(frames) > 1 else chunk
        index = table["gait.cycle_index"].to_numpy()
        done = 0
        for cycle, rows in cycle_segments(table):
            self._score(table.iloc[rows], cycle, last_row_of_run=False)
            done = int(rows[-1])  # the next cycle starts with the row that closed this one
        keep = np.flatnonzero(index >= 0)
        start = done if len(self.rows) else (keep[0] if keep.size else len(table))
        self.pending = table.iloc[start:]

    def _score(self, segment: pd.DataFrame, cycle: int, last_row_of_run: bool) -> None:
        segment = segment.reset_index(drop=True)
        reference = reference_column(segment)
        self.rows.append(_one_cycle(segment, cycle, self.period, reference, self.w1, self.w2,
                                    last_row_of_run))
        if self.first is None:
            self.first = segment
        else:
            self.recent = (self.recent + [segment])[-self.keep_last:]

    def finish(self) -> pd.DataFrame:
        """Score nothing more (the last row of the run closes the last complete cycle, which
        :meth:`feed` has scored with that row counted, as :func:`cycle_metrics` does) and
        return one row per cycle, columns :data:`CYCLE_COLUMNS`."""
        if self.rows and len(self.pending) == 1:
            # the run ended on the row closing the last cycle: count that row in its peaks
            last = self.recent[-1] if self.recent else self.first
            assert last is not None
            self.rows[-1] = _one_cycle(last, self.rows[-1]["cycle"], self.period,
                                       reference_column(last), self.w1, self.w2, True)
        return pd.DataFrame(self.rows, columns=list(CYCLE_COLUMNS))

    @property
    def preview(self) -> pd.DataFrame:
        """The rows of the first cycle and of the last ``keep_last`` cycles (closing rows
        included), for the figures of a run too long to hold in memory."""
        parts = ([self.first] if self.first is not None else []) + self.recent
        if not parts:
            return self.pending.reset_index(drop=True)
        table = pd.concat(parts, ignore_index=True)
        return table.drop_duplicates(subset="time", keep="first").reset_index(drop=True)
