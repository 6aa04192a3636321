"""Compiled closed-loop engine: the periodic-gait closed loop, generated and compiled whole.

The same closed loop as :func:`dropfoot.sim.closed_loop.reference_closed_loop` (the shared
controller law sampled every ``sample_period`` from the state reached there and held, the plant,
the ground contact), generated from the one definition of each equation
(:mod:`dropfoot.sim.generated`) and run by compiled C, ``samples_per_call`` control samples per
call with the PID state carried inside. The time axis is split at the output times, the control
samples, the nodes of the normative curve, toe-off and the cycle ends, so the contact and its
piecewise-linear reference are smooth inside every interval; each interval takes
``ceil(length / substep)`` equal RK4 steps. The timing tables depend only on the gait timing,
the sample period, the substep and the output interval, so they are built once per setting and
reused by every patient and parameter set (an optimiser's whole population). The result has the
reference's columns, so :func:`dropfoot.sim.metrics.cycle_metrics` scores both alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from dropfoot.control.laws import controller_consistency
from dropfoot.model.backend import NUMPY
from dropfoot.model.codegen import STEP_ROWS, parameter_vector
from dropfoot.model.gait import contact_inputs, normative_curve, reference_angle, reference_rate
from dropfoot.model.gait_environment import periodic_position
from dropfoot.model.parameters import ParameterError
from dropfoot.model.plant import CoupledPlant
from dropfoot.model.timegrid import sample_at
from dropfoot.sim.closed_loop import add_cosimulation_columns
from dropfoot.sim.generated import compiled_closed_loop, controller_vector
from dropfoot.sim.reference import SimulationResult, plant_params
from dropfoot.system.scenario import Scenario

__all__ = ["run_compiled", "DEFAULT_SUBSTEP", "Schedule", "schedule", "step_slots"]

DEFAULT_SUBSTEP = 6.25e-4
"""Largest RK4 step [s]: eight steps per 5 ms output interval (accuracy and speed against the
reference in docs/engines.md: 1.3e-3 deg, J within 5e-6)."""

_MERGE = 1e-9
"""Grid points closer than this [s] are one point (as the reference's grid)."""
_STEP_BLOCK = 8
"""Steps per sample are rounded up to a multiple of this, so nearby settings share one build."""


def step_slots(steps: int) -> int:
    """Step slots per sample for ``steps`` steps: rounded up to a multiple of
    :data:`_STEP_BLOCK`, so that nearby settings share one table shape."""
    return _STEP_BLOCK * int(math.ceil(steps / _STEP_BLOCK))


def _grid(t_end: float, output_interval: float, sample_period: float, gait: Any,
          cycles: float) -> np.ndarray:
    """Output times, control samples, curve nodes, toe-offs and cycle ends up to the last
    output time."""
    n_out = int(round(t_end / output_interval))
    last = n_out * output_interval
    n_ctrl = int(round(t_end / sample_period))
    period = gait.cycle_period
    fraction, _ = normative_curve()
    starts = period * np.arange(int(math.ceil(cycles)) + 1)
    events = np.concatenate([(starts[:, None] + fraction[None, :] * period).ravel(),
                             starts + gait.t_swing])
    points = np.concatenate([np.linspace(0.0, last, n_out + 1),
                             np.linspace(0.0, n_ctrl * sample_period, n_ctrl + 1), events])
    points = np.unique(points[(points >= 0.0) & (points <= last + _MERGE)])
    return points[np.concatenate(([True], np.diff(points) > _MERGE))]


@dataclass(frozen=True)
class Schedule:
    """The timing tables of one setting (gait timing, sample period, substep, output interval,
    cycles): everything of a run that does not depend on the plant or controller parameters."""

    steps: np.ndarray
    """``(n_samples * M, 4)``: the step table, :data:`~dropfoot.model.codegen.STEP_ROWS`."""
    samples: np.ndarray
    """``(n_samples, 3)``: the sample table, :data:`~dropfoot.sim.generated.SAMPLE_ROWS`."""
    steps_per_sample: int
    """``M``: step slots per sample (padded with ``h = 0``)."""
    output_slots: np.ndarray
    """Flat slot (``sample * M + slot``) of the step ending at each output time after t = 0."""
    output_samples: np.ndarray
    """Sample whose commands are held at each output time after t = 0."""
    time: np.ndarray
    """Output times, from 0."""
    cycle_time: np.ndarray
    cycle_index: np.ndarray
    """The gait's position at the output times (the contact and the co-simulation's columns)."""


def _intervals(grid: np.ndarray, gait: Any) -> np.ndarray:
    """``(n_intervals, 4)`` rows ``h, θ_ref(start), slope, stance`` of the grid's intervals."""
    period = gait.cycle_period
    t0, t1 = grid[:-1], grid[1:]
    mid = 0.5 * (t0 + t1)
    index = np.floor(mid / period)
    c0, c_mid = t0 - index * period, mid - index * period
    # the slope of the segment the interval lies in (taken at its middle, never at a node)
    slope = reference_rate(c_mid, period)
    ref0 = reference_angle(c0, period)
    stance = (c_mid < gait.t_swing).astype(float)
    return np.column_stack([t1 - t0, ref0, slope, stance])


@lru_cache(maxsize=16)
def schedule(cycles: float, cycle_period: float, t_swing: float, sample_period: float,
             substep: float, output_interval: float) -> Schedule:
    """The :class:`Schedule` of a setting (cached: an optimiser's population shares one)."""
    from types import SimpleNamespace

    gait = SimpleNamespace(cycle_period=cycle_period, t_swing=t_swing)
    grid = _grid(cycles * cycle_period, output_interval, sample_period, gait, cycles)
    intervals = _intervals(grid, gait)
    # each interval: ceil(h / substep) equal RK4 steps, the reference advanced along its slope
    counts = np.maximum(1, np.ceil(intervals[:, 0] / substep - 1e-9)).astype(int)
    owner = np.repeat(np.arange(len(intervals)), counts)
    within = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    h = intervals[owner, 0] / counts[owner]
    steps = np.column_stack([h, intervals[owner, 1] + intervals[owner, 2] * within * h,
                             intervals[owner, 2], intervals[owner, 3]])
    # the sample each interval belongs to: samples start on grid points
    is_sample = np.array([sample_at(t, sample_period) is not None for t in grid[:-1]])
    if not is_sample[0]:
        raise RuntimeError("the control grid must start at t = 0")
    interval_sample = np.cumsum(is_sample) - 1
    step_sample = interval_sample[owner]
    n_samples = int(step_sample[-1]) + 1
    first_of_sample = np.searchsorted(step_sample, np.arange(n_samples))
    slot = np.arange(len(owner)) - first_of_sample[step_sample]
    m = int(slot.max()) + 1
    m = step_slots(m)
    flat = step_sample * m + slot
    table = np.zeros((n_samples * m, len(STEP_ROWS)))
    table[flat] = steps
    # the sample table, through the same periodic_position the controller's inputs come from
    sample_times = grid[:-1][is_sample]
    ct = np.array([periodic_position(float(t), cycle_period)[1] for t in sample_times])
    samples = np.column_stack([np.ones(n_samples), ct, reference_angle(ct, cycle_period)])
    # output times: the ends of the intervals that are output points
    is_output = np.array([sample_at(t, output_interval) is not None for t in grid[1:]])
    last_step = np.cumsum(counts) - 1  # the step ending each interval
    out_steps = last_step[is_output]
    time = np.linspace(0.0, len(out_steps) * output_interval, len(out_steps) + 1)
    positions = [periodic_position(float(t), cycle_period) for t in time]
    cycle_time = np.array([c for _, c in positions])
    return Schedule(table, samples, m, flat[out_steps], step_sample[out_steps], time,
                    cycle_time, np.array([float(i) for i, _ in positions]))


def run_compiled(scenario: Scenario, *, substep: float = DEFAULT_SUBSTEP,
                 output_interval: float = 5e-3) -> SimulationResult:
    """Simulate the scenario's periodic gait cycles on the compiled closed loop.

    Parameters
    ----------
    scenario
        One of our controllers (``hybrid``, ``fes``, ``pam``, ``none``) with its overrides.
    substep
        Largest RK4 step [s]; every interval between events takes ``ceil(length / substep)``
        equal steps.
    output_interval
        Spacing of the returned samples [s].

    Returns
    -------
    SimulationResult
        The columns of :func:`~dropfoot.sim.closed_loop.reference_closed_loop`.
    """
    name = scenario.controller_name
    if name is None:
        raise ValueError(f"the compiled engine runs our controllers only, not "
                         f"'{scenario.controller}'")
    gait = scenario.gait
    if gait.triggered:
        raise ParameterError(["the compiled engine supports the periodic gait only: "
                              "triggered = 0"])
    p_ctrl = scenario.controller_parameters
    problems = controller_consistency(p_ctrl)
    if problems:
        raise ParameterError(problems)
    params = plant_params(scenario.plant() or None)
    plant = CoupledPlant(params)
    plan = schedule(float(scenario.cycles), float(gait.cycle_period), float(gait.t_swing),
                    float(p_ctrl.sample_period), float(substep), float(output_interval))
    p, q = parameter_vector(params, gait), controller_vector(name, p_ctrl)
    loop = compiled_closed_loop(name, plan.steps_per_sample)
    y0 = np.array(plant.initial_state(), dtype=float)
    states, commands = loop.run(plan.samples, plan.steps, plan.steps_per_sample, y0, p, q)
    # the reference's record at t = 0 holds the first sample's commands
    rows_y = np.vstack([y0, states[plan.output_slots]])
    rows_u = np.vstack([commands[0], commands[plan.output_samples]])
    return _result(plant, params, gait, plan, rows_y, rows_u)


def _result(plant: CoupledPlant, params: dict, gait: Any, plan: Schedule,
            states: np.ndarray, commands: np.ndarray) -> SimulationResult:
    """The reference's columns from the states and held commands at the output times."""
    n = len(states)
    vector_plant = CoupledPlant(params, NUMPY)
    # the ankle's contact inputs as the reference's environment gives them, for torque_contact
    u: list[Any] = [commands[:, 0], commands[:, 1], commands[:, 2], np.zeros(n),
                    *contact_inputs(plan.cycle_time, gait)]
    columns: list[Any] = [states[:, i] for i in range(plant.size)]
    outputs = vector_plant.outputs(columns, u)
    signals = {k: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
               for k, v in outputs.items()}
    for i, name in enumerate(("pulse_width", "valve_inflate", "valve_exhaust")):
        signals[f"control.{name}"] = commands[:, i].copy()
    signals["control.torque_ext"] = np.zeros(n)
    signals["environment.torque_ext"] = signals["ankle.torque_contact"].copy()
    result = SimulationResult(plan.time.copy(), signals)
    add_cosimulation_columns(result, gait, (plan.cycle_index, plan.cycle_time))
    return result
