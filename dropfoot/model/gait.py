"""Gait reference: the normative sagittal ankle angle over one gait cycle (Figure 6).

The curve is Schwartz et al. (2008), typically developing children at self-selected speed,
dorsiflexion positive, every 2 % of the cycle starting at heel strike (``dropfoot/model/data/``). It
is interpolated linearly and periodically; the 0 % and 100 % samples differ by 0.2°, so both are
replaced by their mean to make the curve periodic.
"""
from __future__ import annotations

from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

__all__ = ["normative_curve", "reference_angle", "reference_rate", "contact_law", "contact_torque",
           "imu_noise"]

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


def contact_torque(cycle_time: float, theta: float, theta_dot: float, p) -> float:
    """Moment of ground contact on the foot [N.m]: stance only, zero in swing.

    Contact law: in stance the foot is on the ground and the shank rolls over it, so the ground
    imposes the ankle's stance kinematics. We model that as a stiff spring-damper that pulls the
    ankle onto the normative stance curve, ``k (θ_ref - θ) + b (θ̇_ref - θ̇)``. From toe-off on the
    foot is in the air (``0``), and without assistance it drops under gravity.
    """
    if cycle_time >= p.t_swing:
        return 0.0
    return contact_law(reference_angle(cycle_time, p.cycle_period),
                       reference_rate(cycle_time, p.cycle_period), theta, theta_dot, p)


def contact_law(theta_ref, theta_ref_rate, theta, theta_dot, p):
    """The stance moment ``k (θ_ref - θ) + b (θ̇_ref - θ̇)`` [N.m] given the reference and its slope.

    Arithmetic only, so it evaluates on floats, numpy arrays and casadi symbols alike (the
    compiled engine, :mod:`dropfoot.model.codegen`, builds its contact from it);
    :func:`contact_torque` is this in stance and zero in swing.
    """
    return (p.contact_stiffness * (theta_ref - theta)
            + p.contact_damping * (theta_ref_rate - theta_dot))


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
