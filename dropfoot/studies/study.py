"""The paper's long-run study (§4.3, Figs. 7-9): FES, PAM and hybrid over many gait cycles.

``dropfoot study --cycles 60 --out DIR`` does, for each of the controllers ``fes``, ``pam`` and
``hybrid``:

1. **Parameters.** Read from an ``optimum_<controller>.csv`` (or ``.ssv``) written by
   ``dropfoot optimize`` (``--gains``, :mod:`dropfoot.studies.gains`); otherwise, by default,
   found by :func:`dropfoot.studies.tuning.optimize` (on the compiled closed loop, small
   settings: population 4, 4 generations, ``--optimize-cycles`` cycles per evaluation,
   seeded, started from the paper's Table 3; the hybrid also from the FES and PAM settings,
   found first: :func:`dropfoot.studies.tuning.hybrid_starts`); or, with ``--no-optimize``,
   the paper's Table 3 values.
   Everything else (patient, device, gait) is the parameter set ``--params`` (default
   ``physiological``), for the optimiser and the co-simulations alike; its controller values,
   if it has any, are not used (controller gains come from ``--gains`` only).
2. **Co-simulation.** The full FMU co-simulation of ``--cycles`` gait cycles
   (:func:`dropfoot.sim.cosimulation.run_simulation`, 1 ms Jacobi, the defaults of ``dropfoot
   simulate``), scored per cycle by :func:`dropfoot.sim.metrics.cycle_metrics`.

and, with ``with_mpc`` (``--with-mpc``), adds the model-predictive controller of eq. (19) as a
fourth row ``mpc`` (:mod:`dropfoot.studies.mpc_runs`: no gains to obtain; simulated on the
reference plant with the per-sample MPC, predicting the ``--params`` patient, and scored by the
same per-cycle metrics, J under the same horizon reading). Without it the rows and files are
those of the three controllers only.

It writes into ``DIR``:

* ``fig7_study.png``: ankle angle over the **last** cycle for the three controllers, with the
  reference (as the paper's Fig. 7);
* ``fig8_study.png``: tracking accuracy of eq. (23) per cycle, one line per controller (Fig. 8);
* ``fig9_study.png``: fatigue ``1 - fitness`` per cycle for FES and hybrid (and the MPC), each
  one's plateau marked, or, where there is none, its final value and the extrapolated
  asymptote (Fig. 9);
* ``study.csv``: one row per controller (columns below); ``cycles_<controller>.csv``: the
  per-cycle table of each run; ``study.json``: the settings and the definitions used.

Columns of ``study.csv``
------------------------
``controller``, ``parameter_source``, the parameters ``kp``, ``ki``, ``kd``, ``t_pc``, ``t_pr`` (NaN
where the controller has no such parameter), ``J`` (mean per cycle of eq. (20) over the co-simulated
cycles, as ``summary.json`` of ``dropfoot simulate``; deg, kPa, s), its terms ``J_tracking``,
``J_fatigue``, ``J_pressure``, ``J_first`` and ``J_last`` (the first and the last cycle's J),
``J_horizon`` (the reading of ``J``: ``mean``, docs/equations.md §8), ``accuracy_mean``,
``accuracy_first``, ``accuracy_last`` (eq. 23, %), ``accuracy_change`` (the change from the first to
the last cycle of a least-squares line through the per-cycle accuracies, in percentage points: less
noisy than last minus first), ``fatigue_final``, ``fatigue_plateau``, ``plateau_reached``,
``plateau_cycle``, ``fatigue_change_window``, ``fatigue_extrapolated`` (below), ``violations``
(samples outside eq. 18), ``cycles``, ``J_tuning`` and ``tuning_cycles`` (the optimiser's J on its
engine, where the parameters were optimised or read from a file that has it), ``evaluations`` and
``wall_time_s`` of the co-simulation.

Fatigue plateau
---------------
Fatigue is ``1 - fitness`` at the end of each cycle (:func:`dropfoot.sim.metrics.cycle_metrics`);
it lies in ``[0, 1 - f_min]``. Let ``F_1 .. F_N`` be those values and ``w = 10`` cycles
(:data:`PLATEAU_WINDOW`). The **change over the last w cycles** is
``max(F_{N-w} .. F_N) - min(F_{N-w} .. F_N)`` (w + 1 values: the end of cycle ``N - w`` to the
end of cycle ``N``), reported relative to ``F_N`` as ``fatigue_change_window``. The plateau is
**reached** when that change is at most 2 % of ``F_N`` (:data:`PLATEAU_TOLERANCE`; a fatigue
that stays exactly 0, as with no stimulation, is a plateau at 0). Then ``fatigue_plateau =
F_N`` and ``plateau_cycle`` is its onset: the first cycle of the earliest window from which on
every window of ``w`` cycles, up to the last, is flat by that criterion (counted from 0, as
``cycles.csv`` and the figures count cycles). Otherwise
``plateau_reached`` is false and ``fatigue_plateau`` is NaN: the run is too short to show a
plateau, and ``fatigue_final`` (always reported) is only a lower bound of it for a rising
fatigue. With fewer than ``w + 1`` cycles the plateau cannot be judged and is never reported as
reached.

``fatigue_extrapolated`` estimates where a rising fatigue is heading: the last ``w`` increments
``d_k = F_k - F_{k-1}`` (all of them in a shorter run; at least 3) are fitted by
``d_k = c r^k`` (least squares on ``log d_k``, all of one sign); when ``0 < r < 1`` the
asymptote is ``F_N + d_N r / (1 - r)``, else (and when that lies outside ``[0, 1 - f_min]``)
NaN. Eq. (1) is linear in fitness for a given stimulation, so a cycle repeated identically
approaches its periodic state geometrically and the estimate is exact; a controller that raises
its stimulation as the muscle tires makes it an estimate only. It is **not** a plateau and is
never reported as one.
"""
from __future__ import annotations

