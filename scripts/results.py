"""Regenerate ``docs/results.md`` (and ``docs/results.json``) from one run: our numbers beside
the paper's, for the parameter sets ``physiological`` and ``paper-fit``.

Usage (from the repository root)::

    .venv/bin/python scripts/results.py --out docs/results.md --workers 2
    .venv/bin/python scripts/results.py --out /tmp/results-quick.md --quick      # CI-size check
    .venv/bin/python scripts/results.py --out /tmp/r.md --paper-fit my-fit.ssv   # another fit

For each parameter set (a placeholder set, such as ``paper-fit`` before the calibration writes
it, is not run: its columns read "not calibrated (<why>)"), through the Python API and
:mod:`dropfoot.studies`, every run on the compiled engine:

1. the paper's Table 3 settings over ``--cycles`` gait cycles for FES, PAM and hybrid;
2. each controller tuned over ``--cycles`` cycles as ``dropfoot study`` tunes it
   (:func:`dropfoot.studies.study.obtain_parameters`, the budget of
   :mod:`dropfoot.studies.search_defaults`), then scored over the same cycles;
3. the sweeps of Tables 4 and 5 (:func:`dropfoot.studies.tuning.sweep`) under every reading of
   J's horizon, and their rank and size statistics against the paper's grids;
4. the triggered experiment with its probes (§4.4-4.5, Tables 6-7) with the Table 3 settings;
5. the §4.1 sizing check of the PAM (:mod:`dropfoot.model.statics`);
6. the paper's qualitative claims, judged on the runs of 1 and 2.

The page is rendered from the JSON it writes beside it (``<out>.json``), so the two cannot
disagree; the paper's numbers come from :func:`dropfoot.studies.paper.paper_results`. Both files
are written to temporary files and moved into place at the end: a failed or interrupted run
leaves the old page as it was. Exit codes: 0 written, 1 a simulation failed, 2 bad options
(one line on stderr), 130 interrupted.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import platform
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

ROOT = Path(__file__).resolve().parents[1]
for _path in (ROOT, ROOT / "scripts"):  # the checkout's code (also in spawned workers), the page
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from results_page import (  # noqa: E402  (scripts/, beside this file)
    EXPERIMENT_RUN,
    LABELS,
    PAM_INFLATED_KPA,
    PARTS,
    SETTINGS,
    SIZING_PRESSURES_KPA,
    num,
    plateau_text,
    render,
)

from cosim.errors import CosimError  # noqa: E402
from dropfoot import __version__  # noqa: E402
from dropfoot.errors import DropfootError, ParameterSetError  # noqa: E402
from dropfoot.fmi.build import source_commit  # noqa: E402
from dropfoot.fmi.library import ensure_fmus  # noqa: E402
from dropfoot.io.outputs import json_safe  # noqa: E402
from dropfoot.model.parameter_sets import ParameterSet  # noqa: E402
from dropfoot.model.parameters import (  # noqa: E402
    CONTROLLERS,
    GAIT,
    MUSCLE,
    PAM_VALVE,
    make_params,
)
from dropfoot.model.statics import (  # noqa: E402
    check_pam_size,
    equilibrium_curve,
    minimal_pam_radius,
)
from dropfoot.sim.evaluation import evaluate  # noqa: E402
from dropfoot.sim.metrics import (  # noqa: E402
    DEFAULT_J_HORIZON,
    J_HORIZONS,
    J_TERMS,
    horizon_cost,
)
from dropfoot.studies.executor import Executor, make_executor  # noqa: E402
from dropfoot.studies.experiments import (  # noqa: E402
    experiment_table,
    probe_table,
    session_task,
)
from dropfoot.studies.paper import (  # noqa: E402
    median_abs_log_ratio,
    paper_grid,
    paper_results,
    spearman,
)
from dropfoot.studies.plateau import (  # noqa: E402
    fatigue_plateau,
    fitted_change,
)
from dropfoot.studies.search_defaults import STUDY_MAXITER, STUDY_POPSIZE  # noqa: E402
from dropfoot.studies.study import STUDY_CONTROLLERS, obtain_parameters  # noqa: E402
from dropfoot.studies.triggered import ExperimentSettings  # noqa: E402
from dropfoot.studies.tuning import TABLE4, TABLE5, sweep  # noqa: E402
from dropfoot.system.parameter_files import (  # noqa: E402
    PAPER_FIT_FILE,
    load_parameter_set,
    read_parameter_set,
)
from dropfoot.system.scenario import Scenario  # noqa: E402

PROG = "results.py"
QUICK_CYCLES = 12
"""``--quick``: cycles per run; one more than a plateau needs to be judged (window + 1)."""
QUICK_POPSIZE, QUICK_MAXITER = 2, 1
"""``--quick``: the optimiser's budget (a few dozen evaluations per controller)."""
SEED = 1
"""The optimiser's seed, as ``dropfoot study``'s default."""
ENGINE = "compiled"
"""Every run's engine (within 1e-5 of the scipy reference's J, docs/engines.md)."""
GRID_SPECS = {4: TABLE4, 5: TABLE5}


