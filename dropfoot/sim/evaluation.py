"""Score a controller setting over whole gait cycles, on any engine.

* ``engine="compiled"``: the closed loop generated from the shared equations and compiled
  (:mod:`dropfoot.sim.compiled`, docs/engines.md), about 500x faster than the reference and
  within 1e-5 of its J: the inner loop of optimisation, sweeps and cohorts;
* ``engine="reference"``: the monolithic closed loop on scipy at tight tolerances
  (:mod:`dropfoot.sim.closed_loop`), free of coupling error: the ground truth of the tests;
* ``engine="cosim"``: the FMUs through the fmpy master (:mod:`dropfoot.sim.cosimulation`), which
  confirms an answer on the system a user actually deploys.

All return the same per-cycle table (:func:`dropfoot.sim.metrics.cycle_metrics`), so their
numbers are directly comparable.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pandas as pd

from dropfoot.fmi.library import ensure_fmus
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.cosimulation import SimulationSettings, run_simulation
from dropfoot.sim.metrics import (
    DEFAULT_J_HORIZON,
    W1,
    W2,
    check_horizon,
    cycle_metrics,
    horizon_cost,
)
from dropfoot.system.scenario import Scenario

__all__ = ["Evaluation", "evaluate", "reference_table"]


@dataclass(frozen=True)
class Evaluation:
    """Per-cycle metrics of one setting and their aggregates (J as in ``summary.json``)."""

    controller: str
    engine: str
    cycles: pd.DataFrame
    parameters: dict = field(default_factory=dict)
    J_horizon: str = DEFAULT_J_HORIZON
    """The reading of J's horizon (:data:`~dropfoot.sim.metrics.J_HORIZONS`)."""

    @property
    def costs(self) -> dict[str, float]:
        """J of eq. (20) and its terms under :attr:`J_horizon`."""
        return horizon_cost(self.cycles, self.J_horizon)

    @property
    def J(self) -> float:
        """The cost of eq. (20) over the run under :attr:`J_horizon` (default: mean per
        cycle)."""
        return self.costs["J"]

    @property
    def accuracy_mean(self) -> float:
        """Mean per-cycle tracking accuracy of eq. (23) [%]."""
        return float(self.cycles["accuracy"].mean())


def reference_table(result) -> pd.DataFrame:
    """A :class:`~dropfoot.sim.reference.SimulationResult` as the master's DataFrame layout."""
    frame = pd.DataFrame({"time": result.time})
    for name, values in result.signals.items():
        frame[name] = values
    return frame


ENGINES = ("compiled", "reference", "cosim")
"""The engines a setting can be scored on: the compiled closed loop (fast, for searches), the
scipy reference (ground truth) and the FMU co-simulation (what the device runs)."""


def evaluate(scenario: Scenario, *,
             engine: Literal["compiled", "reference", "cosim"] = "reference",
             fmu_dir: Path | str = Path("build/fmus"), w1: float = W1,
             w2: float = W2, J_horizon: str = DEFAULT_J_HORIZON) -> Evaluation:
    """Score one of our controllers over the scenario's periodic gait cycles.

    Parameters
    ----------
    scenario
        ``hybrid``, ``fes``, ``pam`` or ``none`` with its overrides (controller, plant, gait)
        and number of cycles.
    engine
        ``"compiled"``, ``"reference"`` (monolithic, scipy) or ``"cosim"`` (FMUs; built into
        ``fmu_dir`` if needed).
    w1, w2
        Weights of eq. (20).
    J_horizon
        How the per-cycle costs make :attr:`Evaluation.J`: ``"mean"``, ``"first"`` or
        ``"sum"`` (:data:`~dropfoot.sim.metrics.J_HORIZONS`).

    Raises
    ------
    ValueError
        An unknown engine or J horizon, or a scenario whose controller is not one of ours.
    """
    check_horizon(J_horizon)
    if scenario.controller_name is None:
        raise ValueError(f"evaluate scores our controllers only, not '{scenario.controller}'")
    if engine == "compiled":
        from dropfoot.sim.compiled import run_compiled

        table = cycle_metrics(reference_table(run_compiled(scenario)), scenario.gait, w1, w2)
    elif engine == "reference":

        result = reference_closed_loop(scenario.controller, scenario.cycles,
                                       plant=scenario.plant() or None,
                                       gait=scenario.component("gait") or None,
                                       controller_params=scenario.component("controller"))
        table = cycle_metrics(reference_table(result), scenario.gait, w1, w2)
    elif engine == "cosim":

        settings = SimulationSettings.from_scenario(scenario, w1=w1, w2=w2,
                                                    J_horizon=J_horizon)
        table = run_simulation(settings, ensure_fmus(fmu_dir)).cycles
    else:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    return Evaluation(scenario.controller, engine, table, scenario.component("controller"),
                      J_horizon)