import json
import math
import sys
import time as _time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from dropfoot._version import __version__
from dropfoot.errors import StudyError
from dropfoot.fmi.build import source_commit
from dropfoot.fmi.library import ensure_fmus
from dropfoot.io.outputs import json_safe, prepare_output_dir
from dropfoot.io.plots import HLine, new_figure, per_cycle_figure, place_legend, save_figure
from dropfoot.io.progress import Progress
from dropfoot.model.parameters import CONTROLLERS, GAIT, MUSCLE, make_params
from dropfoot.sim.cosimulation import SimulationSettings, run_simulation
from dropfoot.sim.metrics import cycle_segments
from dropfoot.studies import tuning
from dropfoot.studies.executor import SerialExecutor
from dropfoot.studies.gains import ControllerSetting, read_gains
from dropfoot.studies.mpc_runs import MPC_CONTROLLER, MPC_ENGINE, MpcTask, mpc_summary, run_mpc_task
from dropfoot.studies.plateau import (
    PLATEAU_TOLERANCE,
    PLATEAU_WINDOW,
    FatiguePlateau,
    fatigue_plateau,
    fitted_change,
)
from dropfoot.studies.search_defaults import STUDY_MAXITER, STUDY_POPSIZE
from dropfoot.studies.tuning import TUNED, hybrid_starts, pid_form_of, tuned_names
from dropfoot.system.parameter_files import ParamsSpec, load_parameter_set
from dropfoot.system.scenario import Scenario

__all__ = ["STUDY_CONTROLLERS", "PARAMETER_COLUMNS", "STUDY_COLUMNS", "FIGURE_FILES",
           "ControllerSetting", "paper_parameters", "read_gains_files", "obtain_parameters",
           "CosimTask", "run_cosim_task", "StudyResult", "run_study",
           "fig7_study", "fig8_study", "fig9_study"]

STUDY_CONTROLLERS = ("fes", "pam", "hybrid")
"""The controllers compared, in the order of the rows of ``study.csv``."""
PARAMETER_COLUMNS: tuple[str, ...] = tuple(dict.fromkeys(
    name for form in (0.0, 1.0) for controller in TUNED
    for name in tuned_names(controller, form)))