class UsageError(Exception):
    """A bad option or input file: one line on stderr, exit 2, nothing written."""


# =============================================================================================
# Options
# =============================================================================================
class _Parser(argparse.ArgumentParser):
    """argparse whose errors are one line (the usage is in ``--help``)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


@dataclass(frozen=True)
class Options:
    """What one run does (from the command line)."""

    out: Path
    json_out: Path
    paper_fit: Path
    workers: int
    cycles: int
    sweep_cycles: int
    popsize: int
    maxiter: int
    quick: bool
    fmu_dir: Path
    command: str


def parse_args(argv: Sequence[str]) -> Options:
    """The options of ``argv``, checked (:class:`UsageError` names the first problem)."""
    p = _Parser(prog=PROG, description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, metavar="FILE.md",
                   help="the page to write; the raw results go beside it as FILE.json")
    p.add_argument("--paper-fit", metavar="FILE.ssv", default=str(PAPER_FIT_FILE),
                   help="the paper-fit parameter set (default: the package's, "
                        "dropfoot/model/data/paper-fit.ssv)")
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1, metavar="N",
                   help="worker processes (default: every core; 1 runs in this process)")
    p.add_argument("--cycles", type=_positive_int, default=None, metavar="N",
                   help=f"gait cycles per run and per tuning evaluation (default 60; "
                        f"{QUICK_CYCLES} with --quick)")
    p.add_argument("--sweep-cycles", type=_positive_int, default=None, metavar="N",
                   help="gait cycles per point of Tables 4 and 5 (default: --cycles)")
    p.add_argument("--quick", action="store_true",
                   help=f"a CI-size check: {QUICK_CYCLES} cycles and an optimiser budget of "
                        f"popsize {QUICK_POPSIZE}, {QUICK_MAXITER} generation")
    p.add_argument("--fmu-dir", default=str(ROOT / "build" / "fmus"), metavar="DIR",
                   help="FMUs of the experiment's probes, built there if missing "
                        "(default: build/fmus)")
    args = p.parse_args(list(argv))
    cycles = args.cycles or (QUICK_CYCLES if args.quick else 60)
    out = Path(args.out)
    _check_out(out)
    if Path(args.fmu_dir).exists() and not Path(args.fmu_dir).is_dir():
        raise UsageError(f"--fmu-dir '{args.fmu_dir}' is not a folder")
    return Options(out=out, json_out=out.with_suffix(".json"), paper_fit=Path(args.paper_fit),
                   workers=args.workers, cycles=cycles,
                   sweep_cycles=args.sweep_cycles or cycles,
                   popsize=QUICK_POPSIZE if args.quick else STUDY_POPSIZE,
                   maxiter=QUICK_MAXITER if args.quick else STUDY_MAXITER, quick=args.quick,
                   fmu_dir=Path(args.fmu_dir),
                   command=" ".join([".venv/bin/python", "scripts/results.py",
                                     *map(shlex.quote, argv)]))


def _check_out(out: Path) -> None:
    if out.suffix.lower() == ".json":
        raise UsageError(f"--out '{out}': the page is Markdown; its JSON goes beside it")
    if out.is_dir():
        raise UsageError(f"--out '{out}' is a folder, not a file")
    if not out.parent.is_dir():
        raise UsageError(f"--out '{out}': no folder '{out.parent}'")
    if not os.access(out.parent, os.W_OK):  # found now, not after the whole run
        raise UsageError(f"--out '{out}': folder '{out.parent}' is not writable")


# =============================================================================================
# The parameter sets
# =============================================================================================
@dataclass(frozen=True)
class SetChoice:
    """One column of the page: a set to run, or a placeholder not to."""

    label: str
    params: ParameterSet | None
    """The set without controller values (gains come from Table 3 or the tuning); None for a
    placeholder."""
    provenance: dict[str, Any]
    placeholder: str = ""


def choose_sets(paper_fit: Path) -> dict[str, SetChoice]:
    """``physiological`` and the paper-fit set read from ``paper_fit``.

    Raises
    ------
    UsageError
        A paper-fit file that is missing, not ``.ssv`` or not a valid parameter set.
    """
    if paper_fit.suffix.lower() != ".ssv":
        raise UsageError(f"--paper-fit '{paper_fit}': not a parameter set (expected an .ssv "
                         f"file)")
    if not paper_fit.is_file():
        raise UsageError(f"--paper-fit '{paper_fit}': no such file")
    try:
        fit = read_parameter_set(paper_fit)  # a placeholder is read, never run
    except ParameterSetError as exc:
        raise UsageError(f"--paper-fit: {' '.join(str(exc).split())}") from None
    physiological = load_parameter_set("physiological")
    choices = {"physiological": SetChoice("physiological", physiological.without_controller(),
                                          physiological.provenance())}
    choices["paper-fit"] = SetChoice(
        "paper-fit", None if fit.placeholder else fit.without_controller(), fit.provenance(),
        fit.placeholder)
    return choices


# =============================================================================================
# Running
# =============================================================================================
def _log(started: float, text: str) -> None:
    print(f"[{time.perf_counter() - started:7.1f} s] {text}", file=sys.stderr, flush=True)


def table3_gains(controller: str) -> dict[str, float]:
    """The paper's Table 3 values of ``controller`` (as published, :func:`paper_results`)."""
    return dict(paper_results()["table3"]["gains"][controller])


