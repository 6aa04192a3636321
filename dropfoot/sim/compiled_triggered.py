"""Triggered gait cycles (§4.4) on the compiled closed loop, the trigger resolved in Python.

In the triggered mode (:mod:`dropfoot.model.gait_environment`) a cycle starts when the measured
angle falls to ``trigger_angle``, so when it starts depends on the state and the run cannot be
tabulated ahead as the periodic gait is (:mod:`dropfoot.sim.compiled`). It is run in chunks,
each one call of the compiled loop (:func:`~dropfoot.sim.generated.compiled_closed_loop`, used
as it is):

* **The gait FMU's own state machine.** The gait state is advanced by
  :func:`~dropfoot.model.gait_environment.gait_advance` at every macro step of the
  co-simulation it stands for (``base_step``), with the master's time ``n * base_step``, the
  ankle angle at the step's start (what the master sets as the gait's input) and the gait's
  step counter; the controller's ``cycle_time`` at each sample is
  :func:`~dropfoot.model.gait_environment.gait_outputs` of the gait state at that instant, as
  the master passes it. So the trigger is the FMU's: in the step ``[t_n, t_n+1]`` of an armed
  gait, an angle at ``t_n`` at or below ``trigger_angle`` starts the cycle at ``t_n+1``
  (``cycle_time = t_swing``), between control samples as often as not; the first sample at or
  after ``t_n+1`` is the first to see the cycle.
* **Predict, run, check.** A chunk's sample table is predicted with the trigger held off (the
  angle +inf): exact until the gait is armed, since running and pausing never read the angle.
  So a chunk is a whole cycle and its pause as one fixed table, then :data:`LOOKAHEAD` armed
  samples. The chunk's angle at every macro step is then fed to the armed gait. At the step
  where the trigger fires, the chunk is kept up to the first sample instant at or after the new
  cycle's start (the samples before it saw an armed gait, as predicted) and the rest is
  discarded; the next chunk starts there, the cycle running.
* **The PID state.** Each chunk starts at t = 0 or at a sample whose predecessor was between
  cycles (``cycle_time = cycle_period``, outside every FES window, where the law resets the
  PID), so the fresh PID state of each call of the loop is the controller FMU's.
* **Grids.** Control samples at ``k * sample_period`` from t = 0, as the controller FMU takes
  them (:func:`~dropfoot.model.timegrid.sample_at`); the base step must divide the sample
  period (as the co-simulation requires). Each macro step is ``ceil(base_step / substep)``
  equal RK4 steps; seated, there is no ground contact (``stance = 0``).
* **IMU noise** (``gait.noise_amplitude > 0``) is refused: the trigger would be exact (the
  gait's counter-indexed noise at the same macro steps), but the controller FMU reads the noisy
  angle (``gait.theta_measured``) and the compiled law reads the state's angle; passing the
  noise in would take one more row of the sample table (:data:`~dropfoot.sim.generated
  .SAMPLE_ROWS`). The co-simulation runs it.

The result is the table the co-simulation's master records (a row every macro step, the same
column names: plant outputs, ``gait.*``, ``controller.*``), so
:func:`dropfoot.sim.triggered_metrics.triggered_cycle_metrics` scores both alike.
:class:`ReferenceLoop` is the same loop on scipy (ground truth of the tests), behind the same
driver.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable, Protocol, Sequence

import numpy as np
import pandas as pd
from scipy.integrate import solve_ivp

from dropfoot.control.laws import CONTROLLER_LAWS, controller_consistency, law_sample
from dropfoot.fmi.integrate import substeps
from dropfoot.model.backend import NUMPY
from dropfoot.model.codegen import (
    COMMANDS,
    STATE_NAMES,
    STEP_ROWS,
    parameter_vector,
    symbolic_parameters,
)
from dropfoot.model.gait import reference_angle
from dropfoot.model.gait_environment import (
    ARMED,
    GAIT_SPEC,
    RUNNING,
    gait_advance,
    gait_consistency,
    gait_initial_state,
    gait_outputs,
)
from dropfoot.model.parameters import GAIT, ParameterError, make_params
from dropfoot.model.plant import CoupledPlant
from dropfoot.model.timegrid import steps_in
from dropfoot.sim.compiled import DEFAULT_SUBSTEP, step_slots
from dropfoot.sim.generated import (
    PID_STATE,
    SAMPLE_ROWS,
    compiled_closed_loop,
    controller_parameter_names,
    controller_vector,
)
from dropfoot.sim.reference import NO_CONTACT, plant_params
from dropfoot.system.scenario import Scenario

__all__ = ["LOOKAHEAD", "MAX_CHUNK", "TRIGGERED_ENGINES", "Loop", "ReferenceLoop",
           "triggered_gait", "run_compiled_triggered"]

LOOKAHEAD = 4
"""Armed control samples a chunk runs before the trigger is checked (100 ms at 40 Hz): a trigger
discards at most this much of a call."""
MAX_CHUNK = 400
"""Samples after which a chunk ends at the next sample between cycles (10 s at 40 Hz), so that
long pauses and waits keep the tables small."""
TRIGGERED_ENGINES = ("compiled", "reference")
"""The loops :func:`run_compiled_triggered` drives: the compiled C, or scipy (ground truth)."""

_PHASE = [s.name for s in GAIT_SPEC.states].index("phase")
_INDEX = [s.name for s in GAIT_SPEC.states].index("cycle_index")
_THETA_REF = SAMPLE_ROWS.index("theta_ref")
_NO_TRIGGER = math.inf
"""The angle that keeps the trigger from firing: the prediction of a chunk."""


class Loop(Protocol):
    """What the driver calls: :meth:`dropfoot.sim.generated.NativeLoop.run`."""

    def run(self, samples: np.ndarray, steps: np.ndarray, m: int, x0: np.ndarray,
            p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class ReferenceLoop:
    """:meth:`~dropfoot.sim.generated.NativeLoop.run` on scipy, without ground contact: the law
    (:func:`~dropfoot.control.laws.law_sample`) on floats at each sample, the coupled plant
    (:class:`~dropfoot.model.plant.CoupledPlant` on floats) integrated over the sample by LSODA
    at tight tolerances, the commands held, reported at every step end.

    Parameters
    ----------
    controller
        ``hybrid``, ``fes``, ``pam`` or ``none``.
    rtol, atol
        Tolerances of ``solve_ivp``.
    """

    compiled = False

    def __init__(self, controller: str, rtol: float = 1e-10, atol: float = 1e-10) -> None:
        self.controller, self.rtol, self.atol = controller, rtol, atol

    def run(self, samples: np.ndarray, steps: np.ndarray, m: int, x0: np.ndarray,
            p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`~dropfoot.sim.generated.NativeLoop.run` (``stance`` must be 0)."""
        if np.any(steps[:, STEP_ROWS.index("stance")] != 0.0):
            raise ValueError("the reference loop has no ground contact: stance must be 0")
        plant = CoupledPlant(symbolic_parameters([float(v) for v in p]))
        names = controller_parameter_names(self.controller)
        ctrl = SimpleNamespace(**{n: float(v) for n, v in zip(names, q)})
        law = CONTROLLER_LAWS[self.controller]
        ankle = STATE_NAMES.index("ankle.theta")
        pid: tuple = (0.0,) * len(PID_STATE)
        x = np.array(x0, dtype=float)
        states = np.empty((len(samples) * m, len(x)))
        commands = np.empty((len(samples), COMMANDS))
        for k, row in enumerate(samples):
            sample = dict(zip(SAMPLE_ROWS, (float(v) for v in row)))
            u, next_pid = law_sample(law, ctrl, pid, float(x[ankle]), sample["theta_ref"],
                                     sample["cycle_time"], ctrl.sample_period)
            pid = next_pid if sample["active"] else pid  # a padding sample keeps the PID state
            commands[k] = u
            ends = np.cumsum(steps[k * m:(k + 1) * m, 0])
            times = np.unique(ends)
            seated = (*u, 0.0, *NO_CONTACT)  # no other moment, no ground contact
            solution = solve_ivp(lambda t, y, u=seated: plant.derivatives(y, u),
                                 (0.0, times[-1]), x, method="LSODA", t_eval=times,
                                 rtol=self.rtol, atol=self.atol)
            if not solution.success:
                raise RuntimeError(f"reference integration failed: {solution.message}")
            # a padding step (h = 0) repeats the state, as the compiled driver's does
            states[k * m:(k + 1) * m] = solution.y.T[np.searchsorted(times, ends)]
            x = solution.y[:, -1]
        return states, commands