"""Every tuned parameter under either PID form (:func:`dropfoot.studies.tuning.tuned_names`),
in table order; a controller leaves the others empty."""
FIGURE_FILES = ("fig7_study.png", "fig8_study.png", "fig9_study.png")
STUDY_CSV = "study.csv"
STUDY_JSON = "study.json"
STUDY_COLUMNS = (
    "controller", "parameter_source", *PARAMETER_COLUMNS,
    "J", "J_tracking", "J_fatigue", "J_pressure", "J_first", "J_last", "J_horizon",
    "accuracy_mean", "accuracy_first", "accuracy_last", "accuracy_change",
    "fatigue_final", "fatigue_plateau", "plateau_reached", "plateau_cycle",
    "fatigue_change_window", "fatigue_extrapolated",
    "violations", "cycles", "J_tuning", "tuning_cycles", "evaluations", "wall_time_s",
)
"""Columns of ``study.csv``, in order."""
_COLOURS = {"fes": "tab:orange", "pam": "tab:blue", "hybrid": "tab:green",
            MPC_CONTROLLER: "tab:purple"}
_LABELS = {"fes": "FES only", "pam": "PAM only", "hybrid": "hybrid", MPC_CONTROLLER: "MPC"}


# ------------------------------------------------------------------------------- parameters
def paper_parameters(controller: str, pid_form: float | None = None) -> dict[str, float]:
    """The paper's Table 3 values of ``controller``'s tuned parameters (our table defaults),
    named for the PID form ``pid_form`` (default: the table's), with ``pid_form`` itself when
    the controller has a PID."""
    table = {p.name: float(p.default) for p in CONTROLLERS[controller]}
    if "pid_form" not in table:
        return {name: table[name] for name in TUNED[controller]}
    form = table["pid_form"] if pid_form is None else float(pid_form)
    return {"pid_form": form, **{name: table[name] for name in tuned_names(controller, form)}}


def read_gains_files(paths: Iterable[Path | str],
                     controllers: Sequence[str] = STUDY_CONTROLLERS
                     ) -> dict[str, ControllerSetting]:
    """The gains of the study's controllers in ``--gains`` files
    (:func:`dropfoot.studies.gains.read_gains`), checked before anything long runs.

    Raises
    ------
    dropfoot.errors.GainsFileError
        A bad file, or one controller in two files.
    """
    return read_gains(paths, controllers)


def obtain_parameters(controllers: Sequence[str] = STUDY_CONTROLLERS, *,
                      gains_files: Iterable[Path | str] = (), optimize: bool = True,
                      optimize_cycles: int = 60, popsize: int = STUDY_POPSIZE,
                      maxiter: int = STUDY_MAXITER, seed: int = 1, executor=None,
                      engine: str = "compiled",
                      progress_factory: Callable[[str], Any] | None = None,
                      params: ParamsSpec = "physiological"
                      ) -> dict[str, ControllerSetting]:
    """The parameters of each controller: from a file, else optimised, else Table 3.

    Parameters
    ----------
    controllers
        Which controllers (of :data:`STUDY_CONTROLLERS`).
    gains_files
        ``optimum_<controller>.csv`` (or ``.ssv``) files of ``dropfoot optimize``; a controller
        given in none of them is optimised (``optimize``) or takes the paper's Table 3 values.
    optimize, optimize_cycles, popsize, maxiter, seed, engine
        Whether and how to run :func:`dropfoot.studies.tuning.optimize` (started from Table 3; the
        hybrid also from the FES and PAM settings, which are obtained first), and the engine it
        scores candidates on (``compiled`` or ``reference``, docs/engines.md).
    executor
        Where the optimiser's generations are evaluated (``None``: in this process).
    progress_factory
        ``progress_factory(description)`` returns a progress callback ``(done, total)`` with a
        ``close()`` method, or None; called once per optimisation.
    params
        The parameter set the controllers are tuned on (its controller values are not used).

    Raises
    ------
    dropfoot.errors.GainsFileError
        A bad gains file, or one controller in two files.
    """

    params = load_parameter_set(params).without_controller()
    from_files = read_gains_files(gains_files, controllers)
    settings: dict[str, ControllerSetting] = {}
    # Single-actuator controllers first: their optima seed the hybrid search.
    for name in sorted(controllers, key=lambda c: c == "hybrid"):
        if name in from_files:
            settings[name] = from_files[name]
        elif not optimize:
            settings[name] = ControllerSetting(name, paper_parameters(name), "paper Table 3")
        else:
            bar = progress_factory(f"optimize {name}") if progress_factory else None
            starts = [paper_parameters(name)]
            seeds = [c for c in ("fes", "pam") if name == "hybrid" and c in settings]
            if seeds:
                starts += hybrid_starts(*(settings[c].parameters if c in settings else None
                                          for c in ("fes", "pam")),
                                        period=make_params(GAIT, params.values("gait"))
                                        .cycle_period,
                                        pid_form=pid_form_of(name, starts[0]))
            started_from = "Table 3" + (f" and the {' and '.join(c.upper() for c in seeds)} "
                                        f"settings" if seeds else "")
            result = tuning.optimize(name, optimize_cycles, executor=executor,
                                     starts=starts, popsize=popsize, maxiter=maxiter,
                                     seed=seed, progress=bar, engine=engine, params=params)
            settings[name] = ControllerSetting(
                name, dict(result.parameters),
                f"optimized (popsize {popsize}, maxiter {maxiter}, seed {seed}, "
                f"{optimize_cycles} cycles, {engine} engine, started from {started_from})",
                J_tuning=result.J, tuning_cycles=optimize_cycles,
                evaluations=result.evaluations)
    return {name: settings[name] for name in controllers}


