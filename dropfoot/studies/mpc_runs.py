"""The MPC (issue 13) as an optional controller of ``study`` and ``cohort``.

The model-predictive controller of eq. (19) is not a Table 3 controller: it has no gains to
tune, and its FMU runs casadi in the co-simulation, so the studies run it through the
monolithic closed loop (:func:`dropfoot.sim.mpc_loop.sampled_closed_loop`: the reference
plant at tight tolerance, the controller sampled at 40 Hz, seeing θ, θ̇, the gauge pressure
and the cycle time only), scored by the same :func:`dropfoot.sim.metrics.cycle_metrics` as
every other row. Its prediction model is the patient it is run on (the identified patient's
set; ``model_mismatch`` is not modelled here).

A task is picklable, so any :mod:`dropfoot.studies.executor` executor runs it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import pandas as pd

from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import DEFAULT_J_HORIZON, cycle_metrics, horizon_cost
from dropfoot.sim.mpc_loop import sampled_closed_loop

__all__ = ["MPC_CONTROLLER", "MPC_ENGINE", "MpcTask", "run_mpc_task", "mpc_summary"]

MPC_CONTROLLER = "mpc"
"""The name of the MPC's row in ``study.csv`` and ``cohort.csv``."""
MPC_ENGINE = "reference plant, per-sample MPC (dropfoot.sim.mpc_loop)"
"""Where the MPC's rows are simulated (recorded with them)."""


@dataclass(frozen=True)
class MpcTask:
    """One MPC run: the patient (plant and gait overrides), gait cycles, MPC overrides."""

    plant: Mapping[str, Mapping[str, float]]
    gait: Mapping[str, float]
    cycles: int
    mpc: Mapping[str, float] = field(default_factory=dict)

    @classmethod
    def from_scenario(cls, scenario: Any, mpc: Mapping[str, float] | None = None) -> "MpcTask":
        """The patient and cycles of a :class:`~dropfoot.system.scenario.Scenario`."""
        return cls({c: dict(v) for c, v in scenario.plant().items()},
                   dict(scenario.component("gait")), int(scenario.cycles), dict(mpc or {}))


def run_mpc_task(task: MpcTask) -> dict[str, Any]:
    """Simulate one MPC run and score it per cycle.

    Returns
    -------
    dict
        ``cycles`` (:func:`~dropfoot.sim.metrics.cycle_metrics`), ``table`` (the recorded
        time series with the co-simulation's column names), ``wall_time_s``, the solver's
        ``ticks``, ``failures``, ``overruns`` and each tick's ``solve_times`` [s], and the
        prediction's RK4 ``substeps`` per sample.
    """
    from dropfoot.control.mpc.controller import MpcController  # casadi: only when asked for

    started = time.perf_counter()
    plant = {c: dict(v) for c, v in task.plant.items()}
    gait = dict(task.gait)
    # the controller's gait timing is the gait's (one setting, as the orthosis binds it)
    timing = make_params(GAIT, gait)
    mpc = {"cycle_period": timing.cycle_period, "t_swing": timing.t_swing, **task.mpc}
    controller = MpcController(mpc, plant=plant, gait=gait)
    result, _ = sampled_closed_loop(controller.sample, task.cycles, plant=plant, gait=gait,
                                    sample_period=controller.ctrl.sample_period)
    table = reference_table(result)
    stats = controller.rti.stats
    return {"cycles": cycle_metrics(table, timing), "table": table,
            "wall_time_s": time.perf_counter() - started, "ticks": stats.ticks,
            "failures": stats.failures, "overruns": stats.overruns,
            "solve_times": list(stats.solve_times), "substeps": controller.horizon.substeps}


def mpc_summary(cycles: pd.DataFrame, wall_time_s: float,
                J_horizon: str = DEFAULT_J_HORIZON) -> dict[str, Any]:
    """The summary keys a study row reads (as ``summary.json`` of ``dropfoot simulate``): J
    and its terms under ``J_horizon``, the mean accuracy, the wall time."""
    return {**horizon_cost(cycles, J_horizon), "J_horizon": J_horizon,
            "accuracy_mean": float(cycles["accuracy"].mean()), "wall_time_s": wall_time_s}
