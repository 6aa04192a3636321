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

from dropfoot.control.mpc.spec import LoopTiming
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
                        command_delay: float | Callable[[int], float] = 0.0,
                        report_timing: bool = False, output_interval: float = 5e-3,
                        rtol: float = 1e-8, atol: float = 1e-8
                        ) -> tuple[SimulationResult, LoopRecord]:
    """Simulate ``cycles`` periodic gait cycles of the plant under a per-sample controller.

    Parameters
    ----------
    command_delay
        Seconds from a sample's measurement to its command reaching the plant, in ``[0,
        sample_period)`` and a multiple of ``output_interval`` (the device loop's latency:
        the sensor frame's age, the controller's call, the link), or a function of the
        sample's index giving each sample's (a loop's jitter). Until then the previous command
        holds. 0: the command acts from its sample on, as in the co-simulation.
    report_timing
        Tell the controller the delay of the last sample's command, as the device runtime
        does: it is called with ``timing=LoopTiming(0, last delay)``
        (:class:`~dropfoot.control.mpc.spec.LoopTiming`; the measurement is of the sample's
        instant here).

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
    if not callable(command_delay):   # a bad constant is refused before anything runs
        _delay_steps(command_delay, sample_period, output_interval)
    delay_of = command_delay if callable(command_delay) else (lambda k: command_delay)
    per_sample = int(round(sample_period / output_interval))
    record = LoopRecord()
    # the command the plant gets, and the next one with the step it takes over at
    loop = {"applied": PlantControl(0.0, 0.0, 0.0), "pending": None, "last_delay": 0.0}

    def sampled(t: float, signals: Mapping[str, float]) -> PlantControl:
        if record.samples and record.samples[-1].time == t:
            # simulate_plant asks for the command at t = 0 twice (the initial record, then
            # the first interval): one sample, one call (a second would advance the MPC)
            return _command(record.samples[-1].output)
        cycle_time = periodic_position(t, period)[1]
        args = (signals["ankle.theta"], signals["ankle.theta_dot"], cycle_time,
                signals["pam_valve.pressure"])
        out = (controller(*args, timing=LoopTiming(0.0, loop["last_delay"])) if report_timing
               else controller(*args))
        record.samples.append(SampleRecord(t, signals["muscle.fitness"], out))
        return _command(out)

    def delayed(t: float, signals: Mapping[str, float]) -> PlantControl:
        # the control law is sampled every output_interval: a sample's measurement at
        # k * sample_period, its command from its delay later
        step = int(round(t / output_interval))
        if step % per_sample == 0 and not (record.samples and record.samples[-1].time == t):
            command = sampled(t, signals)
            delay = delay_of(len(record.samples) - 1)
            loop["pending"] = (step + _delay_steps(delay, sample_period, output_interval),
                               command)
            loop["last_delay"] = delay
        pending = loop["pending"]
        if pending is not None and step >= pending[0]:
            loop["applied"], loop["pending"] = pending[1], None
        return loop["applied"]

    def ground(t: float) -> tuple[float, float, float, float]:
        return contact_inputs(periodic_position(t, period)[1], p_gait)

    toe_offs = [k * period + p_gait.t_swing for k in range(int(math.ceil(cycles)) + 1)]
    constant_zero = not callable(command_delay) and command_delay == 0.0
    control, control_period = ((sampled, sample_period) if constant_zero and not report_timing
                               else (delayed, output_interval))
    result = simulate_plant(cycles * period, control, params=plant_params(plant),
                            control_period=control_period, output_interval=output_interval,
                            environment=ground, breaks=toe_offs, rtol=rtol, atol=atol)
    add_cosimulation_columns(result, p_gait)
    return result, record


def _command(out: Any) -> PlantControl:
    return PlantControl(out.pulse_width, out.valve_inflate, out.valve_exhaust)


def _delay_steps(command_delay: float, sample_period: float, output_interval: float) -> int:
    """``command_delay`` in output intervals; a ParameterError unless it is a multiple of
    one within ``[0, sample_period)``."""
    steps = int(round(command_delay / output_interval))
    if not (0.0 <= command_delay < sample_period
            and abs(steps * output_interval - command_delay) < 1e-12):
        raise ParameterError([f"command_delay = {command_delay} s: allowed a multiple of "
                              f"{output_interval} s in [0, {sample_period})"])
    return steps


def sample_array(record: LoopRecord, name: str) -> np.ndarray:
    """One attribute of every sample's controller output, as an array."""
    return np.array([getattr(s.output, name) for s in record.samples])
