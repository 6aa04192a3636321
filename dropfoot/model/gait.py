"""Gait reference: the normative sagittal ankle angle over one gait cycle (Figure 6), and the
ground contact built on it (:func:`contact_law`, :func:`contact_inputs`).

The curve is Schwartz et al. (2008), typically developing children at self-selected speed,
dorsiflexion positive, every 2 % of the cycle starting at heel strike (``dropfoot/model/data/``). It
is interpolated linearly and periodically; the 0 % and 100 % samples differ by 0.2°, so both are
replaced by their mean to make the curve periodic.
"""
from __future__ import annotations

from functools import lru_cache
from importlib import resources
from typing import Any, NamedTuple

import numpy as np

__all__ = ["normative_curve", "reference_angle", "reference_rate", "ContactGains", "contact_law",
           "contact_inputs", "contact_torque", "imu_noise"]

_CURVE_FILE = "schwartz2008_free_ankle_sagittal.csv"


@lru_cache(maxsize=1)
def normative_curve() -> tuple[np.ndarray, np.ndarray]:
    """Cycle fraction (0..1) and mean ankle angle [rad] of the normative curve, made periodic."""
    text = resources.files("dropfoot.model.data").joinpath(_CURVE_FILE).read_text(encoding="utf-8")
    rows = [line.split(",") for line in text.splitlines()
            if line and not line.startswith("#") and not line.startswith("pct")]
    pct = np.array([float(r[0]) for r in rows])
    deg = np.array([float(r[1]) for r in rows])
    deg[0] = deg[-1] = 0.5 * (deg[0] + deg[-1])
    return pct / 100.0, np.radians(deg)


def _float_if_scalar(value: Any) -> Any:
    return float(value) if np.ndim(value) == 0 else value


def reference_angle(cycle_time: Any, cycle_period: float) -> Any:
    """Normative ankle angle [rad] at ``cycle_time`` [s] into a cycle of ``cycle_period`` [s]
    (a float, or an array for an array of times)."""
    fraction, angle = normative_curve()
    phase = (cycle_time / cycle_period) % 1.0
    return _float_if_scalar(np.interp(phase, fraction, angle))


def reference_rate(cycle_time: Any, cycle_period: float) -> Any:
    """Slope [rad/s] of the interpolated normative curve at ``cycle_time``: that of the segment
    between two nodes the time lies in (a float, or an array for an array of times)."""
    fraction, angle = normative_curve()
    phase = (cycle_time / cycle_period) % 1.0
    k = np.minimum(np.searchsorted(fraction, phase, side="right") - 1, len(fraction) - 2)
    return _float_if_scalar((angle[k + 1] - angle[k])
                            / ((fraction[k + 1] - fraction[k]) * cycle_period))


class ContactGains(NamedTuple):
    """Stiffness [N.m/rad] and damping [N.m.s/rad] of the ground contact acting now, under the
    attribute names :func:`contact_law` reads (a gait parameter namespace has them too)."""

    contact_stiffness: Any
    contact_damping: Any


def contact_law(theta_ref, theta_ref_rate, theta, theta_dot, p):
    """The stance moment ``k (θ_ref - θ) + b (θ̇_ref - θ̇)`` [N.m] given the reference and its slope.

    ``p`` gives ``contact_stiffness`` k and ``contact_damping`` b: the gait's parameters, or the
    :class:`ContactGains` the ankle receives as inputs (zero in swing). Arithmetic only, so it
    evaluates on floats, numpy arrays and casadi symbols alike; the ankle
    (:data:`dropfoot.model.subsystems.ANKLE_SUBSYSTEM`) and the compiled engine
    (:mod:`dropfoot.model.codegen`) evaluate the ground contact through it and nothing else.
    """
    return (p.contact_stiffness * (theta_ref - theta)
            + p.contact_damping * (theta_ref_rate - theta_dot))


def contact_inputs(cycle_time: Any, p: Any) -> tuple[Any, Any, Any, Any]:
    """What the ground gives :func:`contact_law` at ``cycle_time`` [s] of a periodic gait.

    Contact law: in stance the foot is on the ground and the shank rolls over it, so the ground
    imposes the ankle's stance kinematics. We model that as a stiff spring-damper that pulls the
    ankle onto the normative stance curve. From toe-off on the foot is in the air: stiffness and
    damping are zero, and without assistance the foot drops under gravity.

    Returns
    -------
    tuple
        ``(θ_ref [rad], θ̇_ref [rad/s], stiffness [N.m/rad], damping [N.m.s/rad])``: the
        normative angle and its slope (:func:`reference_angle`, :func:`reference_rate`), and
        the gait's ``contact_stiffness`` and ``contact_damping`` in stance, 0 in swing; floats,
        or arrays for an array of times. The order of the ankle's contact inputs
        (:data:`dropfoot.model.plant.CONTACT_COMMANDS`).
    """
    stance = np.less(cycle_time, p.t_swing)
    return (reference_angle(cycle_time, p.cycle_period),
            reference_rate(cycle_time, p.cycle_period),
            _float_if_scalar(np.where(stance, p.contact_stiffness, 0.0)),
            _float_if_scalar(np.where(stance, p.contact_damping, 0.0)))


def contact_torque(cycle_time: float, theta: float, theta_dot: float, p: Any) -> float:
    """Moment of ground contact on the foot [N.m] at ``cycle_time`` for an ankle at ``theta``,
    ``theta_dot``: :func:`contact_law` of :func:`contact_inputs` (zero in swing)."""
    angle, rate, stiffness, damping = contact_inputs(cycle_time, p)
    return contact_law(angle, rate, theta, theta_dot, ContactGains(stiffness, damping))


_MASK64 = (1 << 64) - 1


def imu_noise(seed: int, sample: int, amplitude: float) -> float:
    """Uniform noise in ``[-amplitude, amplitude]`` for sample ``sample`` of stream ``seed``.

    Counter-based (SplitMix64 of seed and sample index), so a run is reproducible and a rolled
    back FMU replays the same noise without saving a generator state.
    """
    z = (seed * 0x9E3779B97F4A7C15 + (sample + 1) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    z ^= z >> 31
    return amplitude * (2.0 * (z / float(_MASK64)) - 1.0)