def triggered_gait(scenario: Scenario) -> Any:
    """The scenario's gait parameters in the triggered mode (``triggered = 1``; a Scenario is
    validated for the periodic gait, which every other engine runs).

    Raises
    ------
    ParameterError
        Inconsistent gait timing, or IMU noise (see the module docstring).
    """
    gait = make_params(GAIT, {**scenario.component("gait"), "triggered": 1.0})
    problems = gait_consistency(gait)
    if gait.noise_amplitude > 0.0:
        problems.append(f"parameter 'noise_amplitude' = {gait.noise_amplitude!r} rad: the "
                        f"compiled triggered engine runs without IMU noise (0); the "
                        f"co-simulation runs it")
    if problems:
        raise ParameterError(problems)
    return gait


@dataclass(frozen=True)
class _Clock:
    """The macro step, the control samples on it and the RK4 steps of each sample."""

    base_step: float
    per_sample: int
    """Macro steps per control sample."""
    block: np.ndarray
    """``(M, 4)`` step table of one sample (padded with ``h = 0``)."""
    ends: np.ndarray
    """Slot, within a sample's block, of the RK4 step ending each macro step."""

    @classmethod
    def of(cls, base_step: float, sample_period: float, substep: float) -> "_Clock":
        per_sample = steps_in(sample_period, base_step)
        if per_sample is None or per_sample < 1:
            raise ParameterError([f"the controller's sample period {sample_period:g} s is not a "
                                  f"multiple of the base step {base_step:g} s"])
        n = substeps(base_step, substep)
        slots = step_slots(per_sample * n)
        block = np.zeros((slots, len(STEP_ROWS)))
        block[:per_sample * n, STEP_ROWS.index("h")] = base_step / n
        return cls(base_step, per_sample, block, (np.arange(per_sample) + 1) * n - 1)

    def point_slots(self, samples: int) -> np.ndarray:
        """Flat slot of the RK4 step ending each macro step of ``samples`` samples."""
        return (np.arange(samples)[:, None] * len(self.block) + self.ends[None, :]).ravel()


