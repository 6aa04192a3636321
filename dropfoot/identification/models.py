"""The model side of each identification test, over the shared equations.

Nothing here re-writes an equation of the paper: recruitment, fatigue, activation, FES torque,
passive/gravity/dissipative moments, PAM force and moment arm, valve flow and volume are the
functions of :mod:`dropfoot.model.equations` (evaluated on numpy arrays), and the one ODE that
needs integrating with its state (the free foot of ``irc_free``) is integrated with the model's
RK4 over :data:`~dropfoot.model.subsystems.ANKLE_SUBSYSTEM`.

What makes the fits fast is structure, not a second model:

* eq. (1) is linear in the fitness under a recruitment held over a sample interval, so it is
  advanced exactly (:func:`fitness_series`, from ``fatigue_drive``/``fatigue_decay``);
* ``G(s)`` is linear: its state-space matrices are read off ``activation_acceleration`` (exact,
  it is linear) and discretised with a first-order hold (:func:`activation_series`).

Parameter values travel as ``{component: {name: value}}`` (``muscle``, ``pam_valve``,
``ankle``), overrides of the tables of :mod:`dropfoot.model.parameters`.
"""
from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Mapping

import numpy as np
from scipy import optimize, signal

from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import ankle, muscle, pneumatics
from dropfoot.model.parameters import ANKLE, MUSCLE, PAM_VALVE, make_params
from dropfoot.model.rk4 import integrate
from dropfoot.model.subsystems import ANKLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM

__all__ = ["Values", "namespaces", "smooth_motion", "uniform", "recruitment_series",
           "fitness_series", "activation_series", "fes_response", "rig_torque",
           "hanging_angle", "free_foot_angle", "pam_torque", "valve_mass_flow", "pam_volume"]

Values = Mapping[str, Mapping[str, float]]
"""``{component: {name: value}}``: overrides of the parameter tables."""

TABLES = {"muscle": MUSCLE, "pam_valve": PAM_VALVE, "ankle": ANKLE}


def namespaces(values: Values) -> dict[str, SimpleNamespace]:
    """The equations' parameter namespaces of ``values`` (defaults for what it leaves out).

    Ranges are not checked here: a fit keeps its values inside bounds of its own.
    """
    return {c: make_params(t, {k: v for k, v in values.get(c, {}).items()
                               if any(p.name == k for p in t)}, check=False)
            for c, t in TABLES.items()}


def uniform(t: np.ndarray, rtol: float = 1e-3) -> bool:
    """Whether the samples ``t`` are equally spaced (to ``rtol`` of the mean step)."""
    if t.size < 3:
        return True
    dt = np.diff(t)
    return bool(np.max(np.abs(dt - dt.mean())) <= rtol * dt.mean())


MOTION_CUTOFF = 3.5
"""Cut-off [Hz] of the zero-phase low-pass filter applied to a measured motion before it is
differentiated: above the rig's motion (<= 2.1 Hz in the clinic's protocol), below most of the
IMU's white noise. A 4th-order Butterworth run forwards and backwards is flat in its pass band
(2 % down at 2.1 Hz). The IMU noise left in the band still biases the inertia (errors in
variables: the noise enters the stiffness term and, differentiated, the inertia term): about
+-15 % in the clinic, docs/identification.md."""


