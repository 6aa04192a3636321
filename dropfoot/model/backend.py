"""Numeric backends: one operations namespace per number type.

Every model equation takes an ``ops`` argument and calls ``ops.exp``, ``ops.if_else`` and so on,
never :mod:`math` or a Python ``if`` on a value. The same equation then evaluates

* on Python floats with :data:`MATH` (the FMUs' hot path: ~50x faster than numpy on scalars),
* on numpy arrays with :data:`NUMPY` (vectorised evaluation, plots, the reference simulator),
* on casadi ``SX``/``MX`` symbols with :func:`casadi_ops` (optimiser, MPC, identification).

CasADi pitfalls this avoids (see ``shared/STYLE.md``): ``math.exp(SX)`` silently gives nan,
``max(SX, 0)`` and ``if SX > 0`` raise, and writing an SX into a numpy array stores nan.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Callable

import numpy as np

__all__ = ["Ops", "MATH", "NUMPY", "casadi_ops", "ops_for"]


@dataclass(frozen=True)
class Ops:
    """Elementary operations of one numeric type."""

    name: str
    exp: Callable[[Any], Any]
    log: Callable[[Any], Any]
    sqrt: Callable[[Any], Any]
    tanh: Callable[[Any], Any]
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    tan: Callable[[Any], Any]
    arccos: Callable[[Any], Any]
    fabs: Callable[[Any], Any]
    fmax: Callable[[Any, Any], Any]
    fmin: Callable[[Any, Any], Any]
    if_else: Callable[[Any, Any, Any], Any]
    """``if_else(condition, value_if_true, value_if_false)``; both values are always evaluated."""


def _float_if_else(condition: Any, if_true: Any, if_false: Any) -> Any:
    return if_true if condition else if_false


MATH = Ops(
    name="math",
    exp=math.exp,
    log=math.log,
    sqrt=math.sqrt,
    tanh=math.tanh,
    sin=math.sin,
    cos=math.cos,
    tan=math.tan,
    arccos=math.acos,
    fabs=math.fabs,
    fmax=max,
    fmin=min,
    if_else=_float_if_else,
)

NUMPY = Ops(
    name="numpy",
    exp=np.exp,
    log=np.log,
    sqrt=np.sqrt,
    tanh=np.tanh,
    sin=np.sin,
    cos=np.cos,
    tan=np.tan,
    arccos=np.arccos,
    fabs=np.abs,
    fmax=np.maximum,
    fmin=np.minimum,
    if_else=np.where,
)


@lru_cache(maxsize=1)
def casadi_ops() -> Ops:
    """Return the casadi operations namespace (imports casadi on first use)."""
    import casadi as ca

    return Ops(
        name="casadi",
        exp=ca.exp,
        log=ca.log,
        sqrt=ca.sqrt,
        tanh=ca.tanh,
        sin=ca.sin,
        cos=ca.cos,
        tan=ca.tan,
        arccos=ca.acos,
        fabs=ca.fabs,
        fmax=ca.fmax,
        fmin=ca.fmin,
        if_else=lambda c, a, b: ca.if_else(c, a, b),
    )


def ops_for(*values: Any) -> Ops:
    """Pick the backend that can evaluate ``values``.

    Parameters
    ----------
    *values
        Numbers, numpy arrays or casadi expressions.

    Returns
    -------
    Ops
        :func:`casadi_ops` if any value is a casadi type, :data:`NUMPY` if any is an array,
        otherwise :data:`MATH`.
    """
    kinds = {type(v).__module__.split(".")[0] for v in values}
    if "casadi" in kinds:
        return casadi_ops()
    if any(isinstance(v, np.ndarray) for v in values):
        return NUMPY
    return MATH
