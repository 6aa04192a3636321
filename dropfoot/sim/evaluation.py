"""Score a controller setting over whole gait cycles, on either engine.

* ``engine="reference"``: the monolithic closed loop (:mod:`dropfoot.sim.closed_loop`), fast and
  free of coupling error: the inner loop of optimisation and sweeps;
* ``engine="cosim"``: the FMUs through the fmpy master (:mod:`dropfoot.sim.cosimulation`), which
  confirms an answer on the system a user actually deploys.

Both return the same per-cycle table (:func:`dropfoot.sim.metrics.cycle_metrics`), so their numbers
are directly comparable.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Mapping

import pandas as pd

from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim.metrics import W1, W2

__all__ = ["Evaluation", "evaluate", "reference_table"]


@dataclass(frozen=True)
class Evaluation:
    """Per-cycle metrics of one setting and their means (J as in ``summary.json``)."""

    controller: str
    engine: str
    cycles: pd.DataFrame
    parameters: dict = field(default_factory=dict)

    @property
    def J(self) -> float:
        """Mean per-cycle cost of eq. (20)."""
        return float(self.cycles["J"].mean())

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


def evaluate(controller: str, cycles: int, *,
             controller_params: Mapping[str, float] | None = None,
             plant: Mapping[str, Mapping[str, float]] | None = None,
             gait: Mapping[str, float] | None = None,
             engine: Literal["reference", "cosim"] = "reference",
             fmu_dir: Path | str = Path("build/fmus"), w1: float = W1,
             w2: float = W2) -> Evaluation:
    """Score ``controller`` with ``controller_params`` over ``cycles`` periodic gait cycles.

    Parameters
    ----------
    controller
        ``hybrid``, ``fes``, ``pam`` or ``none``.
    cycles
        Whole gait cycles to simulate.
    controller_params, plant, gait
        Overrides of the controller's own parameters, of the plant subsystems
        (``{"muscle": {...}, ...}``) and of the gait environment.
    engine
        ``"reference"`` (monolithic) or ``"cosim"`` (FMUs; built into ``fmu_dir`` if needed).
    w1, w2
        Weights of eq. (20).
    """
    from dropfoot.sim.metrics import cycle_metrics

    p_gait = make_params(GAIT, gait)
    if engine == "reference":
        from dropfoot.sim.closed_loop import reference_closed_loop

        result = reference_closed_loop(controller, cycles, plant=plant, gait=gait,
                                       controller_params=controller_params)
        table = cycle_metrics(reference_table(result), p_gait, w1, w2)
    elif engine == "cosim":
        from dropfoot.fmi.library import ensure_fmus
        from dropfoot.sim.cosimulation import SimulationSettings, run_simulation

        parameters = {k: dict(v) for k, v in (plant or {}).items()}
        if gait:
            parameters["gait"] = dict(gait)
        if controller_params:
            parameters["controller"] = dict(controller_params)
        settings = SimulationSettings(controller, cycles, parameters=parameters, w1=w1, w2=w2)
        run = run_simulation(settings, ensure_fmus(fmu_dir))
        table = run.cycles
    else:
        raise ValueError(f"engine must be 'reference' or 'cosim', got {engine!r}")
    return Evaluation(controller, engine, table, dict(controller_params or {}))
