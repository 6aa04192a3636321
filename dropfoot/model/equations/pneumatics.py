"""Valves and PAM pressure: eqs. (7)-(8) with their corrections.

Pressure is gauge (0 = atmosphere) at every interface and absolute inside eq. (7), where the gas
law needs it. Valve 1 connects the PAM to the regulated supply ``p_c = p_atm + p_supply``,
valve 2 to atmosphere; each is driven by a PWM duty cycle in [0, 1].

Corrections (``docs/equations.md``):

* (8) as printed, ``-(p_a - p)(m3 u + m4 u²)`` *adds* air through the exhaust whenever
  ``p > p_a``: the sign is corrected. Whether the outflow is then linear in ``p - p_a`` (as
  printed) or, like the inflow term and orifice flow, its square root is a reading of the paper,
  the option ``exhaust_law`` (:func:`exhaust_flow`; docs/equations.md §8).
* (15) puts ``(m1 u + m2 u²)`` under the square root; in (8) it multiplies it. We use (8).
* ``k`` names both the heat-capacity ratio of (7) and the PAM shape factor of (2): here they are
  ``gamma_air`` and ``k_shape``.
* ``sqrt(p_c - p)`` has unbounded slope at ``p = p_c``: a regularised signed square root is used,
  which also lets air flow back out of an over-pressured PAM through an open inflate valve.

Bounds: the PAM pressure must stay in ``[0, p_supply]`` gauge even when the ankle compresses the
PAM (``v̇_p < 0`` heats and pressurises the gas). The hardware answer is a relief valve at
``p_supply`` and a tube that collapses rather than draw a vacuum; we model them as gates that
switch the volume-change term of (7) off within ``pressure_band`` of either bound. Valve flow
already vanishes at the bounds, so ``[p_atm, p_atm + p_supply]`` is invariant.
"""
from __future__ import annotations

from typing import Any

from dropfoot.model.backend import Ops
from dropfoot.model.equations.smooth import signed_sqrt, smooth_step01

__all__ = ["volume", "exhaust_flow", "mass_flow", "pressure_rate", "supply_absolute"]


def supply_absolute(p: Any) -> Any:
    """Absolute supply pressure ``p_c`` [Pa]."""
    return p.p_atm + p.p_supply


def volume(z: Any, p: Any) -> Any:
    """PAM volume ``v_p(z) = v0 + v1 z`` [m³] (linear form of Jouppila et al. 2010)."""
    return p.v0 + p.v1 * z


def exhaust_flow(u_exhaust: Any, p_abs: Any, p: Any, ops: Ops) -> Any:
    """Mass flow out of the PAM through the exhaust valve, eq. (8) sign-corrected [kg/s].

    ``exhaust_law`` selects the reading: 1 (default) ``(m3 u + m4 u²) s(p - p_a)`` with the
    regularised signed square root ``s`` of the inflow term; 0 ``(m3_linear u + m4_linear u²)
    (p - p_a)``, linear in the pressure difference as eq. (8) prints it. Both laws are evaluated
    (``ops.if_else``), so the option is a number every backend takes as an input.
    """
    u = u_exhaust
    drop = p_abs - p.p_atm
    root = (p.m3 * u + p.m4 * u * u) * signed_sqrt(drop, p.sqrt_eps, ops)
    linear = (p.m3_linear * u + p.m4_linear * u * u) * drop
    return ops.if_else(p.exhaust_law, root, linear)


def mass_flow(u_inflate: Any, u_exhaust: Any, p_abs: Any, p: Any, ops: Ops) -> Any:
    """Net mass flow into the PAM, eq. (8) corrected [kg/s]; ``p_abs`` is absolute [Pa]."""
    inflow = (p.m1 * u_inflate + p.m2 * u_inflate * u_inflate) * signed_sqrt(
        supply_absolute(p) - p_abs, p.sqrt_eps, ops)
    return inflow - exhaust_flow(u_exhaust, p_abs, p, ops)


def pressure_rate(p_abs: Any, u_inflate: Any, u_exhaust: Any, z: Any, z_dot: Any, p: Any,
                  ops: Ops) -> Any:
    """``dp/dt`` of eq. (7) [Pa/s] with the relief/collapse gates that keep ``p`` in bounds.

    Parameters
    ----------
    p_abs
        Absolute PAM pressure [Pa].
    u_inflate, u_exhaust
        Valve duty cycles [1].
    z, z_dot
        PAM contraction ``ε l0`` [m] and its rate [m/s].
    """
    v = volume(z, p)
    flow_term = p.gamma_air * p.r_air * p.t_air / v * mass_flow(u_inflate, u_exhaust, p_abs, p, ops)
    volume_term = -p_abs * p.gamma_air * p.v1 * z_dot / v
    rising = ops.fmax(volume_term, 0.0 * volume_term)
    falling = ops.fmin(volume_term, 0.0 * volume_term)
    below_relief = smooth_step01((supply_absolute(p) - p_abs) / p.pressure_band, ops)
    above_collapse = smooth_step01((p_abs - p.p_atm) / p.pressure_band, ops)
    return flow_term + rising * below_relief + falling * above_collapse
