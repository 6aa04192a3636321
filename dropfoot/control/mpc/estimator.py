"""Extended Kalman filter on the MPC's prediction model: the states the device cannot measure.

The orthosis measures the ankle angle and velocity (IMU) and the PAM pressure; the muscle's
activation, its rate and its fitness are not measured. The filter runs the same discrete model
as the MPC (:func:`~dropfoot.control.mpc.ocp.interval_function`: one sample of the plant with
the command that was applied over it) and its Jacobian, and corrects with the three
measurements (a linear measurement: ``θ``, ``θ̇`` and ``p_abs - p_atm``).

Fitness is a slow state: eq. (1) predicts it, a small random walk (``sigma_fitness`` per
sample) lets the filter correct a wrong initial guess while FES acts, and the estimate is
clamped to ``[f_min, 1]`` (activation to ``[0, 1]``, pressure to ``[p_atm, p_atm + p_supply]``)
after each update. Without stimulation fitness is unobservable: its variance grows and the
estimate follows eq. (1)'s recovery until FES acts again.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dropfoot.control.mpc.ocp import (
    ACTIVATION,
    FITNESS,
    N_X,
    PRESSURE,
    THETA,
    THETA_DOT,
)

__all__ = ["EkfSettings", "Ekf", "MEASURED"]

MEASURED = (THETA, THETA_DOT, PRESSURE)
"""States measured directly (pressure as gauge: ``p_abs - p_atm``)."""


@dataclass(frozen=True)
class EkfSettings:
    """Noise standard deviations (per sample) and the bounds of the estimate."""

    process: tuple[float, ...]
    """One per state (activation, activation rate, fitness, pressure, θ, θ̇)."""
    measurement: tuple[float, float, float]
    """θ [rad], θ̇ [rad/s], pressure [Pa]."""
    f_min: float
    p_atm: float
    p_supply: float

    @classmethod
    def from_parameters(cls, ctrl: Any, muscle: Any, pam: Any) -> "EkfSettings":
        """From the MPC's parameters and the model's muscle and PAM parameters."""
        return cls((ctrl.sigma_activation, ctrl.sigma_activation_rate, ctrl.sigma_fitness,
                    ctrl.sigma_pressure, ctrl.sigma_theta, ctrl.sigma_theta_dot),
                   (ctrl.noise_theta, ctrl.noise_theta_dot, ctrl.noise_pressure),
                   muscle.f_min, pam.p_atm, pam.p_supply)


class Ekf:
    """The filter's state ``x`` (physical units) and covariance ``P``.

    Parameters
    ----------
    interval
        ``(x, u, table, p) -> (x_next, A, B)`` (compiled or casadi).
    p
        The model's parameter vector.
    settings
        Noise and bounds.
    """

    def __init__(self, interval: Any, p: np.ndarray, settings: EkfSettings) -> None:
        self.interval, self.p, self.settings = interval, np.asarray(p), settings
        self.q = np.diag(np.square(settings.process))
        self.r = np.diag(np.square(settings.measurement))
        self.h = np.zeros((len(MEASURED), N_X))
        for row, state in enumerate(MEASURED):
            self.h[row, state] = 1.0
        self.x = np.zeros(N_X)
        self.cov = np.eye(N_X)

    def start(self, measured: np.ndarray, fitness_guess: float, sigma_fitness: float) -> None:
        """Initialise from the first measurement: the measured states as measured, a muscle
        at rest (activation 0) with the guessed fitness."""
        self.x = np.zeros(N_X)
        self.x[list(MEASURED)] = self._physical(measured)
        self.x[FITNESS] = fitness_guess
        std = np.array([1e-3, 1e-2, sigma_fitness, *[0.0] * 3])
        std[list(MEASURED)] = self.settings.measurement
        self.cov = np.diag(np.square(std))
        self._clamp()

    def _physical(self, measured: np.ndarray) -> np.ndarray:
        theta, theta_dot, gauge = measured
        return np.array([theta, theta_dot, gauge + self.settings.p_atm])

    def predict(self, u: np.ndarray, table: np.ndarray) -> None:
        """Propagate over one sample with the command ``u`` applied over it."""
        x_next, a, _ = self.interval(self.x, u, table, self.p)
        a = np.asarray(a)
        self.x = np.asarray(x_next).ravel()
        self.cov = a @ self.cov @ a.T + self.q
        self._clamp()

    def update(self, measured: np.ndarray) -> None:
        """Correct with ``(θ, θ̇, gauge pressure)``."""
        innovation = self._physical(measured) - self.h @ self.x
        s = self.h @ self.cov @ self.h.T + self.r
        gain = np.linalg.solve(s, self.h @ self.cov).T
        self.x = self.x + gain @ innovation
        joseph = np.eye(N_X) - gain @ self.h  # Joseph form: P stays symmetric positive
        self.cov = joseph @ self.cov @ joseph.T + gain @ self.r @ gain.T
        self._clamp()

    def _clamp(self) -> None:
        s = self.settings
        self.x[FITNESS] = min(max(self.x[FITNESS], s.f_min), 1.0)
        self.x[ACTIVATION] = min(max(self.x[ACTIVATION], 0.0), 1.0)
        self.x[PRESSURE] = min(max(self.x[PRESSURE], s.p_atm), s.p_atm + s.p_supply)