# ------------------------------------------------------------------------------ simulations
_KEPT_COLUMNS = ("time", "gait.cycle_index", "gait.cycle_time", "gait.theta_ref",
                 "ankle.theta", "muscle.fitness", "pam_valve.pressure",
                 "controller.pulse_width")


@dataclass(frozen=True)
class CosimTask:
    """One full FMU co-simulation of a scenario: picklable, so that any executor can run it."""

    scenario: Scenario
    fmu_dir: str


def run_cosim_task(task: CosimTask) -> dict[str, Any]:
    """Co-simulate one controller; return its per-cycle table, its last cycle's samples (the
    rows of the last cycle and the row closing it) and its summary."""

    run = run_simulation(SimulationSettings.from_scenario(task.scenario), task.fmu_dir)
    segments = cycle_segments(run.timeseries)
    rows = segments[-1][1] if segments else np.arange(0)
    columns = [c for c in _KEPT_COLUMNS if c in run.timeseries.columns]
    last = run.timeseries.iloc[rows][columns].reset_index(drop=True)
    info = {k: v for k, v in run.summary.items() if k != "settings"}
    return {"cycles": run.cycles, "last_cycle": last, "summary": info}


@dataclass
class StudyResult:
    """What :func:`run_study` computed and wrote."""

    table: pd.DataFrame
    """``study.csv``: one row per controller."""
    cycles: dict[str, pd.DataFrame]
    """Per-cycle metrics of each controller's co-simulation."""
    last_cycle: dict[str, pd.DataFrame]
    settings: dict[str, ControllerSetting]
    plateaus: dict[str, FatiguePlateau]
    files: list[Path] = field(default_factory=list)
    wall_time_s: float = 0.0


