"""Compiled closed-loop engine: the periodic-gait closed loop on a compiled fixed-step plant.

The same closed loop as :func:`dropfoot.sim.closed_loop.reference_closed_loop`: the shared
controller law (:func:`dropfoot.control.laws.controller_sample`) is sampled in Python every
``sample_period`` and held, PID state carried; between samples the plant advances by one call of
the compiled RK4 function of :mod:`dropfoot.model.codegen` (generated from the shared equations,
parameters as inputs). The time axis is split at the output times, the control samples, the
nodes of the normative curve, toe-off and the cycle ends, so the ground contact and its
piecewise-linear reference are smooth inside every segment; each segment is ``substeps`` RK4
steps. The result has the reference's columns, so :func:`dropfoot.sim.metrics.cycle_metrics`
scores both alike.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from dropfoot.control.laws import CONTROLLER_LAWS, controller_consistency, controller_sample
from dropfoot.control.pid import PidState
from dropfoot.model.backend import NUMPY
from dropfoot.model.codegen import CompiledStep, compiled_sample_function, parameter_vector
from dropfoot.model.gait import contact_inputs, normative_curve, reference_angle, reference_rate
from dropfoot.model.gait_environment import periodic_position
from dropfoot.model.parameters import ParameterError
from dropfoot.model.plant import PLANT_COMMANDS, CoupledPlant
from dropfoot.model.timegrid import sample_at
from dropfoot.sim.closed_loop import add_cosimulation_columns
from dropfoot.sim.reference import NO_CONTACT, SimulationResult, plant_params
from dropfoot.system.scenario import Scenario

__all__ = ["run_compiled", "DEFAULT_SUBSTEP", "DEFAULT_SEGMENTS"]

DEFAULT_SUBSTEP = 5e-4
"""Largest RK4 step [s]: a 5 ms segment takes 10 steps (accuracy in docs/engines.md)."""
DEFAULT_SEGMENTS = 12
"""Segments per call of the compiled function: a 25 ms sample has 5 output intervals plus a few
events (about 6 segments on average); unused columns are skipped, a sample with more takes
several calls."""

_MERGE = 1e-9
"""Grid points closer than this [s] are one point (as the reference's grid)."""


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


def _segments(grid: np.ndarray, gait: Any) -> np.ndarray:
    """``(n_intervals, 4)`` rows ``h, θ_ref(start), slope, stance`` (codegen.SEGMENT_ROWS)."""
    period = gait.cycle_period
    t0, t1 = grid[:-1], grid[1:]
    mid = 0.5 * (t0 + t1)
    index = np.floor(mid / period)
    c0, c_mid = t0 - index * period, mid - index * period
    # the slope of the segment the step lies in (taken at its middle, never at a node)
    slope = reference_rate(c_mid, period)
    ref0 = reference_angle(c0, period)
    stance = (c_mid < gait.t_swing).astype(float)
    return np.column_stack([t1 - t0, ref0, slope, stance])


class _Stepper:
    """The compiled function bound to numpy buffers (casadi's low-overhead buffer API)."""

    def __init__(self, step: CompiledStep, n_x: int, p: np.ndarray) -> None:
        self.segments = step.segments
        self.x = np.zeros(n_x)
        self.u = np.zeros(len(PLANT_COMMANDS))
        self.seg = np.zeros(4 * step.segments)
        self.rows = self.seg.reshape(step.segments, 4)  # column-major 4 x M, row view per segment
        self.p = np.ascontiguousarray(p, dtype=float)
        self.out = np.zeros(n_x * step.segments)
        self.states = self.out.reshape(step.segments, n_x)
        self.buffer, self.evaluate = step.function.buffer()
        # casadi reads and writes these arrays in place (they must stay alive and contiguous)
        arrays: tuple[Any, ...] = (self.x, self.u, self.seg, self.p, self.out)
        for i, array in enumerate(arrays[:4]):
            self.buffer.set_arg(i, memoryview(array))
        self.buffer.set_res(0, memoryview(arrays[4]))

    def advance(self, x: np.ndarray, u: tuple, segs: np.ndarray) -> np.ndarray:
        """States at the end of each row of ``segs`` (any number of rows), from ``x``."""
        self.u[:] = u
        result = np.empty((len(segs), len(x)))
        self.x[:] = x
        for first in range(0, len(segs), self.segments):
            chunk = segs[first:first + self.segments]
            self.rows[:] = 0.0
            self.rows[:len(chunk)] = chunk
            self.evaluate()
            result[first:first + len(chunk)] = self.states[:len(chunk)]
            self.x[:] = self.states[len(chunk) - 1]
        return result


def run_compiled(scenario: Scenario, *, substep: float = DEFAULT_SUBSTEP,
                 output_interval: float = 5e-3,
                 segments: int = DEFAULT_SEGMENTS) -> SimulationResult:
    """Simulate the scenario's periodic gait cycles on the compiled plant.

    Parameters
    ----------
    scenario
        One of our controllers (``hybrid``, ``fes``, ``pam``, ``none``) with its overrides.
    substep
        Largest RK4 step [s]; every segment (at most ``output_interval`` long) takes
        ``ceil(longest segment / substep)`` equal steps.
    output_interval
        Spacing of the returned samples [s].
    segments
        Segments per call of the compiled function (a tuning knob, not an accuracy one).

    Returns
    -------
    SimulationResult
        The columns of :func:`~dropfoot.sim.closed_loop.reference_closed_loop`.
    """
    name = scenario.controller_name
    if name is None:
        raise ValueError(f"the compiled engine runs our controllers only, not "
                         f"'{scenario.controller}'")
    law = CONTROLLER_LAWS[name]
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
    ankle = plant.slices["ankle"].start
    period, cp = gait.cycle_period, p_ctrl.sample_period
    cycles = scenario.cycles

    grid = _grid(cycles * period, output_interval, cp, gait, cycles)
    segs = _segments(grid, gait)
    substeps = max(1, int(math.ceil(float(segs[:, 0].max()) / substep - 1e-9)))
    stepper = _Stepper(compiled_sample_function(substeps, segments), plant.size,
                       parameter_vector(params, gait))
    is_sample = np.array([sample_at(t, cp) is not None for t in grid[:-1]])
    is_output = np.array([sample_at(t, output_interval) is not None for t in grid[1:]])
    starts = list(np.flatnonzero(is_sample)) + [len(grid) - 1]

    y = np.array(plant.initial_state(), dtype=float)
    pid = PidState()

    def control(t: float, state: np.ndarray) -> tuple:
        nonlocal pid
        cycle_time = periodic_position(t, period)[1]
        commands, pid = controller_sample(law, p_ctrl, pid, float(state[ankle]), cycle_time, cp)
        # the ankle's contact inputs stay zero: the compiled step adds the contact itself
        return (commands.pulse_width, commands.valve_inflate, commands.valve_exhaust, 0.0,
                *NO_CONTACT)

    held = control(0.0, y)  # the reference's record at t = 0 (then sampled again at t = 0)
    rows_y, rows_u = [y.copy()], [held]
    for a, b in zip(starts[:-1], starts[1:]):
        held = control(float(grid[a]), y)
        states = stepper.advance(y, held, segs[a:b])
        keep = is_output[a:b]
        rows_y.extend(states[keep])
        rows_u.extend([held] * int(keep.sum()))
        y = states[-1]
    if starts[0] != 0:
        raise RuntimeError("the control grid must start at t = 0")
    return _result(plant, params, gait, output_interval, np.array(rows_y), np.array(rows_u))


def _result(plant: CoupledPlant, params: dict, gait: Any, output_interval: float,
            states: np.ndarray, commands: np.ndarray) -> SimulationResult:
    """The reference's columns from the states and held commands at the output times."""
    n = len(states)
    time = np.linspace(0.0, (n - 1) * output_interval, n)
    vector_plant = CoupledPlant(params, NUMPY)
    cycle_time = np.array([periodic_position(t, gait.cycle_period)[1] for t in time])
    # the ankle's contact inputs as the reference's environment gives them, for torque_contact
    u: list[Any] = [commands[:, 0], commands[:, 1], commands[:, 2], np.zeros(n),
                    *contact_inputs(cycle_time, gait)]
    columns: list[Any] = [states[:, i] for i in range(plant.size)]
    outputs = vector_plant.outputs(columns, u)
    signals = {k: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
               for k, v in outputs.items()}
    for i, name in enumerate(("pulse_width", "valve_inflate", "valve_exhaust", "torque_ext")):
        signals[f"control.{name}"] = commands[:, i].copy()
    signals["environment.torque_ext"] = signals["ankle.torque_contact"]
    result = SimulationResult(time, signals)
    add_cosimulation_columns(result, gait)
    return result
