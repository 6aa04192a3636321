"""Fixed-substep explicit integration used inside the FMUs."""
from __future__ import annotations

import math
from typing import Callable, Sequence

__all__ = ["substeps", "rk4_step", "rk4_step_timed"]


def substeps(step: float, max_substep: float) -> int:
    """Number of equal substeps no longer than ``max_substep`` that cover ``step``."""
    return max(1, math.ceil(step / max_substep - 1e-9))


def rk4_step(f: Callable[[Sequence[float]], list], x: Sequence[float], dt: float) -> list:
    """One classical Runge-Kutta step of ``dx/dt = f(x)`` (inputs held constant by ``f``)."""
    k1 = f(x)
    k2 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k1)])
    k3 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k2)])
    k4 = f([xi + dt * ki for xi, ki in zip(x, k3)])
    return [xi + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]


def rk4_step_timed(f: Callable[[Sequence[float], float], list], x: Sequence[float],
                   dt: float) -> list:
    """One classical Runge-Kutta step of ``dx/dt = f(x, τ)``, τ the time since the step start
    (0, dt/2, dt/2, dt at the four stages): for inputs that vary over the step."""
    k1 = f(x, 0.0)
    k2 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k1)], 0.5 * dt)
    k3 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k2)], 0.5 * dt)
    k4 = f([xi + dt * ki for xi, ki in zip(x, k3)], dt)
    return [xi + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]