@dataclass
class _Chunk:
    """One call of the loop: the predicted gait at its macro-step points, the sample table."""

    gait: list[list[float]]
    """Gait state at each macro-step point of the chunk, from its start (trigger held off)."""
    samples: np.ndarray


@dataclass
class _Record:
    """What the run keeps at each macro-step point (the last, a chunk's end, excluded)."""

    states: list[np.ndarray]
    gait: list[list[float]]
    commands: list[np.ndarray]
    theta_ref: list[np.ndarray]


class _TriggeredRun:
    """The driver of the module docstring over one loop."""

    def __init__(self, scenario: Scenario, engine: str, base_step: float,
                 substep: float) -> None:
        name = scenario.controller_name
        if name is None:
            raise ValueError(f"the compiled engine runs our controllers only, not "
                             f"'{scenario.controller}'")
        self.gait = triggered_gait(scenario)
        self.controller = scenario.controller_parameters
        problems = controller_consistency(self.controller)
        if problems:
            raise ParameterError(problems)
        self.params = plant_params(scenario.plant() or None)
        self.clock = _Clock.of(base_step, self.controller.sample_period, substep)
        self.loop: Loop = (ReferenceLoop(name) if engine == "reference"
                           else compiled_closed_loop(name, len(self.clock.block)))
        self.p = parameter_vector(self.params, self.gait)
        self.q = controller_vector(name, self.controller)

    def _advance(self, state: list[float], theta: float, n: int) -> list[float]:
        """The gait FMU's step ``n`` (the master's time ``n * base_step``)."""
        h = self.clock.base_step
        return gait_advance(state, theta, n * h, h, self.gait)

    def _predict(self, state: list[float], n0: int) -> _Chunk:
        """The chunk from macro step ``n0``: samples until :data:`LOOKAHEAD` samples in a row
        find the gait armed, or :data:`MAX_CHUNK` samples and the last one between cycles."""
        gait, rows, armed = [state], [], 0
        while True:
            at_sample = gait[-1]
            cycle_time = gait_outputs(at_sample, 0.0, self.gait)[0]  # as the master passes it
            sample = {"active": 1.0, "cycle_time": cycle_time,
                      "theta_ref": reference_angle(cycle_time, self.gait.cycle_period)}
            rows.append([sample[name] for name in SAMPLE_ROWS])
            for _ in range(self.clock.per_sample):
                gait.append(self._advance(gait[-1], _NO_TRIGGER, n0 + len(gait) - 1))
            armed = armed + 1 if at_sample[_PHASE] == ARMED else 0
            if armed >= LOOKAHEAD or (len(rows) >= MAX_CHUNK and at_sample[_PHASE] != RUNNING):
                return _Chunk(gait, np.array(rows))

    def _resolve(self, chunk: _Chunk, theta: np.ndarray, n0: int) -> tuple[list[list[float]], int]:
        """The gait with the chunk's angles (``theta[j]`` at point ``j``) and the samples to
        keep: all of them, or those before the first sample instant at or after a trigger."""
        predicted, per = chunk.gait, self.clock.per_sample
        # the first step whose check reads the angle: the armed gait's (it stays armed)
        first = next((j for j in range(len(predicted) - 1)
                      if predicted[j + 1][_PHASE] == ARMED), None)
        if first is None:
            return predicted, len(chunk.samples)
        actual = predicted[:first + 1]
        for j in range(first, len(predicted) - 1):
            actual.append(self._advance(actual[j], float(theta[j]), n0 + j))
            if actual[j + 1] != predicted[j + 1]:  # fired: the cycle starts at point j + 1
                kept = math.ceil((j + 1) / per)
                for i in range(j + 1, kept * per):  # on to the next chunk's start
                    actual.append(self._advance(actual[i], float(theta[i]), n0 + i))
                return actual, kept
        return actual, len(chunk.samples)

    def run(self, cycles: int, t_max: float,
            progress: Callable[[float], None] | None) -> pd.DataFrame:
        """Chunk after chunk from the plant's start state and the armed gait, until the
        hand-over after cycle ``cycles - 1`` is recorded or ``t_max``."""
        plant = CoupledPlant(self.params)
        ankle = STATE_NAMES.index("ankle.theta")
        x = np.array(plant.initial_state(), dtype=float)
        gait, n = gait_initial_state(self.gait), 0
        record = _Record([], [], [], [])
        per, h = self.clock.per_sample, self.clock.base_step
        while True:
            chunk = self._predict(gait, n)
            count = len(chunk.samples)
            states, commands = self.loop.run(chunk.samples, np.tile(self.clock.block, (count, 1)),
                                             len(self.clock.block), x, self.p, self.q)
            points = np.vstack([x, states[self.clock.point_slots(count)]])
            actual, kept = self._resolve(chunk, points[:, ankle], n)
            rows = kept * per
            record.states.append(points[:rows])
            record.gait.extend(actual[:rows])
            record.commands.append(np.repeat(commands[:kept], per, axis=0))
            record.theta_ref.append(np.repeat(chunk.samples[:kept, _THETA_REF], per))
            x, gait, n = points[rows], actual[rows], n + rows
            if progress is not None:
                progress(n * h)
            if any(_past_hand_over(g, cycles) for g in actual[:rows]) or n * h >= t_max:
                return self._table(record)

    def _table(self, record: _Record) -> pd.DataFrame:
        """The master's table (time, plant outputs, ``gait.*``, ``controller.*``)."""
        states = np.vstack(record.states)
        commands = np.vstack(record.commands)
        n = len(states)
        columns: dict[str, Any] = {"time": np.arange(n) * self.clock.base_step}
        ankle = STATE_NAMES.index("ankle.theta")
        gait_rows = np.array([gait_outputs(g, float(th), self.gait)
                              for g, th in zip(record.gait, states[:, ankle])])
        for i, signal in enumerate(GAIT_SPEC.outputs):
            columns[f"gait.{signal.name}"] = gait_rows[:, i]
        plant = CoupledPlant(self.params, NUMPY)
        u = [commands[:, 0], commands[:, 1], commands[:, 2], np.zeros(n),
             *(np.full(n, v) for v in NO_CONTACT)]
        outputs = plant.outputs([states[:, i] for i in range(states.shape[1])], u)
        columns.update({k: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()
                        for k, v in outputs.items()})
        for i, name in enumerate(("pulse_width", "valve_inflate", "valve_exhaust")):
            columns[f"controller.{name}"] = commands[:, i]
        columns["controller.theta_ref"] = np.concatenate(record.theta_ref)
        return pd.DataFrame(columns)