def _limits(params: ParameterSet) -> tuple[float, float]:
    """(largest fatigue 1 - f_min, recruitment threshold [us]) of the set's muscle."""
    muscle = make_params(MUSCLE, params.values("muscle"))
    return 1.0 - float(muscle.f_min), float(muscle.u_threshold)


def run_metrics(cycles: pd.DataFrame, params: ParameterSet) -> dict[str, Any]:
    """What the page reports of one periodic run: J under every reading and its terms, the
    accuracies and their fitted change, the fatigue and its plateau, the peaks, and whether each
    actuator acted (pulses above the recruitment threshold, pressure above
    :data:`PAM_INFLATED_KPA`)."""
    limit, threshold = _limits(params)
    plateau = fatigue_plateau(cycles["fatigue"].to_numpy(float), limit=limit)
    accuracy = cycles["accuracy"]
    peak_pulse = float(cycles["peak_pulse_width_us"].max())
    peak_pressure = float(cycles["peak_pressure_kPa"].max())
    return {
        "cycles": int(len(cycles)),
        "J": {h: horizon_cost(cycles, h)["J"] for h in J_HORIZONS},
        "J_terms": {h: {t: horizon_cost(cycles, h)[t] for t in J_TERMS} for h in J_HORIZONS},
        "J_first": float(cycles["J"].iloc[0]), "J_last": float(cycles["J"].iloc[-1]),
        "accuracy_mean": float(accuracy.mean()), "accuracy_first": float(accuracy.iloc[0]),
        "accuracy_last": float(accuracy.iloc[-1]), "accuracy_change": fitted_change(accuracy),
        "fatigue_final": plateau.final, "plateau_reached": bool(plateau.reached),
        "fatigue_plateau": plateau.plateau, "plateau_cycle": plateau.cycle,
        "fatigue_change_window": plateau.change_window,
        "fatigue_extrapolated": plateau.extrapolated,
        "peak_pulse_width_us": peak_pulse, "peak_pressure_kPa": peak_pressure,
        "fes_active": peak_pulse > threshold, "pam_active": peak_pressure > PAM_INFLATED_KPA,
        "violations": int(cycles["violations"].sum()),
        "per_cycle": {k: cycles[k].astype(float).tolist() for k in ("J", "accuracy", "fatigue")},
    }


def score(controller: str, gains: Mapping[str, float], cycles: int,
          params: ParameterSet) -> dict[str, Any]:
    """One controller setting run over ``cycles`` cycles on the compiled engine (a tenth of a
    second for 60 cycles: run here, not on the workers)."""
    scenario = Scenario(controller, {"controller": dict(gains)}, cycles, params)
    return run_metrics(evaluate(scenario, engine=ENGINE).cycles, params)


def run_table3(params: ParameterSet, opts: Options) -> dict[str, Any]:
    """The paper's Table 3 settings over ``opts.cycles``."""
    return {c: {"parameters": table3_gains(c), **score(c, table3_gains(c), opts.cycles, params)}
            for c in STUDY_CONTROLLERS}


