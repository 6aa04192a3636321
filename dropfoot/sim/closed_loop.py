"""Closed-loop ground truth: the monolithic plant under a controller law and the gait environment.

The same law (:func:`dropfoot.control.laws.controller_sample`) that the controller FMUs run is
sampled every ``sample_period`` and held; the ground contact of the periodic gait environment is
evaluated continuously inside the ODE: the gait's contact inputs
(:func:`dropfoot.model.gait.contact_inputs`) are functions of time, and the ankle's derivatives
apply the contact law to them at every instant. A co-simulation of the FMUs with the same
settings must converge to this as its macro step shrinks.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from dropfoot.control.laws import (
    CONTROLLER_LAWS,
    controller_consistency,
    controller_sample,
)
from dropfoot.control.pid import PidState
from dropfoot.model.gait import contact_inputs, reference_angle
from dropfoot.model.gait_environment import periodic_position
from dropfoot.model.parameters import GAIT, ParameterError, make_params
from dropfoot.sim.reference import (
    PlantControl,
    SimulationResult,
    plant_params,
    simulate_plant,
)

__all__ = ["reference_closed_loop"]


def reference_closed_loop(controller: str, cycles: float, *,
                          plant: Mapping[str, Mapping[str, float]] | None = None,
                          gait: Mapping[str, float] | None = None,
                          controller_params: Mapping[str, float] | None = None,
                          output_interval: float = 5e-3, rtol: float = 1e-8,
                          atol: float = 1e-8) -> SimulationResult:
    """Simulate ``cycles`` periodic gait cycles of the plant under one of the controllers.

    Parameters
    ----------
    controller
        ``hybrid``, ``fes``, ``pam`` or ``none``.
    cycles
        Number of gait cycles (may be fractional).
    plant
        Overrides per subsystem, as for :func:`dropfoot.sim.reference.plant_params`.
    gait, controller_params
        Overrides of the gait environment and of the controller. The controller's
        ``cycle_period`` and ``t_swing`` are always the gait's (one setting).
    output_interval, rtol, atol
        Sampling of the result and integrator tolerances (1e-8 keeps 60-cycle runs practical;
        the tests compare co-simulation errors that are orders of magnitude larger).

    Returns
    -------
    SimulationResult
        Plant signals, ``control.*`` commands (also as ``controller.*``), the contact moment
        ``ankle.torque_contact`` (also as ``environment.torque_ext`` and ``gait.torque_ext``),
        and ``gait.cycle_index``,
        ``gait.cycle_time``, ``gait.in_swing``, ``gait.theta_ref``: the co-simulation's column
        names, so that :func:`dropfoot.sim.metrics.cycle_metrics` scores both alike.
    """
    if controller not in CONTROLLER_LAWS:
        raise KeyError(f"unknown controller '{controller}' (known: {', '.join(CONTROLLER_LAWS)})")
    law = CONTROLLER_LAWS[controller]
    p_gait = make_params(GAIT, gait)
    if p_gait.triggered:
        raise ParameterError(["the reference supports the periodic gait only: triggered = 0"])
    own = dict(controller_params or {})
    own.update(cycle_period=p_gait.cycle_period, t_swing=p_gait.t_swing)
    p_ctrl = make_params(law.parameters, own)
    problems = controller_consistency(p_ctrl)  # the checks the controller FMU makes
    if problems:
        raise ParameterError(problems)
    period = p_gait.cycle_period
    pid = [PidState()]

    def control(t: float, signals: Mapping[str, float]) -> PlantControl:
        cycle_time = periodic_position(t, period)[1]
        commands, pid[0] = controller_sample(law, p_ctrl, pid[0], signals["ankle.theta"],
                                             cycle_time, p_ctrl.sample_period)
        return PlantControl(commands.pulse_width, commands.valve_inflate, commands.valve_exhaust)

    def ground(t: float) -> tuple[float, float, float, float]:
        return contact_inputs(periodic_position(t, period)[1], p_gait)

    t_end = cycles * period
    toe_offs = [k * period + p_gait.t_swing for k in range(int(math.ceil(cycles)) + 1)]
    result = simulate_plant(t_end, control, params=plant_params(plant),
                            control_period=p_ctrl.sample_period, output_interval=output_interval,
                            environment=ground, breaks=toe_offs, rtol=rtol, atol=atol)
    add_cosimulation_columns(result, p_gait)
    return result


def add_cosimulation_columns(result: SimulationResult, p_gait: Any,
                             positions: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Add to a monolithic run the columns the co-simulation has and the metrics read: the
    periodic gait environment's outputs at each sample (``gait.cycle_index``,
    ``gait.cycle_time``, ``gait.in_swing``, ``gait.theta_ref``, ``gait.torque_ext``) and the
    commands under the controller's names (held over the interval ending at each sample).
    ``positions``: ``(cycle_index, cycle_time)`` at the result's times when the caller has them
    (:func:`~dropfoot.model.gait_environment.periodic_position` of each time)."""
    if positions is None:
        pairs = [periodic_position(t, p_gait.cycle_period) for t in result.time]
        positions = (np.array([float(i) for i, _ in pairs]), np.array([c for _, c in pairs]))
    cycle_index, cycle_time = positions
    sig = result.signals
    sig["gait.cycle_index"] = cycle_index.copy()
    sig["gait.cycle_time"] = cycle_time.copy()
    sig["gait.in_swing"] = (cycle_time >= p_gait.t_swing).astype(float)
    sig["gait.theta_ref"] = reference_angle(cycle_time, p_gait.cycle_period)
    sig["gait.torque_ext"] = sig["environment.torque_ext"]
    for name in ("pulse_width", "valve_inflate", "valve_exhaust"):
        sig[f"controller.{name}"] = sig[f"control.{name}"]
