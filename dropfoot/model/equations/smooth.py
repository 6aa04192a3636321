"""Smooth replacements for the discontinuous functions in the paper's equations.

``sgn`` (friction in eqs. 4, 9) is discontinuous and ``sqrt(p_c - p)`` (eq. 8) has unbounded slope
at ``p = p_c``. Fixed-step integrators, tight-tolerance reference solutions and the MPC's
derivatives all need bounded slopes, so every consumer uses these forms and no other.
All functions take the operations namespace ``ops`` (see :mod:`dropfoot.model.backend`).
"""
from __future__ import annotations

from typing import Any

from dropfoot.model.backend import Ops

__all__ = ["smooth_sign", "signed_sqrt", "smooth_pos", "smooth_ramp01", "smooth_step01"]


def smooth_sign(x: Any, width: Any, ops: Ops) -> Any:
    """``sgn(x)`` regularised as ``tanh(x / width)``; exact in the limit ``width -> 0``."""
    return ops.tanh(x / width)


def signed_sqrt(x: Any, width: Any, ops: Ops) -> Any:
    """``sgn(x) * sqrt(|x|)`` with a finite slope ``1/sqrt(width)`` at ``x = 0``.

    ``x / (x**2 + width**2)**(1/4)``: odd, monotone, and within 1 % of the exact value for
    ``|x| > 7 width``.
    """
    return x / ops.sqrt(ops.sqrt(x * x + width * width))


def smooth_pos(x: Any, width: Any, ops: Ops) -> Any:
    """``max(x, 0)``, continuously differentiable, exact outside ``0 < x < width``.

    Zero for ``x <= 0``, ``x`` for ``x >= width``, and the cubic ``2x²/w - x³/w²`` between
    (value and slope match at both ends, and it never exceeds ``x``).
    """
    inner = 2.0 * x * x / width - x * x * x / (width * width)
    return ops.if_else(x <= 0, 0.0 * x, ops.if_else(x >= width, x, inner))


def smooth_ramp01(x: Any, width: Any, ops: Ops) -> Any:
    """Piecewise-linear saturation ``min(max(x, 0), 1)`` with C1 corners of ``width`` (< 0.5).

    Exactly 0 for ``x <= 0``, exactly ``x`` on ``[width, 1 - width]`` and exactly 1 for
    ``x >= 1``; monotone and never outside [0, 1]. The upper corner mirrors the lower one
    (``1 - smooth_pos(1 - x)``): subtracting a second lower corner instead would overshoot 1.
    """
    lower = smooth_pos(x, width, ops)
    upper = 1.0 - smooth_pos(1.0 - x, width, ops)
    return ops.if_else(x <= 0.5, lower, upper)


def smooth_step01(s: Any, ops: Ops) -> Any:
    """C1 step from 0 (``s <= 0``) to 1 (``s >= 1``): ``3s² - 2s³`` in between."""
    c = ops.fmin(ops.fmax(s, 0.0 * s), 1.0 + 0.0 * s)
    return c * c * (3.0 - 2.0 * c)