def run_optima(params: ParameterSet, opts: Options, executor: Executor) -> dict[str, Any]:
    """Each controller tuned over ``opts.cycles`` as ``dropfoot study`` tunes it, then scored."""
    settings = obtain_parameters(STUDY_CONTROLLERS, optimize=True, optimize_cycles=opts.cycles,
                                 popsize=opts.popsize, maxiter=opts.maxiter, seed=SEED,
                                 executor=executor, engine=ENGINE, params=params)
    return {c: {"parameters": dict(s.parameters), "source": s.source, "J_tuning": s.J_tuning,
                "tuning_cycles": s.tuning_cycles, "evaluations": s.evaluations,
                **score(c, s.parameters, opts.cycles, params)}
            for c, s in settings.items()}


def _grid(frame: pd.DataFrame, column: str, shape: tuple[int, int]) -> list[list[float]]:
    """A sweep's column as rows x columns (the sweep lists x outer, y inner)."""
    return frame[column].to_numpy(float).reshape(shape).tolist()


def grid_statistics(ours: np.ndarray, table: int) -> dict[str, Any]:
    """Our grid against the paper's: Spearman's rho, where each minimum lies (ties within
    1e-9 relative), the median |log(ours/paper)|, the typical ratio exp(median log(ours/paper))
    and the range of paper/ours over the cells."""
    paper = paper_grid(table)
    ok = np.isfinite(ours) & np.isfinite(paper.J) & (ours > 0) & (paper.J > 0)
    lowest = np.nanmin(ours)
    ties = [(paper.row_values[i], paper.column_values[j]) for i, j in zip(*np.where(
        np.isfinite(ours) & (np.abs(ours - lowest) <= 1e-9 * abs(lowest))))]
    i, j = np.unravel_index(np.nanargmin(paper.J), paper.J.shape)
    paper_min = (paper.row_values[i], paper.column_values[j])
    ratio = paper.J[ok] / ours[ok]
    return {"spearman": spearman(ours, paper.J), "median_abs_log_ratio":
            median_abs_log_ratio(ours, paper.J),
            "typical_ratio": float(np.exp(np.median(np.log(ours[ok] / paper.J[ok]))))
            if ok.any() else math.nan,
            "paper_over_ours_min": float(ratio.min()) if ok.any() else math.nan,
            "paper_over_ours_max": float(ratio.max()) if ok.any() else math.nan,
            "ours_argmin": [list(t) for t in ties], "paper_argmin": list(paper_min),
            "argmin_match": paper_min in ties}


def run_grids(params: ParameterSet, opts: Options, executor: Executor) -> dict[str, Any]:
    """Tables 4 and 5 under every reading of J's horizon, with their statistics."""
    found = {}
    for table, spec in GRID_SPECS.items():
        shape = (len(spec["x"][1]), len(spec["y"][1]))
        entry: dict[str, Any] = {"J": {}, "stats": {}}
        for h in J_HORIZONS:
            frame = sweep(spec["controller"], spec["x"], spec["y"], spec["fixed"],
                          opts.sweep_cycles, executor, engine=ENGINE, params=params,
                          J_horizon=h)
            entry["J"][h] = _grid(frame, "J", shape)
            entry["stats"][h] = grid_statistics(np.array(entry["J"][h], float), table)
            if h == DEFAULT_J_HORIZON:
                for column in ("accuracy_mean", *J_TERMS):
                    entry[column] = _grid(frame, column, shape)
        found[f"table{table}"] = entry
    return found


def run_experiment(params: ParameterSet, opts: Options, executor: Executor,
                   fmu_dir: Path) -> dict[str, Any]:
    """The triggered experiment of §4.4-4.5 with the Table 3 settings (Tables 6-7)."""
    tasks = [(ExperimentSettings.of(c, opts.cycles, table3_gains(c), engine=ENGINE,
                                    params=params), str(fmu_dir)) for c in EXPERIMENT_RUN]
    sessions = executor.map(session_task, tasks, description="experiment")
    table6 = experiment_table(sessions).set_index("controller")
    table7 = probe_table(sessions).set_index("controller")
    keep6 = ("cycles", "accuracy_mean", "accuracy_first", "accuracy_last", "accuracy_min",
             "accuracy_max", "fatigue_final", "fatigue_fixed_point", "peak_pulse_width_us",
             "peak_pressure_kPa", "violations")
    keep7 = ("dtheta_pre_deg", "dtheta_post_deg", "fitness_pre", "fitness_post")
    return {c: {**{k: _plain(table6.loc[c, k]) for k in keep6},
                **{k: _plain(table7.loc[c, k]) for k in keep7}} for c in EXPERIMENT_RUN}