def _past_hand_over(gait: Sequence[float], cycles: int) -> bool:
    """Is this gait state armed again after cycle ``cycles - 1`` (or in cycle ``cycles``)? The
    hand-over to the post probe, the end of that pause, is then recorded."""
    return gait[_INDEX] >= cycles or (gait[_INDEX] == cycles - 1 and gait[_PHASE] == ARMED)


def run_compiled_triggered(scenario: Scenario, *, base_step: float = 1e-3,
                           substep: float = DEFAULT_SUBSTEP, t_max: float = 3600.0,
                           engine: str = "compiled",
                           progress: Callable[[float], None] | None = None) -> pd.DataFrame:
    """Simulate ``scenario.cycles`` triggered cycles (§4.4) and the pause after the last one.

    Parameters
    ----------
    scenario
        One of our controllers with its overrides, the plant's start values included; its gait
        runs in the triggered mode (``triggered = 1`` is set here).
    base_step
        Macro step [s] of the co-simulation this run stands for: the gait's trigger is checked
        at every one (see the module docstring). It must divide the sample period.
    substep
        Largest RK4 step [s]: each macro step takes ``ceil(base_step / substep)`` equal steps.
    t_max
        Stop there [s] if the cycles have not completed (a foot that never falls to the
        trigger angle); the caller counts the cycles.
    engine
        ``"compiled"`` (the generated C) or ``"reference"`` (:class:`ReferenceLoop`, scipy).
    progress
        Called with the simulated time after every chunk.

    Returns
    -------
    pandas.DataFrame
        A row every macro step from t = 0, with the columns the co-simulation records, up to
        (at least) the instant the gait is armed again after cycle ``scenario.cycles - 1``
        (or ``t_max``).

    Raises
    ------
    ParameterError
        Inconsistent parameters, IMU noise, a base step that does not divide the sample period.
    """
    if engine not in TRIGGERED_ENGINES:
        raise ValueError(f"engine must be one of {', '.join(TRIGGERED_ENGINES)}, got {engine!r}")
    run = _TriggeredRun(scenario, engine, float(base_step), float(substep))
    return run.run(scenario.cycles, float(t_max), progress)
