"""The plant FMUs' fixed-substep integrator: classical RK4, written once over any backend.

The FMUs run it on floats (:data:`~dropfoot.model.backend.MATH`, the pure-Python path), and
:mod:`dropfoot.model.rk4_codegen` runs the very same functions on casadi symbols to generate the
C code that the FMUs carry compiled. Only arithmetic operators and the subsystem's own ``ops``
functions are used, so the two paths perform the same floating-point operations in the same
order (the generated code agrees to round-off: ``tests/model/test_rk4_codegen.py``).
"""
from __future__ import annotations

from typing import Any, Callable, Sequence

from dropfoot.model.backend import MATH, Ops
from dropfoot.model.subsystems import Subsystem

__all__ = ["rk4_step", "rk4_step_timed", "ramp_substep", "integrate", "GENERATED_CHUNK",
           "generated_name"]

GENERATED_CHUNK = 8
"""Most substeps one call of the generated integrator takes (:mod:`dropfoot.model.rk4_codegen`);
a 1 ms step at the default ``max_substep`` needs 1, a 5 ms step 5."""


def generated_name(sub: Subsystem) -> str:
    """C symbol of the generated integrator of ``sub`` (``dropfoot_ankle_rk4``), also the stem
    of its library in an FMU."""
    return f"dropfoot_{sub.name}_rk4"


def rk4_step(f: Callable[[Sequence[Any]], list], x: Sequence[Any], dt: Any) -> list:
    """One classical Runge-Kutta step of ``dx/dt = f(x)`` (inputs held constant by ``f``)."""
    k1 = f(x)
    k2 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k1)])
    k3 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k2)])
    k4 = f([xi + dt * ki for xi, ki in zip(x, k3)])
    return [xi + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]


def rk4_step_timed(f: Callable[[Sequence[Any], Any], list], x: Sequence[Any], dt: Any) -> list:
    """One classical Runge-Kutta step of ``dx/dt = f(x, τ)``, τ the time since the step start
    (0, dt/2, dt/2, dt at the four stages): for inputs that vary over the step."""
    k1 = f(x, 0.0)
    k2 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k1)], 0.5 * dt)
    k3 = f([xi + 0.5 * dt * ki for xi, ki in zip(x, k2)], 0.5 * dt)
    k4 = f([xi + dt * ki for xi, ki in zip(x, k3)], dt)
    return [xi + dt / 6.0 * (a + 2.0 * b + 2.0 * c + d)
            for xi, a, b, c, d in zip(x, k1, k2, k3, k4)]


def ramp_substep(sub: Subsystem, x: Sequence[Any], tau: Any, u0: Sequence[Any],
                 du: Sequence[Any], p: Any, dt: Any, ops: Ops) -> list:
    """One projected RK4 substep of ``sub`` with the inputs ``u0 + du·t`` (``t`` since the start
    of the communication step).

    Parameters
    ----------
    sub
        The subsystem (its ``derivatives`` and ``project``).
    x
        State at the start of the substep.
    tau
        Time of the substep's start since the communication step's start [s].
    u0, du
        Inputs at the step start and their rates (input units, per second).
    p
        Parameter namespace (floats, or casadi symbols).
    dt
        Substep length [s].
    ops
        Backend of ``x``, ``u0``, ``du``, ``p`` and ``dt``.

    Returns
    -------
    list
        The state after the substep, projected onto the subsystem's invariant set.
    """
    def rhs(xs: Sequence[Any], offset: Any) -> list:
        t = tau + offset
        return sub.derivatives(xs, [a + b * t for a, b in zip(u0, du)], p, ops)

    return sub.project(rk4_step_timed(rhs, x, dt), p, ops)


def integrate(sub: Subsystem, x: Sequence[float], u0: Sequence[float],
              du: Sequence[float] | None, p: Any, dt: float, n: int,
              ops: Ops = MATH) -> list:
    """``n`` projected RK4 substeps of ``dt`` from ``x``: the FMUs' pure-Python path.

    ``du`` None holds the inputs at ``u0`` (a cheaper step that skips the ramp arithmetic; it
    gives the ramped step's numbers with ``du = 0``). Otherwise substep ``k`` starts at
    ``τ = dt + dt + ...`` (``k`` additions, the accumulation the generated code repeats).
    """
    if du is None:
        def rhs(xs: Sequence[Any]) -> list:
            return sub.derivatives(xs, u0, p, ops)
        for _ in range(n):
            x = sub.project(rk4_step(rhs, x, dt), p, ops)
        return list(x)
    tau = 0.0
    for _ in range(n):
        x = ramp_substep(sub, x, tau, u0, du, p, dt, ops)
        tau += dt
    return list(x)