def _row(setting: ControllerSetting, outcome: Mapping[str, Any],
         plateau: FatiguePlateau) -> dict[str, Any]:
    cycles = outcome["cycles"]
    summary = outcome["summary"]
    accuracy = cycles["accuracy"]
    return {
        "controller": setting.controller,
        "parameter_source": setting.source,
        **{name: float(setting.parameters.get(name, math.nan)) for name in PARAMETER_COLUMNS},
        "J": summary["J"],
        "J_tracking": summary["J_tracking"],
        "J_fatigue": summary["J_fatigue"],
        "J_pressure": summary["J_pressure"],
        "J_first": float(cycles["J"].iloc[0]),
        "J_last": float(cycles["J"].iloc[-1]),
        "J_horizon": summary["J_horizon"],
        "accuracy_mean": summary["accuracy_mean"],
        "accuracy_first": float(accuracy.iloc[0]),
        "accuracy_last": float(accuracy.iloc[-1]),
        "accuracy_change": fitted_change(accuracy),
        "fatigue_final": plateau.final,
        "fatigue_plateau": plateau.plateau,
        "plateau_reached": plateau.reached,
        "plateau_cycle": plateau.cycle if plateau.cycle is not None else math.nan,
        "fatigue_change_window": plateau.change_window,
        "fatigue_extrapolated": plateau.extrapolated,
        "violations": int(cycles["violations"].sum()),
        "cycles": len(cycles),
        "J_tuning": setting.J_tuning,
        "tuning_cycles": setting.tuning_cycles,
        "evaluations": setting.evaluations,
        "wall_time_s": summary["wall_time_s"],
    }


