"""The files of a run: their names, strict JSON, an output folder checked early, and staged
writes that leave nothing half-written.

A run is anything with ``timeseries``, ``cycles``, ``summary``, ``settings`` (``controller``,
``parameters``) and ``system`` attributes, e.g. :class:`dropfoot.sim.cosimulation.SimulationRun`.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from dropfoot.control.laws import CONTROLLER_NAMES
from dropfoot.errors import SettingsError

TIMESERIES_CSV = "timeseries.csv"
CYCLES_CSV = "cycles.csv"
SUMMARY_JSON = "summary.json"
SYSTEM_SSD = "SystemStructure.ssd"
"""The wiring of the run as SSP 1.0, readable by other SSP tools and by ``cosim.read_ssd``."""


def _json_safe(value: Any) -> Any:
    """NaN/inf become None (strict JSON), numpy scalars plain numbers."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_all(run: Any, folder: Path) -> list[Path]:
    from cosim.results import units_path, write_csv
    from cosim.ssp import write_ssd
    from dropfoot.io import plots

    timeseries = write_csv(run.timeseries, folder / TIMESERIES_CSV)
    paths = [timeseries, units_path(timeseries)]
    if run.system is not None:
        paths.append(write_ssd(run.system, folder / SYSTEM_SSD))
    run.cycles.to_csv(folder / CYCLES_CSV, index=False)
    paths.append(folder / CYCLES_CSV)
    text = json.dumps(_json_safe(run.summary), indent=2, allow_nan=False) + "\n"
    (folder / SUMMARY_JSON).write_text(text, encoding="utf-8")
    paths.append(folder / SUMMARY_JSON)
    gait = _gait(run.settings)
    paths += plots.all_figures(run.timeseries, run.cycles, folder,
                               label=_controller_label(run.settings.controller),
                               cycle_period=gait.cycle_period, t_swing=gait.t_swing)
    return paths


def _controller_label(controller: str) -> str:
    return controller if controller in CONTROLLER_NAMES else Path(controller).stem


def _gait(settings: Any) -> Any:
    from dropfoot.model.parameters import GAIT, make_params

    return make_params(GAIT, settings.parameters.get("gait"))


def prepare_output_dir(out_dir: Path | str) -> Path:
    """Check early that results can be written to ``out_dir`` (before a long run).

    Creates the parent folder if needed and a scratch folder beside ``out_dir`` (removed).

    Raises
    ------
    SettingsError
        When ``out_dir`` is a file or its parent cannot be created or written.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SettingsError(f"output path '{out_dir}' exists and is not a folder")
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent)).rmdir()
    except OSError as exc:
        raise SettingsError(f"cannot write into '{out_dir.parent}': "
                            f"{exc.strerror or exc}") from None
    return out_dir


def write_outputs(run: Any, out_dir: Path | str) -> list[Path]:
    """Write ``timeseries.csv``, ``cycles.csv``, ``summary.json``, the figures and the wiring
    (``SystemStructure.ssd``).

    Everything is first written into a temporary sibling folder and then moved into place, so
    a failure leaves nothing half-written. An existing ``out_dir`` keeps its other files; only
    the files written here are replaced.

    Parameters
    ----------
    run
        Result of :func:`run_simulation`.
    out_dir
        Target folder (created with its parents).

    Returns
    -------
    list of Path
        The files written, inside ``out_dir``.

    Raises
    ------
    OSError
        When the folder cannot be written (nothing is left behind but what was there before).
    """
    out_dir = prepare_output_dir(out_dir)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        written = _write_all(run, staging)
        if not out_dir.exists():
            os.rename(staging, out_dir)
        else:
            blocked = [out_dir / p.name for p in written if (out_dir / p.name).is_dir()]
            if blocked:  # checked before anything is replaced
                raise SettingsError(f"cannot replace '{blocked[0]}': it is a folder")
            for path in written:
                os.replace(path, out_dir / path.name)
            staging.rmdir()
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
    return [out_dir / p.name for p in written]
