"""Extended Kalman filter on the MPC's prediction model: the states the device cannot measure.

The orthosis measures the ankle angle and velocity (IMU) and the PAM pressure; the muscle's
activation, its rate and its fitness are not measured. The filter runs the same discrete model
as the MPC (:func:`~dropfoot.control.mpc.ocp.estimator_interval_function`: one sample of the
plant with the commands that acted over it) and its Jacobian, and corrects with the three
measurements (a linear measurement: ``θ``, ``θ̇`` and ``p_abs - p_atm``).

Fitness is a slow state: eq. (1) predicts it, a small random walk (``sigma_fitness`` per
sample) lets the filter correct a wrong initial guess while FES acts. Without stimulation
fitness is unobservable: its variance grows and the estimate follows eq. (1)'s recovery until
FES acts again.

Innovation gate
    A measurement the model cannot explain (its normalised innovation squared, ``ν' S⁻¹ ν``,
    past ``innovation_gate``) does not correct the unmeasured states: the measured ones
    restart from it, their covariance that of the measurement and uncorrelated with the rest,
    and activation and fitness keep their prediction (:attr:`Ekf.restarts` counts them). Before
    a cycle the foot may be held: the virtual patient stands for the IMUs' calibration while
    the runtime already calls the controller, so the filter's angle sat 0.14 rad below the
    measured one (its model lets the free foot drop). That bias, still decaying at the first
    burst of FES, was read as fatigue: one 75 us pulse took a rested muscle's estimate to 0.82
    (HIL at real time, docs/mpc.md). The gate looks at ``S``, which carries the fitness
    uncertainty while the muscle is active, so a burst on a muscle weaker than guessed stays
    within it and is learned from.

Bounds
    After each step the filter's own state is kept in ``[f_min, fitness_max]`` (activation in
    ``[0, 1]``, pressure in ``[p_atm, p_atm + p_supply]``). What it hands on
    (:attr:`Ekf.estimate`, the MPC's start, the FMU's outputs) has fitness in ``[f_min, 1]``.
    The filter's own bound lies above 1 (``fitness_max``, default 1.5) because a clamp at 1
    rectifies: a model error that makes the muscle look stronger for one sample and weaker
    for the next (a command acting a few ms off its model's instant) is cut where it points
    past 1 and kept where it points back, so the estimate ratchets down while the muscle is
    rested. With the bound at 1, a command acting 2 ms early or late left a rested muscle
    estimated at 0.97, where the fatigue cost-to-go gives up the FES (docs/mpc.md). Above 1,
    eq. (1)'s recovery term pulls the estimate back toward 1.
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
    fitness_max: float = 1.0
    """Upper bound of the filter's own fitness (what it hands on is at most 1)."""
    innovation_gate: float = 0.0
    """Bound of the normalised innovation squared past which the measured states restart
    (0: never)."""

    @classmethod
    def from_parameters(cls, ctrl: Any, muscle: Any, pam: Any) -> "EkfSettings":
        """From the MPC's parameters and the model's muscle and PAM parameters."""
        return cls((ctrl.sigma_activation, ctrl.sigma_activation_rate, ctrl.sigma_fitness,
                    ctrl.sigma_pressure, ctrl.sigma_theta, ctrl.sigma_theta_dot),
                   (ctrl.noise_theta, ctrl.noise_theta_dot, ctrl.noise_pressure),
                   muscle.f_min, pam.p_atm, pam.p_supply, ctrl.fitness_max,
                   ctrl.innovation_gate)


class Ekf:
    """The filter's state ``x`` (physical units) and covariance ``P``.

    Parameters
    ----------
    interval
        ``(x, U, table, p) -> (x_next, A)``, a command per RK4 step
        (:func:`~dropfoot.control.mpc.ocp.estimator_interval_function`, compiled or casadi).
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
        self.restarts = 0
        """Measurements past the innovation gate (the measured states restarted)."""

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

    def predict(self, commands: np.ndarray, table: np.ndarray) -> None:
        """Propagate over one sample: ``commands`` ``(n_u, M)`` are the command acting over
        each RK4 step of the step ``table`` ``(4, M)`` (the previous one while it was still in
        flight, then the new one)."""
        x_next, a = self.interval(self.x, commands, table, self.p)
        a = np.asarray(a)
        self.x = np.asarray(x_next).ravel()
        self.cov = a @ self.cov @ a.T + self.q
        self._clamp()

    def predicted(self, commands: np.ndarray, table: np.ndarray) -> np.ndarray:
        """The :attr:`estimate` carried over a step ``table`` with its ``commands`` (as in
        :meth:`predict`); the filter's own state is left as it is."""
        x_next, _ = self.interval(self.x, commands, table, self.p)
        return self._bounded(np.asarray(x_next).ravel(), 1.0)

    @property
    def estimate(self) -> np.ndarray:
        """The state estimate within the physical bounds (fitness at most 1)."""
        return self._bounded(self.x, 1.0)

    def update(self, measured: np.ndarray) -> bool:
        """Correct with ``(θ, θ̇, gauge pressure)``; False when the measurement was past the
        innovation gate and the measured states restarted from it instead (module
        docstring)."""
        z = self._physical(measured)
        innovation = z - self.h @ self.x
        s = self.h @ self.cov @ self.h.T + self.r
        gate = self.settings.innovation_gate
        if gate > 0.0 and float(innovation @ np.linalg.solve(s, innovation)) > gate:
            self._restart_measured(z)
            return False
        gain = np.linalg.solve(s, self.h @ self.cov).T
        self.x = self.x + gain @ innovation
        joseph = np.eye(N_X) - gain @ self.h  # Joseph form: P stays symmetric positive
        self.cov = joseph @ self.cov @ joseph.T + gain @ self.r @ gain.T
        self._clamp()
        return True

    def _restart_measured(self, z: np.ndarray) -> None:
        """The measured states from the measurement ``z`` (physical units), their covariance
        the measurement's, uncorrelated with the unmeasured states, which keep theirs."""
        measured = list(MEASURED)
        self.x[measured] = z
        self.cov[measured, :] = 0.0
        self.cov[:, measured] = 0.0
        self.cov[np.ix_(measured, measured)] = self.r
        self.restarts += 1
        self._clamp()

    def _clamp(self) -> None:
        self.x = self._bounded(self.x, self.settings.fitness_max)

    def _bounded(self, x: np.ndarray, fitness_max: float) -> np.ndarray:
        s = self.settings
        x = x.copy()
        x[FITNESS] = min(max(x[FITNESS], s.f_min), fitness_max)
        x[ACTIVATION] = min(max(x[ACTIVATION], 0.0), 1.0)
        x[PRESSURE] = min(max(x[PRESSURE], s.p_atm), s.p_atm + s.p_supply)
        return x