def smooth_motion(t: np.ndarray, theta: np.ndarray, cutoff: float = MOTION_CUTOFF
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle, rate and acceleration of a measured motion, low-pass filtered (zero phase).

    The IMU's angle is noisy (+-1.8 deg): differentiating it twice needs smoothing. Unequal
    sampling is resampled onto the mean step first.
    """
    if not uniform(t):
        grid = np.linspace(t[0], t[-1], t.size)
        parts = smooth_motion(grid, np.interp(grid, t, theta), cutoff)
        return tuple(np.interp(t, grid, x) for x in parts)  # type: ignore[return-value]
    dt = float((t[-1] - t[0]) / (t.size - 1))
    if t.size < 16 or cutoff >= 0.5 / dt:  # too short to filter, or nothing to cut
        smooth = theta
    else:
        sos = signal.butter(4, cutoff, fs=1.0 / dt, output="sos")
        smooth = signal.sosfiltfilt(sos, theta)
    rate = np.gradient(smooth, dt)
    return smooth, rate, np.gradient(rate, dt)


def recruitment_series(u: np.ndarray, pm: SimpleNamespace) -> np.ndarray:
    """``w = h_IRC(u)`` sample by sample."""
    return np.asarray(muscle.recruitment(np.asarray(u, dtype=float), pm, NUMPY))


def fitness_series(t: np.ndarray, w: np.ndarray, pm: SimpleNamespace) -> np.ndarray:
    """Fitness ``f_it`` of eq. (1) from rest (``fitness_start``) under the recruitment ``w``.

    Over each sample interval ``w`` is held at the interval's mean, under which eq. (1) is
    linear, ``df/dt = drive - decay f``: advanced exactly, so any sample step is stable.
    """
    w_mid = 0.5 * (w[1:] + w[:-1])
    decay = np.asarray(muscle.fatigue_decay(w_mid, pm)) * np.ones_like(w_mid)
    steady = np.asarray(muscle.fatigue_drive(w_mid, pm)) * np.ones_like(w_mid) / decay
    keep = np.exp(-decay * np.diff(t))
    out = np.empty(t.size)
    f = float(pm.fitness_start)
    out[0] = f
    for k, (fs, e) in enumerate(zip(steady.tolist(), keep.tolist()), start=1):
        f = fs + (f - fs) * e
        out[k] = f
    return out


def _activation_matrices(pm: SimpleNamespace) -> tuple[np.ndarray, ...]:
    """State-space ``(A, B, C, D)`` of ``G(s)``, read off ``activation_acceleration`` (linear)."""
    c_a = muscle.activation_acceleration(1.0, 0.0, 0.0, pm)
    c_r = muscle.activation_acceleration(0.0, 1.0, 0.0, pm)
    c_w = muscle.activation_acceleration(0.0, 0.0, 1.0, pm)
    return (np.array([[0.0, 1.0], [c_a, c_r]]), np.array([[0.0], [c_w]]),
            np.array([[1.0, 0.0]]), np.array([[0.0]]))


def activation_series(t: np.ndarray, wf: np.ndarray, pm: SimpleNamespace) -> np.ndarray:
    """Activation ``a = G(s) w_f`` from rest, the input linear between samples (first-order
    hold, as the clinic's ramped inputs); unequal sampling is resampled to the mean step."""
    if not uniform(t):
        grid = np.linspace(t[0], t[-1], t.size)
        return np.interp(t, grid, activation_series(grid, np.interp(grid, t, wf), pm))
    if t.size < 2:
        return np.zeros_like(wf)
    dt = float((t[-1] - t[0]) / (t.size - 1))
    ad, bd, cd, dd, _ = signal.cont2discrete(_activation_matrices(pm), dt, method="foh")
    b, a = signal.ss2tf(ad, bd, cd, dd)
    return signal.lfilter(b[0], a, wf)


def fes_response(t: np.ndarray, u: np.ndarray, pm: SimpleNamespace
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Activation and fitness of one trial from rest under the pulse widths ``u``."""
    w = recruitment_series(u, pm)
    fitness = fitness_series(t, w, pm)
    return activation_series(t, fitness * w, pm), fitness


def fes_torque(activation: np.ndarray, theta: np.ndarray | float, theta_dot: np.ndarray | float,
               pm: SimpleNamespace) -> np.ndarray:
    """The TA's dorsiflexing torque (eq. 14 times the activation)."""
    return np.asarray(muscle.fes_torque(activation, theta, theta_dot, pm, NUMPY))


def rig_torque(theta, theta_dot, theta_ddot, actuator, pa: SimpleNamespace) -> np.ndarray:
    """What the foot exerts on the rig, ``-h``, when the rig imposes the motion.

    Eq. (9) solved for the handle's torque ``h``: ``I θ̈ = actuator + h + moments``, so
    ``-h = I (θ̈_free - θ̈)`` with ``θ̈_free`` the model's acceleration without the handle.
    """
    free = ankle.angular_acceleration(theta, theta_dot, actuator, pa, NUMPY)
    return pa.inertia * (free - theta_ddot)


def hanging_angle(pa: SimpleNamespace) -> float:
    """The angle at which a relaxed foot hangs (passive and gravity moments balance)."""
    def moment(theta: float) -> float:
        return ankle.passive_moment(theta, pa, MATH) + ankle.gravity_moment(theta, pa, MATH)
    try:
        return float(optimize.brentq(moment, -1.4, 1.2))
    except ValueError:  # no sign change: the nearest end
        return -1.4 if abs(moment(-1.4)) < abs(moment(1.2)) else 1.2


def free_foot_angle(t: np.ndarray, torque: np.ndarray, pa: SimpleNamespace,
                    max_substep: float = 2.5e-3) -> np.ndarray:
    """The angle of a foot hanging free (no handle, no ground) under an actuator torque.

    Starts at rest at :func:`hanging_angle`; the torque moves linearly between samples. RK4 of
    :data:`ANKLE_SUBSYSTEM` (the model's integrator), ``ceil(dt / max_substep)`` substeps per
    sample interval.
    """
    x = [hanging_angle(pa), 0.0]
    out = np.empty(t.size)
    out[0] = x[0]
    zeros = [0.0] * 5
    for k in range(1, t.size):
        dt = float(t[k] - t[k - 1])
        n = max(1, math.ceil(dt / max_substep))
        u0 = [float(torque[k - 1]), 0.0] + zeros
        du = [float(torque[k] - torque[k - 1]) / dt, 0.0] + zeros
        x = integrate(ANKLE_SUBSYSTEM, x, u0, du, pa, dt / n, n, MATH)
        out[k] = x[0]
    return out


def pam_torque(theta, theta_dot, pressure, pp: SimpleNamespace) -> np.ndarray:
    """The PAM's dorsiflexing torque at gauge ``pressure`` [Pa] (the subsystem's output)."""
    x = [np.asarray(pressure, dtype=float) + pp.p_atm]
    u = [0.0, 0.0, np.asarray(theta, dtype=float), np.asarray(theta_dot, dtype=float)]
    return np.asarray(PAM_VALVE_SUBSYSTEM.output(x, u, pp, NUMPY)[2])


def valve_mass_flow(u_inflate, u_exhaust, pressure, pp: SimpleNamespace) -> np.ndarray:
    """Net mass flow into the PAM, eq. (8) corrected, at gauge ``pressure`` [Pa]."""
    return np.asarray(pneumatics.mass_flow(np.asarray(u_inflate, dtype=float),
                                           np.asarray(u_exhaust, dtype=float),
                                           np.asarray(pressure, dtype=float) + pp.p_atm,
                                           pp, NUMPY))


def pam_volume(z, pp: SimpleNamespace) -> np.ndarray:
    """PAM volume ``v_p(z)`` [m³]."""
    return np.asarray(pneumatics.volume(np.asarray(z, dtype=float), pp))
