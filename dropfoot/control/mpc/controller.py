"""The MPC controller, one sample at a time: estimate, then one real-time iteration.

At sample ``k`` (inputs ``θ``, ``θ̇``, cycle time, gauge pressure, as every controller of the
interface):

1. the EKF predicts over the last sample with the commands that acted there, then corrects
   with the measurements (on the first sample it starts from them);
2. the RTI solver takes one SQP step of eq. (19) over the horizon ``t_m``, the gait taken
   periodic from the cycle time;
3. the first command of the plan is returned (and remembered for step 1 of the next sample).

Loop timing
    A device loop's command does not act at its measurement's instant: the sensor frame is a
    few ms old when the controller reads it, the call takes some, the link some more. The host
    reports what it measures (:class:`LoopTiming`: the measurement's age, the last send delay;
    0 in the co-simulation master, where a sample's command acts from its sample on) and the
    parameter ``command_delay`` adds what it cannot see. Step 1 then runs from one
    measurement's instant to the next, the command before acting until the last one took over;
    step 2 starts from the estimate carried to where this sample's command will act, with the
    command in flight, its gait clock moved with it. Without this the filter sees each burst
    of FES act later and weaker than it predicts, and reads that as fatigue that it cannot
    unlearn while the muscle rests (commands 10 ms late in the monolithic loop: a rested
    muscle estimated 0.030 low, and the cost-to-go then gives up the FES; docs/mpc.md).

Everything a rollback must restore (estimate, covariance, plan, multipliers, the last command,
counters) is in :meth:`MpcController.snapshot` as plain lists.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Mapping

import numpy as np

from dropfoot.control.mpc.compiled import compiled_function
from dropfoot.control.mpc.estimator import Ekf, EkfSettings
from dropfoot.control.mpc.ocp import (
    FITNESS,
    CostWeights,
    Horizon,
    estimator_interval_function,
    fatigue_cost_to_go,
    horizon_samples,
    horizon_tables,
    stance_substeps,
    step_tables,
)
from dropfoot.control.mpc.rti import QP_SOLVERS, RtiSettings, RtiSolver
from dropfoot.control.mpc.spec import LoopTiming
from dropfoot.model.codegen import parameter_vector
from dropfoot.model.gait import reference_angle
from dropfoot.model.parameters import GAIT, MPC, make_params
from dropfoot.model.plant import PLANT_SUBSYSTEMS

__all__ = ["MpcController", "MpcOutput", "LoopTiming", "CO_SIMULATION", "model_parameters"]

CO_SIMULATION = LoopTiming()
"""The co-simulation master's loop: measurements of the sample instant, commands acting from
it."""


def model_parameters(plant: Mapping[str, Mapping[str, float]] | None = None
                     ) -> dict[str, SimpleNamespace]:
    """The prediction model's plant parameters: table defaults with ``plant`` overrides."""
    plant = plant or {}
    return {sub.name: make_params(sub.parameters, plant.get(sub.name)) for sub in
            PLANT_SUBSYSTEMS}


@dataclass(frozen=True)
class MpcOutput:
    """One sample's commands, the reference, and what the controller reports."""

    pulse_width: float
    valve_inflate: float
    valve_exhaust: float
    theta_ref: float
    x_hat: tuple[float, ...]
    solve_time: float
    overruns: int
    failures: int
    estimator_restarts: int


def _seconds(value: float) -> float:
    """A host's timing input as a duration: negative or not finite (a master that never set
    it right) counts as 0, the co-simulation's timing."""
    value = float(value)
    return value if math.isfinite(value) and value > 0.0 else 0.0