def run_sizing(params: ParameterSet) -> dict[str, Any]:
    """The §4.1 check of the set's PAM and ankle, its equilibrium curve and the smallest
    radius that meets the band."""
    pam, ankle = params.values("pam_valve"), params.values("ankle")
    check = check_pam_size(pam_overrides=pam, ankle_overrides=ankle)
    curve = equilibrium_curve(np.array(SIZING_PRESSURES_KPA) * 1e3, pam, ankle)
    try:
        smallest = minimal_pam_radius(pam, ankle)
    except ValueError:
        smallest = math.nan
    return {"r0_mm": check.r0 * 1e3, "l0_mm": make_params(PAM_VALVE, pam).l0 * 1e3,
            "theta_unassisted_deg": math.degrees(check.theta_unassisted),
            "theta_full_deg": math.degrees(check.theta_full),
            "strain_at_top": check.strain_at_top, "strain_max": check.strain_max,
            "satisfied": bool(check.satisfied), "minimal_r0_mm": smallest * 1e3,
            "curve": {"pressure_kPa": list(SIZING_PRESSURES_KPA),
                      "theta_deg": np.degrees(curve).tolist()}}


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def set_facts(params: ParameterSet) -> dict[str, float]:
    """The set's values that the page's reasoning quotes (gait timing, muscle constants)."""
    gait = make_params(GAIT, params.values("gait"))
    muscle = make_params(MUSCLE, params.values("muscle"))
    origin = {p.name: p.default for p in CONTROLLERS["pam"]}["valve_origin"]
    return {"cycle_period": gait.cycle_period, "t_swing": gait.t_swing, "valve_origin": origin,
            **{k: float(getattr(muscle, k)) for k in (
                "tau_fat", "tau_rec", "f_min", "lambda_f", "force_max", "moment_arm",
                "u_threshold", "u_saturation")}}


def run_set(choice: SetChoice, opts: Options, executor: Executor, fmu_dir: Path,
            log: Callable[[str], None]) -> dict[str, Any]:
    """Everything the page reports of one usable set, with the wall time of each part."""
    params = choice.params
    assert params is not None
    steps: dict[str, Callable[[], Any]] = {
        "table3": lambda: run_table3(params, opts),
        "optima": lambda: run_optima(params, opts, executor),
        "grids": lambda: run_grids(params, opts, executor),
        "experiment": lambda: run_experiment(params, opts, executor, fmu_dir),
        "sizing": lambda: run_sizing(params)}
    found: dict[str, Any] = {"calibrated": True, "parameter_set": choice.provenance,
                             "facts": set_facts(params), "wall_time_s": {}}
    for key, title in PARTS:
        log(f"{choice.label}: {title}")
        started = time.perf_counter()
        found[key] = steps[key]()
        found["wall_time_s"][key] = time.perf_counter() - started
    found["claims"] = judge_claims(found)
    return found


def collect(opts: Options, choices: Mapping[str, SetChoice]) -> dict[str, Any]:
    """Run everything; the raw results (plain Python, NaN where undefined)."""
    started = time.perf_counter()
    log = lambda text: _log(started, text)  # noqa: E731
    fmu_dir = ensure_fmus(opts.fmu_dir, announce=log)
    meta = {"commit": _short_commit(source_commit()), "version": __version__,
            "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": {"cores": os.cpu_count(), "platform": platform.platform(),
                        "python": platform.python_version(),
                        "load_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg")
                        else None},
            "command": opts.command,
            "options": {"cycles": opts.cycles, "sweep_cycles": opts.sweep_cycles,
                        "popsize": opts.popsize, "maxiter": opts.maxiter, "seed": SEED,
                        "engine": ENGINE, "workers": opts.workers, "quick": opts.quick,
                        "paper_fit": str(opts.paper_fit)}}
    sets: dict[str, Any] = {}
    with make_executor(None, opts.workers) as executor:
        for label, choice in choices.items():
            if choice.params is None:
                log(f"{label}: not calibrated ({choice.placeholder}): not run")
                sets[label] = {"calibrated": False, "placeholder": choice.placeholder,
                               "parameter_set": choice.provenance}
            else:
                sets[label] = run_set(choice, opts, executor, fmu_dir, log)
    meta["wall_time_s"] = time.perf_counter() - started
    return {"meta": meta, "paper": paper_results(), "sets": sets}


