"""The MPC in the monolithic closed loop: the reference plant driven by any per-sample
controller, here :class:`dropfoot.control.mpc.controller.MpcController`.

The same plant, ground contact and recording as :func:`dropfoot.sim.closed_loop.
reference_closed_loop` (scipy at tight tolerance, the commands sampled every
``sample_period`` and held), so its per-cycle metrics (:func:`dropfoot.sim.metrics.
cycle_metrics`) compare with the PID hybrid's on the same patient, cost and horizon. The
controller sees what the device measures: ``θ``, ``θ̇`` and the gauge pressure, and the cycle
time; the true fitness stays in the plant (recorded as ``muscle.fitness``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from dropfoot.model.gait import contact_inputs
from dropfoot.model.gait_environment import periodic_position
from dropfoot.model.parameters import GAIT, ParameterError, make_params
from dropfoot.sim.closed_loop import add_cosimulation_columns
from dropfoot.sim.reference import PlantControl, SimulationResult, plant_params, simulate_plant

__all__ = ["SampleRecord", "LoopRecord", "sampled_closed_loop"]

SampleController = Callable[[float, float, float, float], Any]
"""``controller(theta, theta_dot, cycle_time, pressure)`` -> an object with ``pulse_width``,
``valve_inflate``, ``valve_exhaust`` (e.g. :class:`~dropfoot.control.mpc.controller.
MpcOutput`)."""


@dataclass(frozen=True)
class SampleRecord:
    """One sample: its time, the plant's true state there and what the controller returned."""

    time: float
    fitness: float
    output: Any


@dataclass
class LoopRecord:
    """Every sample of a run (for estimator and constraint checks)."""

    samples: list[SampleRecord] = field(default_factory=list)


def sampled_closed_loop(controller: SampleController, cycles: float, *,
                        plant: Mapping[str, Mapping[str, float]] | None = None,
                        gait: Mapping[str, float] | None = None, sample_period: float = 0.025,
                        output_interval: float = 5e-3, rtol: float = 1e-8, atol: float = 1e-8
                        ) -> tuple[SimulationResult, LoopRecord]:
    """Simulate ``cycles`` periodic gait cycles of the plant under a per-sample controller.

    Returns
    -------
    (SimulationResult, LoopRecord)
        The reference's columns (:func:`~dropfoot.sim.closed_loop.reference_closed_loop`) and
        the record of every sample.
    """
    p_gait = make_params(GAIT, gait)
    if p_gait.triggered:
        raise ParameterError(["the monolithic loop supports the periodic gait only"])
    period = p_gait.cycle_period
    record = LoopRecord()

    def control(t: float, signals: Mapping[str, float]) -> PlantControl:
        if record.samples and record.samples[-1].time == t:
            # simulate_plant asks for the command at t = 0 twice (the initial record, then
            # the first interval): one sample, one call (a second would advance the MPC)
            out = record.samples[-1].output
            return PlantControl(out.pulse_width, out.valve_inflate, out.valve_exhaust)
        cycle_time = periodic_position(t, period)[1]
        out = controller(signals["ankle.theta"], signals["ankle.theta_dot"], cycle_time,
                         signals["pam_valve.pressure"])
        record.samples.append(SampleRecord(t, signals["muscle.fitness"], out))
        return PlantControl(out.pulse_width, out.valve_inflate, out.valve_exhaust)

    def ground(t: float) -> tuple[float, float, float, float]:
        return contact_inputs(periodic_position(t, period)[1], p_gait)

    toe_offs = [k * period + p_gait.t_swing for k in range(int(math.ceil(cycles)) + 1)]
    result = simulate_plant(cycles * period, control, params=plant_params(plant),
                            control_period=sample_period, output_interval=output_interval,
                            environment=ground, breaks=toe_offs, rtol=rtol, atol=atol)
    add_cosimulation_columns(result, p_gait)
    return result, record


def sample_array(record: LoopRecord, name: str) -> np.ndarray:
    """One attribute of every sample's controller output, as an array."""
    return np.array([getattr(s.output, name) for s in record.samples])
