"""Performance measures of the paper: eqs. (22), (23) and the cost J of eqs. (17)/(20).

The cost is computed in the paper's units (θ in degrees, p in kPa, t in s) so that our numbers are
comparable with its J = 606 and the weights w1 = 5.4e4, w2 = 1.35e-3 (§4.3; with kPa the fatigue
and pressure terms are of similar size, as the paper says they were chosen to be).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["model_accuracy", "tracking_accuracy", "CostTerms", "cycle_cost", "W1", "W2"]

W1 = 5.4e4
"""Fatigue weight of eq. (20) (§4.3)."""
W2 = 1.35e-3
"""Pressure weight of eq. (20) (§4.3), with p in kPa."""


def _norm(x: np.ndarray) -> float:
    return float(np.sqrt(np.sum(np.square(x))))


def model_accuracy(theta: np.ndarray, theta_model: np.ndarray) -> float:
    """Eq. (22): ``100 (1 - ||θ - θ̂|| / ||θ - mean(θ)||)`` [%]; nan when θ is constant."""
    theta, theta_model = np.asarray(theta, float), np.asarray(theta_model, float)
    spread = _norm(theta - theta.mean())
    if spread == 0.0:
        return float("nan")
    return 100.0 * (1.0 - _norm(theta - theta_model) / spread)


def tracking_accuracy(theta_out: np.ndarray, theta_ref: np.ndarray, theta_base: float,
                      floor: float = 1e-9) -> float:
    """Eq. (23): ``100 (1 - ||θ_out - θ_ref|| / ||θ_out - θ_base||)`` [%] over the swing phase.

    ``theta_base`` is the angle at swing onset. The denominator is guarded by ``floor`` (same
    unit as θ): a foot that never leaves its swing-onset angle has a vanishing denominator, and
    unless it is also on the reference the accuracy is then hugely negative rather than a
    division by zero.
    """
    theta_out, theta_ref = np.asarray(theta_out, float), np.asarray(theta_ref, float)
    error = _norm(theta_out - theta_ref)
    spread = max(_norm(theta_out - theta_base), floor)
    return 100.0 * (1.0 - error / spread)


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