def _short_commit(commit: str) -> str:
    """``abc1234`` (``-dirty`` when the tree had changes), ``unknown`` outside git."""
    if commit.startswith("unknown"):
        return "unknown"
    return commit[:7] + ("-dirty" if "-dirty" in commit else "")


# =============================================================================================
# The claims of §4.3
# =============================================================================================
def _claim(key: str, at: str, holds: bool | None, text: str) -> dict[str, Any]:
    return {"claim": key, "at": at, "holds": holds, "text": text}


def _j_order(runs: Mapping[str, Any]) -> tuple[bool, str]:
    J = {c: runs[c]["J"][DEFAULT_J_HORIZON] for c in STUDY_CONTROLLERS}
    order = sorted(J, key=J.get)
    text = f"{LABELS[order[0]]} {num(J[order[0]])}"
    for a, b in zip(order, order[1:]):  # "≈" where the printed digits cannot tell them apart
        text += f" {'≈' if num(J[a]) == num(J[b]) else '<'} {LABELS[b]} {num(J[b])}"
    return order[0] == "hybrid" and J["hybrid"] < min(J["fes"], J["pam"]), text


def _both_used(runs: Mapping[str, Any], threshold: float) -> tuple[bool, str]:
    h = runs["hybrid"]
    return (h["fes_active"] and h["pam_active"],
            f"hybrid peak pulse {num(h['peak_pulse_width_us'], 3)} µs (recruitment from "
            f"{num(threshold, 3)} µs), peak pressure {num(h['peak_pressure_kPa'], 3)} kPa")


def _plateau_order(runs: Mapping[str, Any]) -> tuple[bool | None, str]:
    fes, hybrid = runs["fes"], runs["hybrid"]
    text = f"FES {plateau_text(fes)}; hybrid {plateau_text(hybrid)}"
    if not (fes["plateau_reached"] and hybrid["plateau_reached"]):
        return None, text
    return fes["fatigue_plateau"] > hybrid["fatigue_plateau"], text


def _accuracy_trend(runs: Mapping[str, Any]) -> tuple[bool, str]:
    trend = paper_results()["accuracy_trend"]
    fes, hybrid = runs["fes"]["accuracy_change"], runs["hybrid"]["accuracy_change"]
    holds = (fes <= -trend["fes_fall_points_at_least"]
             and abs(hybrid) <= trend["hybrid_change_points_within"])
    return holds, f"fitted change: FES {fes:+.1f} points, hybrid {hybrid:+.1f} points"


def judge_claims(found: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Each claim of :data:`CLAIMS` at the tuned optima and at the Table 3 settings."""
    threshold = found["facts"]["u_threshold"]
    judged = []
    for key, at in SETTINGS:
        runs = found[key]
        judged += [_claim("hybrid_J_lowest", at, *_j_order(runs)),
                   _claim("both_actuators", at, *_both_used(runs, threshold)),
                   _claim("fes_plateau_higher", at, *_plateau_order(runs)),
                   _claim("fes_accuracy_falls", at, *_accuracy_trend(runs))]
    return judged


# =============================================================================================
# Writing
# =============================================================================================
def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomically(files: Mapping[Path, str]) -> None:
    """Write every file to a temporary sibling, then move them all into place."""
    staged: list[tuple[str, Path]] = []
    try:
        for path, text in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
            staged.append((tmp, path))
            with os.fdopen(fd, "w", encoding="utf-8") as handle:
                handle.write(text)
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 is not a page's mode
        for tmp, path in staged:
            os.replace(tmp, path)
    finally:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)


def main(argv: Sequence[str] | None = None) -> int:
    """Run, render and write; the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        opts = parse_args(argv)
        choices = choose_sets(opts.paper_fit)
    except UsageError as exc:
        print(f"{PROG}: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    try:
        results = json_safe(collect(opts, choices))
        page = render(results)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; nothing written", file=sys.stderr)
        return 130
    except (DropfootError, CosimError) as exc:  # a failed run: one line, nothing written
        print(f"{PROG}: error: {type(exc).__name__}: {' '.join(str(exc).split())}",
              file=sys.stderr)
        return 1
    try:
        write_atomically({opts.json_out: json.dumps(results, indent=1, allow_nan=False) + "\n",
                          opts.out: page})
    except OSError as exc:
        print(f"{PROG}: error: cannot write '{opts.out}': {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"wrote {opts.out} and {opts.json_out} in {results['meta']['wall_time_s']:.1f} s",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