def run_study(out_dir: Path | str, cycles: int = 60, *,
              controllers: Sequence[str] = STUDY_CONTROLLERS,
              gains_files: Iterable[Path | str] = (), optimize: bool = True,
              optimize_cycles: int | None = None, popsize: int = STUDY_POPSIZE,
              maxiter: int = STUDY_MAXITER, seed: int = 1, engine: str = "compiled",
              executor=None, fmu_dir: Path | str = Path("build/fmus"),
              progress: Progress | None = None,
              params: ParamsSpec = "physiological", with_mpc: bool = False,
              mpc: Mapping[str, float] | None = None) -> StudyResult:
    """Obtain each controller's parameters, co-simulate ``cycles`` cycles, write the results.

    Parameters
    ----------
    out_dir
        Folder for the figures, ``study.csv``, ``cycles_<controller>.csv`` and ``study.json``
        (created; our files in it are replaced).
    cycles
        Gait cycles of each co-simulation.
    controllers
        Which of :data:`STUDY_CONTROLLERS` (all three by default).
    gains_files, optimize, popsize, maxiter, seed, engine
        See :func:`obtain_parameters`.
    optimize_cycles
        Gait cycles per evaluation of the optimiser; ``None``: ``cycles``, so that the
        controllers are tuned over the horizon they are scored on (tuned over 3 cycles and
        scored over 60, the ranking of the defaults inverts: docs/results.md).
    executor
        A :mod:`dropfoot.studies.executor` executor for the optimiser's evaluations and the
        co-simulations (one task per controller); ``None`` runs everything in this process. On a
        Dask cluster the workers must see ``fmu_dir`` (a shared file system).
    fmu_dir
        Folder of the FMUs; built there when missing or stale.
    progress
        Where the stages (each optimisation, the co-simulations) are shown; None shows
        nothing.
    params
        The parameter set of every optimisation and co-simulation (default ``physiological``);
        its controller values, if any, are not used: gains come from ``gains_files``.
    with_mpc, mpc
        Add the MPC's row (:mod:`dropfoot.studies.mpc_runs`), with ``mpc`` overrides of its
        parameters (:data:`dropfoot.model.parameters.MPC`; default: the table's).

    Returns
    -------
    StudyResult

    Raises
    ------
    StudyError, dropfoot.errors.GainsFileError, dropfoot.errors.ParameterSetError
        Bad inputs (before anything long runs).
    dropfoot.studies.executor.EvaluationError, cosim.errors.CosimError, ...
        A failed evaluation or co-simulation.
    """

    started = _time.perf_counter()
    optimize_cycles = cycles if optimize_cycles is None else optimize_cycles
    if engine not in ("compiled", "reference"):
        raise StudyError(f"engine must be 'compiled' or 'reference', got {engine!r}")
    unknown = [c for c in controllers if c not in STUDY_CONTROLLERS]
    if unknown or not controllers:
        raise StudyError(f"controllers must be among {', '.join(STUDY_CONTROLLERS)}, got "
                         f"{', '.join(map(str, controllers)) or 'none'}")
    for name, value, low in (("cycles", cycles, 1), ("optimize cycles", optimize_cycles, 1),
                             ("popsize", popsize, 1), ("maxiter", maxiter, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise StudyError(f"{name} must be a whole number of at least {low}, got {value!r}")
    progress = progress if progress is not None else Progress(enabled=False)
    params = load_parameter_set(params).without_controller()
    read_gains_files(gains_files, controllers)  # every file checked before anything long runs
    try:
        out = prepare_output_dir(out_dir)
    except ValueError as exc:
        raise StudyError(str(exc)) from None
    executor = executor if executor is not None else SerialExecutor()
    fmu_dir = ensure_fmus(fmu_dir, announce=lambda text: print(text, file=sys.stderr))

    def bar_factory(description: str):
        return progress.stage(description, unit="eval").add_batch

    settings = obtain_parameters(controllers, gains_files=gains_files, optimize=optimize,
                                 optimize_cycles=optimize_cycles, popsize=popsize,
                                 maxiter=maxiter, seed=seed, executor=executor,
                                 engine=engine, progress_factory=bar_factory, params=params)
    tasks = [CosimTask(Scenario(c, {"controller": settings[c].parameters}, int(cycles), params),
                       str(Path(fmu_dir).resolve())) for c in controllers]
    cosimulating = progress.stage(f"co-simulating {cycles} cycles per controller",
                                  total=len(tasks), unit="run")
    outcomes = executor.map(run_cosim_task, tasks, progress=cosimulating,
                            description="study co-simulation")
    results = dict(zip(controllers, outcomes))
    if with_mpc:
        settings, results = _with_mpc_row(settings, results, Scenario(
            "none", {}, int(cycles), params), mpc, executor, progress)
    progress.stage("writing the tables and figures")
    controllers = list(results)
    limit = 1.0 - make_params(MUSCLE, params.values("muscle")).f_min
    plateaus = {c: fatigue_plateau(results[c]["cycles"]["fatigue"], limit=limit)
                for c in controllers}
    table = pd.DataFrame([_row(settings[c], results[c], plateaus[c]) for c in controllers],
                         columns=list(STUDY_COLUMNS))
    gait = make_params(GAIT, params.values("gait"))
    result = StudyResult(table, {c: results[c]["cycles"] for c in controllers},
                         {c: results[c]["last_cycle"] for c in controllers}, settings, plateaus)
    out.mkdir(parents=True, exist_ok=True)
    files = [out / STUDY_CSV]
    table.to_csv(files[0], index=False)
    for c in controllers:
        path = out / f"cycles_{c}.csv"
        result.cycles[c].to_csv(path, index=False)
        files.append(path)
    files.append(fig7_study(result.last_cycle, out, cycle_period=gait.cycle_period,
                            t_swing=gait.t_swing))
    files.append(fig8_study(result.cycles, out))
    files.append(fig9_study(result.cycles, plateaus, out))
    result.wall_time_s = _time.perf_counter() - started
    files.append(_write_json(result, out, cycles=cycles, optimize=optimize,
                             optimize_cycles=optimize_cycles, popsize=popsize, maxiter=maxiter,
                             seed=seed, engine=engine, executor=executor, fmu_dir=fmu_dir,
                             params=params, mpc=dict(mpc or {}) if with_mpc else None))
    result.files = files
    return result


def _with_mpc_row(settings: dict[str, ControllerSetting], results: dict[str, Any],
                  patient: Scenario, mpc: Mapping[str, float] | None, executor: Any,
                  progress: Progress) -> tuple[dict[str, ControllerSetting], dict[str, Any]]:
    """The settings and outcomes with the MPC's appended (see :mod:`dropfoot.studies.mpc_runs`):
    its outcome has the keys of :func:`run_cosim_task`'s, its J the same horizon reading."""
    stage = progress.stage(f"MPC over {patient.cycles} cycles", total=1, unit="run")
    task = MpcTask.from_scenario(patient, mpc)
    (run,) = executor.map(run_mpc_task, [task], progress=stage, description="study MPC")
    # the other rows' reading of J (the co-simulation's summary), so that the rows compare
    horizon = next((r["summary"].get("J_horizon", "mean") for r in results.values()), "mean")
    segments = cycle_segments(run["table"])
    rows = segments[-1][1] if segments else np.arange(0)
    columns = [c for c in _KEPT_COLUMNS if c in run["table"].columns]
    outcome = {"cycles": run["cycles"],
               "last_cycle": run["table"].iloc[rows][columns].reset_index(drop=True),
               "summary": mpc_summary(run["cycles"], run["wall_time_s"], horizon)}
    source = (f"MPC of eq. (19), {'table defaults' if not mpc else f'overrides {dict(mpc)}'}"
              f" ({MPC_ENGINE}; QP failures {run['failures']}/{run['ticks']})")
    return ({**settings, MPC_CONTROLLER: ControllerSetting(MPC_CONTROLLER, {}, source)},
            {**results, MPC_CONTROLLER: outcome})


def _write_json(result: StudyResult, out: Path, **options: Any) -> Path:

    info = {
        "cycles": options["cycles"],
        "controllers": {c: asdict(s) for c, s in result.settings.items()},
        "optimizer": {k: options[k] for k in ("optimize", "optimize_cycles", "popsize",
                                              "maxiter", "seed", "engine")},
        "executor": repr(options["executor"]),
        "fmu_dir": str(options["fmu_dir"]),
        "parameter_set": options["params"].provenance(),
        "wall_time_s": result.wall_time_s,
        "J_definition": "mean over the co-simulated gait cycles of the per-cycle cost of eq. "
                        "(20) (deg, kPa, s), as summary.json of dropfoot simulate",
        "plateau_definition": (f"plateau reached when max - min of the cycle-end fatigue over "
                               f"the last {PLATEAU_WINDOW} cycles ({PLATEAU_WINDOW + 1} values) "
                               f"is at most {PLATEAU_TOLERANCE:.0%} of the final fatigue; "
                               f"fatigue_plateau is then the final fatigue, else NaN"),
        "extrapolation_definition": (f"geometric fit d_k = c r^k of the last {PLATEAU_WINDOW} "
                                     f"increments; F_N + d_N r / (1 - r) when 0 < r < 1"),
        "commit": source_commit(),
        "version": __version__,
    }
    if options.get("mpc") is not None:  # only when asked for: the three-row file is unchanged
        info["mpc"] = {"overrides": options["mpc"], "engine": MPC_ENGINE}
    path = out / STUDY_JSON
    path.write_text(json.dumps(json_safe(info), indent=2, allow_nan=False) + "\n",
                    encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------- figures
_FIGSIZE = (7.5, 4.4)


def _per_cycle(cycles: Mapping[str, pd.DataFrame], column: str) -> dict[str, pd.Series]:
    return {_LABELS.get(name, name): table.set_index("cycle")[column]
            for name, table in cycles.items()}


def _colours(cycles: Mapping[str, pd.DataFrame]) -> dict[str, str]:
    return {_LABELS.get(name, name): _COLOURS[name] for name in cycles if name in _COLOURS}


def fig7_study(last_cycle: Mapping[str, pd.DataFrame], out_dir: Path | str, *,
               cycle_period: float | None = None, t_swing: float | None = None) -> Path:
    """Ankle angle over the last cycle of each controller with the reference (as Fig. 7).

    ``last_cycle[c]`` holds ``time``, ``gait.cycle_index``, ``ankle.theta`` and
    ``gait.theta_ref`` of one cycle (with the row closing it). Writes ``fig7_study.png``.
    """
    fig, (ax,) = new_figure(figsize=_FIGSIZE)
    drew_reference = False
    cycle_number = None
    for name, seg in last_cycle.items():
        if seg.empty:
            continue
        t = seg["time"].to_numpy() - float(seg["time"].iloc[0])
        cycle_number = int(round(float(seg["gait.cycle_index"].iloc[0])))
        if not drew_reference:
            ax.plot(t, np.degrees(seg["gait.theta_ref"].to_numpy()), "k--", lw=1.6,
                    label=r"reference $\theta_{ref}$")
            drew_reference = True
        ax.plot(t, np.degrees(seg["ankle.theta"].to_numpy()), lw=1.4,
                color=_COLOURS.get(name), label=_LABELS.get(name, name))
    if t_swing is not None:
        ax.axvspan(t_swing, cycle_period if cycle_period else ax.get_xlim()[1], color="0.92",
                   zorder=0, label="swing phase")
    ax.set_xlabel("time in gait cycle [s]")
    ax.set_ylabel("ankle angle, dorsiflexion + [deg]")
    which = f"cycle {cycle_number} (the last)" if cycle_number is not None else "last cycle"
    extra = " (and MPC)" if MPC_CONTROLLER in last_cycle else ""
    ax.set_title(f"Tracking over {which}: FES, PAM and hybrid{extra}")
    ax.grid(True, alpha=0.3)
    place_legend(ax)
    return save_figure(fig, out_dir, FIGURE_FILES[0])


def fig8_study(cycles: Mapping[str, pd.DataFrame], out_dir: Path | str) -> Path:
    """Tracking accuracy of eq. (23) per cycle, one line per controller (as Fig. 8)."""
    fig = per_cycle_figure(_per_cycle(cycles, "accuracy"), "tracking accuracy (eq. 23) [%]",
                           title="Tracking accuracy over gait cycles", colours=_colours(cycles),
                           figsize=_FIGSIZE)
    return save_figure(fig, out_dir, FIGURE_FILES[1])

def _plateau_marks(plateau: FatiguePlateau, label: str, colour: str | None, last: int):
    """The reference lines and the marker of one controller's plateau (see :func:`fig9_study`)."""
    if plateau.reached:
        line = HLine(plateau.plateau, f"{label}: plateau {plateau.plateau:.3f} from cycle "
                                      f"{plateau.cycle}", start=plateau.cycle, colour=colour)
        return [line], (plateau.cycle, plateau.plateau, "D", 7, None)
    change = (f", {plateau.change_window:+.1%} over the last {PLATEAU_WINDOW} cycles"
              if math.isfinite(plateau.change_window) else "")
    lines = []
    if math.isfinite(plateau.extrapolated):
        lines.append(HLine(plateau.extrapolated, f"{label}: extrapolated asymptote "
                                                 f"{plateau.extrapolated:.3f}", colour=colour,
                           style=":"))
    return lines, (last, plateau.final, "X", 9,
                   f"{label}: no plateau, final {plateau.final:.3f}{change}")


def fig9_study(cycles: Mapping[str, pd.DataFrame], plateaus: Mapping[str, FatiguePlateau],
               out_dir: Path | str,
               controllers: Sequence[str] = ("fes", "hybrid", MPC_CONTROLLER)) -> Path:
    """Fatigue per cycle of FES and hybrid (and the MPC when it ran), each plateau marked
    (as Fig. 9).

    A reached plateau is drawn as a dashed line at its value from its onset cycle, with a
    marker at the onset; a run without a plateau gets a cross at its final value and, where it
    can be estimated, a dotted line at the extrapolated asymptote, labelled as such.
    """
    shown = {name: cycles[name] for name in controllers if name in cycles}
    hlines, marks = [], []
    for name, table in shown.items():
        plateau = plateaus.get(name)
        if plateau is None or not math.isfinite(plateau.final) or table.empty:
            continue
        lines, mark = _plateau_marks(plateau, _LABELS.get(name, name), _COLOURS.get(name),
                                     int(table["cycle"].iloc[-1]))
        hlines += lines
        marks.append((mark, _COLOURS.get(name)))
    fig = per_cycle_figure(_per_cycle(shown, "fatigue"), "fatigue 1 - fitness (end of cycle) [1]",
                           title="Muscle fatigue over gait cycles", hlines=hlines,
                           colours=_colours(shown), figsize=_FIGSIZE, legend_below=True)
    ax = fig.axes[0]
    for (x, y, marker, size, label), colour in marks:
        ax.plot([x], [y], marker, color=colour, ms=size, label=label)
    ax.set_ylim(bottom=0.0)
    place_legend(ax, below=True)
    return save_figure(fig, out_dir, FIGURE_FILES[2])
