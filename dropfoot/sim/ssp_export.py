"""``dropfoot export-ssp`` and ``dropfoot run-ssp``: the wired orthosis as a portable SSP archive.

``export-ssp`` writes the system that ``dropfoot simulate`` runs (gait environment, a controller
FMU, the plant FMUs, the parameter bindings) as one self-contained ``.ssp``
(:func:`cosim.ssp_archive.write_ssp`) with its default experiment: ``cycles`` gait cycles and
the fixed macro step, in the annotations libcosim and OMSimulator read. Every FMU steps with
that macro step; the controller FMUs sample at 40 Hz themselves (zero-order hold), so a master
needs no per-component step (``docs/cosimulation.md``).

``run-ssp`` runs any such archive in this project's master and writes ``timeseries.csv``: the
way to check an archive, ours or another tool's, before handing it on. Its wiring is checked
first, and every problem (a broken connection, a unit mismatch) is reported before anything
runs.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

from cosim.master import Master
from cosim.results import write_csv
from cosim.ssp import Experiment
from cosim.ssp_archive import open_ssp, write_ssp
from dropfoot.errors import SettingsError
from dropfoot.fmi.library import ensure_fmus
from dropfoot.io.outputs import TIMESERIES_CSV, prepare_output_dir
from dropfoot.sim.cosimulation import SimulationSettings, check_settings, prepare_run
from dropfoot.system.scenario import Scenario

__all__ = ["export_orthosis_ssp", "run_ssp"]


def export_orthosis_ssp(out: Path | str, scenario: Scenario,
                        base_step: float | None = None,
                        fmu_dir: Path | str = "build/fmus") -> Path:
    """Write the orthosis of ``scenario`` as an ``.ssp`` archive.

    Parameters
    ----------
    out
        The archive to write (``.ssp``).
    scenario
        The controller (ours or any controller FMU), the parameter overrides (written as
        parameter bindings) and the gait cycles of the default experiment (``stopTime = cycles
        * cycle_period``).
    base_step
        The fixed macro step [s]; must divide the controller's sample period (default: that of
        ``dropfoot simulate``, :class:`dropfoot.sim.cosimulation.SimulationSettings`).
    fmu_dir
        Folder of the FMUs (built there when missing or stale).

    Raises
    ------
    dropfoot.errors.SettingsError, dropfoot.errors.ParameterError, cosim.errors.WiringError
        Bad settings, parameters or controller FMU, before anything is written.
    """

    if base_step is None:
        base_step = SimulationSettings.base_step
    settings = SimulationSettings.from_scenario(scenario, base_step=base_step,
                                                record_interval=base_step)
    check_settings(settings)  # before a build
    fmu_dir = ensure_fmus(fmu_dir, announce=lambda text: print(text, file=sys.stderr))
    run = prepare_run(settings, fmu_dir)  # the checks of 'dropfoot simulate'
    system = run.system
    system.experiment = Experiment(0.0, run.t_end, base_step)
    return write_ssp(system, out)


def run_ssp(ssp: Path | str, out_dir: Path | str, stop_time: float | None = None,
            base_step: float | None = None, feedthrough: bool = True,
            progress: Callable[[float], None] | None = None) -> Path:
    """Run an ``.ssp`` archive (or ``.ssd``) in our master; write ``out_dir/timeseries.csv``.

    The stop time and step default to the archive's default experiment.

    Raises
    ------
    cosim.errors.WiringError
        The archive or its wiring is broken (every problem listed).
    dropfoot.errors.SettingsError
        No stop time or step given here or in the archive.
    cosim.errors.CosimError
        An FMU failed during the run.
    """

    out = prepare_output_dir(out_dir)  # before a long run
    with open_ssp(ssp) as system:
        experiment = system.experiment
        if experiment is not None and experiment.start_time != 0.0:
            raise SettingsError(f"{ssp}: DefaultExperiment startTime = "
                                f"{experiment.start_time:g} s; this master runs from t = 0 only")
        stop = stop_time if stop_time is not None else getattr(experiment, "stop_time", None)
        step = base_step if base_step is not None else getattr(experiment, "step_size", None)
        missing = [(what, source, option) for what, value, source, option in (
            ("stop time", stop, "DefaultExperiment stopTime", "--stop-time"),
            ("step", step, "osp:FixedStepAlgorithm baseStepSize", "--base-step"))
            if value is None]
        if missing:
            raise SettingsError(f"{ssp} states no " + " and no ".join(
                f"{what} ({source}): give {option}" for what, source, option in missing))
        with Master(system, step, feedthrough=feedthrough) as master:  # checks the wiring first
            frame = master.run(stop, progress=progress)
            units = master.units()
    out.mkdir(exist_ok=True)
    return write_csv(frame, out / TIMESERIES_CSV, units)
