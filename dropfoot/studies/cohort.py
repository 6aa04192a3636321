"""Virtual-patient cohorts: how robust is each controller to the spread between people?

``dropfoot cohort --n 100`` samples ``n`` virtual patients from the distributions of
:data:`DISTRIBUTIONS` (fatigue constants, recruitment curve, passive stiffness, foot mass and
inertia), scores every patient with every controller on the compiled closed loop (or the
scipy reference, ``engine=``; the run and per-cycle table of
:func:`dropfoot.sim.evaluation.evaluate`) through a :mod:`dropfoot.studies.executor`
executor, and reports per controller the distribution (mean, sd, 5/50/95th percentiles) of
the tracking accuracy of eq. (23), the cost J of eq. (20) and the fatigue ``1 - fitness``: the
question a clinician asks before a trial.

Sampling
    Patient ``i`` draws one standard normal per distribution, in the order of
    :data:`DISTRIBUTIONS`, from ``numpy.random.default_rng(seeds_for(seed, n)[i])``. Its values
    depend on ``seed`` and ``i`` only: not on ``n`` (the first patients of ``--n 100`` are those
    of ``--n 5``), nor on the executor or the number of workers. Sampling happens in the calling
    process; the evaluations are deterministic, so the tables are identical whatever the
    executor.

Clipping
    Each sampled value is clipped to the allowed range of the parameter it sets
    (:mod:`dropfoot.model.parameters`; an open bound is replaced by the nearest float inside it).
    A scale factor that sets several parameters is clipped so that every one of them stays in
    range, and to the assumed bounds of its row. One joint constraint is kept by clipping too:
    the muscle's ``u_saturation - u_threshold > 2 u_corner`` (checked by the muscle FMU).

Fatigue fixed point
    Besides the fatigue at the end of the last cycle (a few cycles are far from the plateau of
    Fig. 9: eq. 1's time constants are tens of seconds),
    :func:`dropfoot.model.fatigue.fatigue_fixed_point` gives the
    level at which it would settle if every later cycle stimulated as the last simulated one
    did. For a given recruitment ``w(t)`` eq. (1) is linear in the fitness, so one cycle maps
    the fitness at its start affinely to the fitness at its end; the fixed point of that map,
    computed exactly from the recorded pulse widths, is the periodic steady state ("where
    fatigue during swing phase was balanced by recovery during stance", §4.3). The PID
    stimulates a little more as the muscle tires, so this is an estimate of the plateau, not
    a bound.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from dropfoot.io.outputs import write_provenance
from dropfoot.model.fatigue import fatigue_fixed_point
from dropfoot.model.parameters import CONTROLLERS
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.compiled import run_compiled
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import cycle_metrics, cycle_segments
from dropfoot.studies.executor import SerialExecutor
from dropfoot.studies.gains import own_parameters, read_gains
from dropfoot.studies.mpc_runs import MPC_CONTROLLER, MpcTask, run_mpc_task
from dropfoot.studies.population import (
    DISTRIBUTIONS,
    distributions_table,
    patient_overrides,
    sample_cohort,
)
from dropfoot.system.parameter_files import ParamsSpec, load_parameter_set
from dropfoot.system.scenario import Scenario

__all__ = ["COHORT_CONTROLLERS", "METRICS", "controller_parameters",
           "CohortTask", "evaluate_patient", "run_cohort", "summarize", "boxplots",
           "write_cohort"]

COHORT_CONTROLLERS = ("fes", "pam", "hybrid", "none", MPC_CONTROLLER)
"""Controllers a cohort can be scored with (Table 3 parameters unless ``--gains`` says; the
MPC, ``mpc``, only when asked for: its table defaults, on the reference plant,
:mod:`dropfoot.studies.mpc_runs`)."""


METRICS = {"accuracy": "accuracy_mean", "J": "J", "fatigue": "fatigue_final",
           "fatigue_fixed_point": "fatigue_fixed_point"}
"""Summary label -> column of the per-patient table summarised by :func:`summarize`."""


# --------------------------------------------------------------------------------------------
# Controller parameters
# --------------------------------------------------------------------------------------------
def controller_parameters(controllers: Sequence[str],
                          gains_files: Sequence[Path | str] = ()) -> dict[str, dict[str, float]]:
    """The parameters each controller runs with: from ``gains_files`` where given
    (:func:`dropfoot.studies.gains.read_gains`), else the paper's Table 3 (the defaults of
    :data:`dropfoot.model.parameters.CONTROLLERS`), as explicit values so that the tables say
    what was used.

    Raises
    ------
    dropfoot.errors.GainsFileError
        A bad file, or one controller in two files.
    """
    tabled = [c for c in controllers if c in CONTROLLERS]  # the MPC has no gains to read
    chosen = {c: {p.name: p.default for p in CONTROLLERS[c] if p.name in own_parameters(c)}
              for c in tabled}
    chosen.update({c: {} for c in controllers if c not in CONTROLLERS})
    for controller, setting in read_gains(gains_files, tabled).items():
        chosen[controller].update(setting.parameters)
    return chosen


# --------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CohortTask:
    """One patient under one controller: its number and the scenario (picklable, for any
    executor)."""

    patient: int
    scenario: Scenario
    engine: str = "compiled"
    controller: str | None = None
    """The row's controller when it is not the scenario's: ``mpc``, run on the scenario's
    patient (whose controller is then ``none``, a carrier of the patient only)."""

    @property
    def row_controller(self) -> str:
        """The controller named in the row."""
        return self.controller or self.scenario.controller


def evaluate_patient(task: CohortTask) -> dict[str, float]:
    """Score one task on its engine (the compiled closed loop, or the scipy reference) over
    the scenario's periodic gait cycles.

    The same run and per-cycle table as :func:`dropfoot.sim.evaluation.evaluate` with
    ``engine="reference"``, keeping the time series for the fatigue fixed point.

    Returns
    -------
    dict
        ``J`` (mean per cycle, eq. 20) and its terms, ``accuracy_mean``/``_first``/``_last``
        (eq. 23, %), ``fatigue_final`` (``1 - fitness`` at the end of the last cycle),
        ``fatigue_fixed_point`` (:func:`~dropfoot.model.fatigue.fatigue_fixed_point` of the last
        cycle) and
        ``violations`` (eq. 18).
    """

    scenario = task.scenario
    plant = scenario.plant()
    if task.controller == MPC_CONTROLLER:  # the reference plant whatever the engine
        run = run_mpc_task(MpcTask.from_scenario(scenario))
        df, cycles = run["table"], run["cycles"]
    else:
        if task.engine == "compiled":
            result = run_compiled(scenario)
        else:
            result = reference_closed_loop(scenario.controller, scenario.cycles, plant=plant,
                                           gait=scenario.component("gait") or None,
                                           controller_params=scenario.component("controller"))
        df = reference_table(result)
        cycles = cycle_metrics(df, scenario.gait)
    last = cycle_segments(df)[-1][1]
    t = df["time"].to_numpy()[last]
    # The reference records each command with the interval that ends at its sample.
    pulses = df["controller.pulse_width"].to_numpy()[last][1:]
    return {
        "J": float(cycles["J"].mean()),
        "J_tracking": float(cycles["J_tracking"].mean()),
        "J_fatigue": float(cycles["J_fatigue"].mean()),
        "J_pressure": float(cycles["J_pressure"].mean()),
        "accuracy_mean": float(cycles["accuracy"].mean()),
        "accuracy_first": float(cycles["accuracy"].iloc[0]),
        "accuracy_last": float(cycles["accuracy"].iloc[-1]),
        "fatigue_final": float(cycles["fatigue"].iloc[-1]),
        "fatigue_fixed_point": fatigue_fixed_point(np.diff(t), pulses, plant.get("muscle")),
        "violations": int(cycles["violations"].sum()),
    }


def run_cohort(n: int, seed: int = 1, cycles: int = 5,
               controllers: Sequence[str] = ("fes", "pam", "hybrid"), *, executor=None,
               gains: Mapping[str, Mapping[str, float]] | None = None,
               progress: Callable[[int, int], None] | None = None,
               engine: str = "compiled",
               params: ParamsSpec = "physiological") -> tuple[pd.DataFrame, pd.DataFrame]:
    """Sample ``n`` patients and score each with each controller.

    Parameters
    ----------
    n, seed
        Cohort size and base seed (see :func:`sample_cohort`).
    cycles
        Periodic gait cycles per evaluation.
    controllers
        Names from :data:`COHORT_CONTROLLERS`.
    executor
        A :mod:`dropfoot.studies.executor` executor; ``None`` runs serially in this process.
    gains
        ``{controller: {parameter: value}}`` (e.g. from :func:`controller_parameters`);
        missing controllers or parameters take the Table 3 defaults.
    progress
        ``progress(done, total)`` per finished evaluation.
    engine
        ``"compiled"`` (the generated closed loop, default) or ``"reference"`` (scipy).
    params
        The parameter set every patient starts from (default ``physiological``): the values
        the cohort does not sample; the sampled ones replace it (the distributions are centred
        on the physiological values). Its controller values, if any, are not used.

    Returns
    -------
    (patients, results)
        The sampled cohort (:func:`sample_cohort`) and one row per patient x controller:
        ``patient``, ``seed``, the sampled quantities, ``controller``, the metrics of
        :func:`evaluate_patient` and the controller parameters used (``controller.<name>``).

    Raises
    ------
    ValueError
        Bad ``cycles`` or controller name.
    dropfoot.studies.executor.EvaluationError
        An evaluation failed (the lowest-index one, whatever the executor).
    """

    if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or cycles < 1:
        raise ValueError(f"cycles must be a positive integer, got {cycles!r}")
    unknown = [c for c in controllers if c not in COHORT_CONTROLLERS]
    if unknown or not controllers:
        raise ValueError(f"unknown controller(s) {', '.join(unknown) or '(none given)'} "
                         f"(known: {', '.join(COHORT_CONTROLLERS)})")
    params = load_parameter_set(params).without_controller()
    chosen = controller_parameters(controllers)
    for c, values in (gains or {}).items():
        if c in chosen:
            chosen[c].update(values)
    patients = sample_cohort(n, seed)
    names = [d.name for d in DISTRIBUTIONS]
    tasks = []
    for _, row in patients.iterrows():
        plant = patient_overrides({k: float(row[k]) for k in names})
        for controller in controllers:
            if controller == MPC_CONTROLLER:
                scenario = Scenario("none", dict(plant), int(cycles), params)
                tasks.append(CohortTask(int(row["patient"]), scenario, engine, controller))
                continue
            scenario = Scenario(controller, {**plant, "controller": chosen[controller]},
                                int(cycles), params)
            tasks.append(CohortTask(int(row["patient"]), scenario, engine))
    executor = executor if executor is not None else SerialExecutor()
    metrics = executor.map(evaluate_patient, tasks, progress=progress, description="cohort")
    rows = []
    for task, values in zip(tasks, metrics):
        patient = patients.iloc[task.patient]
        rows.append({"patient": task.patient, "seed": patient["seed"],
                     **{k: float(patient[k]) for k in names},
                     "controller": task.row_controller, **values,
                     **{f"controller.{k}": v
                        for k, v in sorted(task.scenario.component("controller").items())}})
    return patients, pd.DataFrame(rows)


def _stats(values: np.ndarray) -> dict[str, float]:
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return {"mean": math.nan, "sd": math.nan, "p5": math.nan, "p50": math.nan,
                "p95": math.nan}
    p5, p50, p95 = np.percentile(finite, [5.0, 50.0, 95.0])
    return {"mean": float(finite.mean()),
            "sd": float(finite.std(ddof=1)) if finite.size > 1 else math.nan,
            "p5": float(p5), "p50": float(p50), "p95": float(p95)}


def summarize(results: pd.DataFrame) -> pd.DataFrame:
    """One row per controller (in order of appearance): ``n`` patients and, for each of
    :data:`METRICS`, ``<label>_mean``, ``_sd`` (n - 1), ``_p5``, ``_p50``, ``_p95`` over the
    patients (NaN values left out)."""
    rows = []
    for controller in dict.fromkeys(results["controller"]):
        part = results[results["controller"] == controller]
        row: dict[str, float | str | int] = {"controller": controller, "n": len(part)}
        for label, column in METRICS.items():
            for stat, value in _stats(part[column].to_numpy(float)).items():
                row[f"{label}_{stat}"] = value
        rows.append(row)
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------------------------
# Outputs
# --------------------------------------------------------------------------------------------
COHORT_CSV = "cohort.csv"
SUMMARY_CSV = "cohort_summary.csv"
PATIENTS_CSV = "cohort_patients.csv"
DISTRIBUTIONS_CSV = "cohort_distributions.csv"
BOXPLOTS_PNG = "cohort_boxplots.png"
COHORT_JSON = "cohort.json"


def boxplots(results: pd.DataFrame, path: Path | str, *, cycles: int | None = None) -> Path:
    """Box plots of accuracy, J and fatigue per controller; whiskers at the 5th and 95th
    percentiles (as in the summary), the patients as dots."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    controllers = list(dict.fromkeys(results["controller"]))
    panels = (("accuracy_mean", "tracking accuracy (eq. 23) [%]"),
              ("J", "J (eq. 20), mean per cycle"),
              ("fatigue_final", "fatigue 1 - fitness, end of run"))
    fig = Figure(figsize=(11.0, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (column, label) in zip(axes, panels):
        data = [results.loc[results["controller"] == c, column].to_numpy(float)
                for c in controllers]
        data = [d[np.isfinite(d)] for d in data]
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        ax.set_xticks(range(1, len(controllers) + 1), controllers)
        for k, d in enumerate(data, start=1):
            jitter = np.linspace(-0.12, 0.12, len(d)) if len(d) > 1 else np.zeros(len(d))
            ax.plot(k + jitter, d, ".", ms=3, alpha=0.5, color="tab:blue")
        finite = np.concatenate(data) if data else np.array([])
        if column == "J" and finite.size and finite.min() > 0 and finite.max() > 100 * finite.min():
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    n = results["patient"].nunique()
    fig.suptitle(f"Virtual cohort: {n} patients"
                 f"{f', {cycles} gait cycles each' if cycles else ''} (whiskers 5-95 %)")
    path = Path(path)
    fig.savefig(path, dpi=120)
    return path


def write_cohort(patients: pd.DataFrame, results: pd.DataFrame, out_dir: Path | str, *,
                 cycles: int | None = None,
                 provenance: Mapping[str, Any] | None = None) -> list[Path]:
    """Write ``cohort.csv``, ``cohort_summary.csv``, ``cohort_patients.csv``,
    ``cohort_distributions.csv`` and ``cohort_boxplots.png`` into ``out_dir`` (created), and
    with ``provenance`` (the settings of the run: seed, engine, parameter set, gains files...)
    ``cohort.json``, which adds the commit and version."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, table in ((COHORT_CSV, results), (SUMMARY_CSV, summarize(results)),
                        (PATIENTS_CSV, patients), (DISTRIBUTIONS_CSV, distributions_table())):
        table.to_csv(out / name, index=False)
        paths.append(out / name)
    paths.append(boxplots(results, out / BOXPLOTS_PNG, cycles=cycles))
    if provenance is not None:
        paths.append(write_provenance(out / COHORT_JSON, provenance))
    return paths
