"""The scalar results of a run and the settings used: what summary.json holds."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dropfoot._version import __version__
from dropfoot.fmi.build import source_commit
from dropfoot.fmi.library import fmu_build_commit
from dropfoot.sim.metrics import DEFAULT_J_HORIZON, J_HORIZONS, horizon_cost

_COST_DEFINITION = ("the per-cycle cost of eq. (20) is the integral over swing of "
                    "(theta_ref - theta)^2 [deg^2 s] + w1 * integral of (1 - fitness)^2 [s] + "
                    "w2 * integral of p^2 [kPa^2 s], trapezoidal rule on the recorded samples")


def _mean(values: pd.Series) -> float:
    values = values.to_numpy(float)
    return float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")


def summary(cycles: pd.DataFrame, settings: Any, *, wall_time_s: float,
            simulated_time_s: float, controller_fmu: Path | str | None = None,
            sample_period: float | None = None, sample_period_source: str | None = None,
            fmu_dir: Path | str | None = None) -> dict[str, Any]:
    """Scalar results of a run and the settings used (what ``summary.json`` holds).

    ``J`` and its terms aggregate the per-cycle costs of eq. (20) under the reading
    ``settings.J_horizon`` (default the **mean per cycle**; ``J_horizon`` and ``J_definition``
    say which), and ``J == J_tracking + J_fatigue + J_pressure``. ``J_by_horizon`` holds J
    under every reading of :data:`~dropfoot.sim.metrics.J_HORIZONS`. ``real_time_factor`` is
    simulated time over wall time (above 1: faster than real time).
    """
    horizon = getattr(settings, "J_horizon", DEFAULT_J_HORIZON)
    costs = horizon_cost(cycles, horizon)
    notes = []
    if sample_period_source and sample_period_source.startswith("assumed"):
        notes.append(f"controller sample period {sample_period_source}")
    accuracy = cycles["accuracy"]
    fmu_commit = fmu_build_commit(controller_fmu) if controller_fmu else None
    return {
        **costs,
        "J_horizon": horizon,
        "J_definition": f"{J_HORIZONS[horizon]}; {_COST_DEFINITION}",
        "J_by_horizon": {name: horizon_cost(cycles, name)["J"] for name in J_HORIZONS},
        "w1": settings.w1,
        "w2": settings.w2,
        "accuracy_mean": _mean(accuracy),
        "accuracy_first": float(accuracy.iloc[0]) if len(accuracy) else float("nan"),
        "accuracy_last": float(accuracy.iloc[-1]) if len(accuracy) else float("nan"),
        "accuracy_definition": "eq. (23) over each cycle's swing samples [%], theta_base = "
                               "ankle angle at the first swing sample, reference gait.theta_ref",
        "fatigue_final": float(cycles["fatigue"].iloc[-1]) if len(cycles) else float("nan"),
        "constraint_violations": int(cycles["violations"].sum()),
        "constraint_definition": "recorded samples with pulse width outside 0..300 us or PAM "
                                 "gauge pressure outside 0..600 kPa (eq. 18)",
        "wall_time_s": wall_time_s,
        "simulated_time_s": simulated_time_s,
        "real_time_factor": simulated_time_s / wall_time_s if wall_time_s > 0 else float("inf"),
        "cycles": len(cycles),
        "controller": settings.controller,
        "controller_fmu": str(controller_fmu) if controller_fmu else None,
        "sample_period_s": sample_period,
        "sample_period_source": sample_period_source,
        "notes": notes,
        "settings": {
            "controller": settings.controller,
            "cycles": settings.cycles,
            "base_step": settings.base_step,
            "record_interval": settings.record_interval,
            "algorithm": settings.algorithm,
            "J_horizon": horizon,
            "parameters": settings.parameters,
            "parameter_set": getattr(settings, "parameter_set", None),
            "fmu_dir": str(fmu_dir) if fmu_dir is not None else None,
            "commit": source_commit(),
            "fmu_commit": fmu_commit,
            "version": __version__,
        },
    }