class MpcController:
    """Per-sample MPC of eq. (19) with its estimator.

    Parameters
    ----------
    ctrl
        The MPC's parameters (:data:`dropfoot.model.parameters.MPC`), overrides or namespace.
    plant
        Overrides of the prediction model's plant parameters (the patient as identified).
    gait
        Overrides of the gait parameters the model needs beyond the controller's timing (the
        contact's stiffness and damping).
    compiled
        Compile the model functions when a C compiler is found.

    Notes
    -----
    ``substeps`` and ``estimator_substeps`` are lower bounds: each model takes at least
    :func:`~dropfoot.control.mpc.ocp.stance_substeps` RK4 steps per sample, the fewest at
    which the patient's stance contact is stable (:attr:`horizon`, :attr:`estimator_horizon`
    say what was used).
    """

    def __init__(self, ctrl: Mapping[str, float] | SimpleNamespace | None = None,
                 plant: Mapping[str, Mapping[str, float]] | None = None,
                 gait: Mapping[str, float] | None = None, compiled: bool = True) -> None:
        self.ctrl = ctrl if isinstance(ctrl, SimpleNamespace) else make_params(MPC, ctrl)
        c = self.ctrl
        model = model_parameters(plant)
        self.gait = make_params(GAIT, {**(gait or {}), "cycle_period": c.cycle_period,
                                       "t_swing": c.t_swing})
        self.p = parameter_vector(model, self.gait)
        # A stiff or strongly damped stance contact (the paper-fit set's) makes the coarse
        # RK4 steps diverge: both models take at least the steps that keep it stable.
        stable = stance_substeps(c.sample_period, model["ankle"], self.gait)
        self.horizon = Horizon(horizon_samples(c.horizon, c.sample_period),
                               max(int(c.substeps), stable), c.sample_period)
        muscle, pam = model["muscle"], model["pam_valve"]
        weights = CostWeights(c.w1, c.w2, c.reg_pulse, c.reg_valve, c.u_max, pam.p_atm,
                              c.w_fatigue_terminal,
                              c.w_fatigue_to_go * fatigue_cost_to_go(c.w1, muscle.tau_rec))
        bounds = ((0.0, -np.inf, muscle.f_min, pam.p_atm, -np.inf, -np.inf),
                  (1.0, np.inf, 1.0, pam.p_atm + pam.p_supply, np.inf, np.inf))
        settings = RtiSettings(int(c.max_qp_iter), QP_SOLVERS[int(c.qp_solver)], c.deadline,
                               bool(c.realtime), muscle.u_threshold + muscle.u_corner, bounds)
        self.rti = RtiSolver(self.horizon, self.p, weights, settings, compiled)
        # The estimator's model: the same plant over one sample in finer RK4 steps (one
        # interval per sample is cheap); the stiff stance contact and toe-off inside a sample
        # are what the coarse prediction gets least right, and the filter would read that
        # error as a change of fitness.
        self.estimator_horizon = Horizon(1, max(int(c.estimator_substeps), stable),
                                         c.sample_period)
        interval, _ = compiled_function(
            estimator_interval_function(self.estimator_horizon.substeps), compiled)
        self.ekf = Ekf(interval, self.p, EkfSettings.from_parameters(c, model["muscle"],
                                                                     model["pam_valve"]))
        self.delay = float(c.command_delay)
        self.started = False
        self.last_u = np.zeros(3)
        """The command of the last sample."""
        self.in_flight = np.zeros(3)
        """The command of the sample before (acting until the last one took over)."""
        self.last_cycle_time = 0.0
        self.last_age = 0.0
        """The last sample's :attr:`LoopTiming.sensor_age`."""

    @property
    def engine(self) -> str:
        """``"compiled"`` or ``"evaluator"``: how the model functions run."""
        return self.rti.engine

    def sample(self, theta: float, theta_dot: float, cycle_time: float,
               pressure: float, start: float | None = None,
               timing: LoopTiming = CO_SIMULATION) -> MpcOutput:
        """Commands for the sample starting now (see the module docstring); the real-time
        deadline counts from ``start`` (``time.perf_counter()``; default: this call), so a
        host's own work before it (the FMU's snapshot for a rollback) counts too.
        ``timing``: what the host measured of its loop (none: the co-simulation's)."""
        if start is None:
            start = time.perf_counter()
        measured = np.array([theta, theta_dot, pressure], dtype=float)
        age, send_delay = _seconds(timing.sensor_age), _seconds(timing.last_send_delay)
        if self.started:
            self.ekf.predict(*self._last_sample(age, send_delay))
            self.ekf.update(measured)
        else:
            self.ekf.start(measured, self.ctrl.fitness_guess, self.ctrl.sigma_fitness_start)
            self.started = True
        # the plan starts when this sample's command acts: the estimate carried there with
        # the command in flight, this send taken to be as late as the last one
        ahead = age + self._acting_after_tick(send_delay)
        measured_at = cycle_time - age
        x_start = self.ekf.estimate
        if ahead > 0.0:
            steps = self.estimator_horizon.substeps
            x_start = self.ekf.predicted(np.tile(self.last_u[:, None], steps),
                                         self._part(measured_at, ahead, steps))
        data = horizon_tables(self.horizon, measured_at + ahead, self.gait, self.ctrl)
        u = self.rti.step(x_start, data, start)
        self.in_flight, self.last_u = self.last_u, u
        self.last_cycle_time, self.last_age = cycle_time, age
        stats = self.rti.stats
        return MpcOutput(float(u[0]), float(u[1]), float(u[2]),
                         float(reference_angle(cycle_time, self.gait.cycle_period)),
                         tuple(float(v) for v in self.ekf.estimate), stats.last_time,
                         stats.overruns, stats.failures, self.ekf.restarts)

    def _acting_after_tick(self, send_delay: float) -> float:
        """Seconds from a tick to its command acting: the host's send delay and the
        ``command_delay`` beyond it, within one sample."""
        return min(send_delay + self.delay, self.horizon.period)

    def _last_sample(self, age: float, last_send_delay: float
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The commands that acted between the last measurement and this one (``age`` old),
        one per RK4 step, with the step table: the one before until the last one took over,
        the estimator's steps shared between the two parts by their lengths."""
        steps = self.estimator_horizon.substeps
        length = self.horizon.period + self.last_age - age
        switch = min(self.last_age + self._acting_after_tick(last_send_delay), length)
        start = self.last_cycle_time - self.last_age
        first = 0 if switch <= 0.0 else steps if switch >= length else min(
            max(int(round(steps * switch / length)), 1), steps - 1)
        commands = np.empty((len(self.last_u), steps))
        commands[:, :first] = self.in_flight[:, None]
        commands[:, first:] = self.last_u[:, None]
        parts = [self._part(start, switch, first),
                 self._part(start + switch, length - switch, steps - first)]
        return commands, np.hstack([part for part in parts if part is not None])

    def _part(self, cycle_time: float, duration: float, steps: int) -> Any:
        """The step table of ``steps`` RK4 steps over ``duration`` from ``cycle_time`` (None
        for no steps)."""
        if steps == 0:
            return None
        return step_tables(cycle_time, duration, steps, self.gait, bool(self.ctrl.triggered))

    @property
    def fitness_estimate(self) -> float:
        """The estimator's current fitness, in ``[f_min, 1]``."""
        return float(self.ekf.estimate[FITNESS])

    # -- rollback ------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Everything the next samples depend on, as JSON-able lists."""
        rti = self.rti
        return {"started": self.started, "last_u": self.last_u.tolist(),
                "in_flight": self.in_flight.tolist(), "last_cycle_time": self.last_cycle_time,
                "last_age": self.last_age,
                "x_hat": self.ekf.x.tolist(),
                "cov": self.ekf.cov.tolist(),
                "x_plan": None if rti.x_plan is None else rti.x_plan.tolist(),
                "u_plan": None if rti.u_plan is None else rti.u_plan.tolist(),
                "lam_g": rti.lam_g.tolist(), "lam_x": rti.lam_x.tolist(),
                "counters": [rti.stats.ticks, rti.stats.overruns, rti.stats.failures],
                "estimator_restarts": self.ekf.restarts}

    def restore(self, state: Mapping[str, Any]) -> None:
        """Return to a :meth:`snapshot`."""
        rti = self.rti
        self.started = bool(state["started"])
        self.last_u = np.asarray(state["last_u"], float)
        self.in_flight = np.asarray(state["in_flight"], float)
        self.last_cycle_time = float(state["last_cycle_time"])
        self.last_age = float(state["last_age"])
        self.ekf.x = np.asarray(state["x_hat"], float)
        self.ekf.cov = np.asarray(state["cov"], float)
        rti.x_plan = None if state["x_plan"] is None else np.asarray(state["x_plan"], float)
        rti.u_plan = None if state["u_plan"] is None else np.asarray(state["u_plan"], float)
        rti.lam_g = np.asarray(state["lam_g"], float)
        rti.lam_x = np.asarray(state["lam_x"], float)
        rti.stats.ticks, rti.stats.overruns, rti.stats.failures = (int(v) for v in
                                                                   state["counters"])
        self.ekf.restarts = int(state["estimator_restarts"])
