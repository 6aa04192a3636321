"""The Python API: what a notebook user calls. The command line is a thin layer over it.

>>> import dropfoot
>>> run = dropfoot.simulate(dropfoot.Scenario("hybrid", cycles=2))   # doctest: +SKIP
>>> run.summary["J"], run.cycles["accuracy"].tolist()                  # doctest: +SKIP

Every function takes a :class:`~dropfoot.system.scenario.Scenario` (or builds one from a
controller name) and returns an object, never prints. ``params=`` selects the parameter set
everywhere (``"physiological"``, ``"paper-fit"``, an ``.ssv`` path or a
:class:`~dropfoot.model.parameter_sets.ParameterSet`); a scenario's own overrides beat it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Sequence

import pandas as pd

from dropfoot.model.parameter_sets import ParameterSet
from dropfoot.system.parameter_files import ParamsSpec, load_parameter_set, write_parameter_set
from dropfoot.system.scenario import Scenario

__all__ = ["Run", "simulate", "evaluate", "optimize", "build_fmus", "validate_fmu",
           "ParameterSet", "load_parameter_set", "write_parameter_set", "identify", "clinic",
           "Identified", "Clinic", "virtual_patient"]

DEFAULT_FMU_DIR = Path("build/fmus")


@dataclass
class Run:
    """A co-simulated run: its time series, one row per gait cycle, and the summary.

    Attributes
    ----------
    scenario : Scenario
        What ran.
    timeseries : pandas.DataFrame
        ``time`` and ``<instance>.<variable>`` columns (SI units, ``timeseries.attrs["units"]``);
        a run streamed to disk (``simulate(stream_to=...)``) reads its file at each access.
    cycles : pandas.DataFrame
        Per cycle: ``accuracy`` (eq. 23, %), ``fatigue``, ``J`` and its three terms (eq. 20),
        peaks and violations of eq. (18).
    summary : dict
        What ``summary.json`` holds: J (mean per cycle), accuracies, fatigue, timings, settings.
    """

    scenario: Scenario
    cycles: pd.DataFrame
    summary: dict[str, Any]
    _run: Any = field(repr=False, default=None)

    @property
    def timeseries(self) -> pd.DataFrame:
        return self._run.timeseries

    @property
    def J(self) -> float:
        """Mean per-cycle cost of eq. (20)."""
        return float(self.summary["J"])

    def write(self, out_dir: Path | str) -> list[Path]:
        """Write ``timeseries.csv`` (+ ``timeseries.units.json``), ``cycles.csv``,
        ``summary.json``, the figures and ``SystemStructure.ssd`` into ``out_dir``; staged,
        so a failure leaves nothing half-written. Returns the files written."""
        from dropfoot.io.outputs import write_outputs

        return write_outputs(self._run, out_dir)

    def write_into(self, folder: Path | str) -> list[Path]:
        """Write the same files straight into ``folder``, with no staging of its own (for a
        folder that is itself a staging folder, as the command line uses)."""
        from dropfoot.io.outputs import write_run_files

        return write_run_files(self._run, Path(folder))


def _scenario(scenario: Scenario | str, cycles: int | None,
              params: ParamsSpec | None = None) -> Scenario:
    """``scenario`` (a controller name: ``Scenario(name)``) with ``cycles`` and ``params``
    when given."""
    if isinstance(scenario, str):
        return Scenario(scenario, cycles=60 if cycles is None else cycles,
                        params="physiological" if params is None else params)
    if params is not None:
        scenario = scenario.with_params(params)
    return scenario if cycles is None else scenario.with_cycles(cycles)


def simulate(scenario: Scenario | str = "hybrid", *, cycles: int | None = None,
             base_step: float | None = None, record_interval: float = 5e-3,
             algorithm: Literal["jacobi", "gauss-seidel"] = "jacobi",
             fmu_dir: Path | str = DEFAULT_FMU_DIR,
             progress: Callable[[float], None] | None = None,
             stream_to: Path | str | None = None,
             announce: Callable[[str], None] | None = None,
             params: ParamsSpec | None = None) -> Run:
    """Co-simulate the orthosis of ``scenario`` with its FMUs and score every gait cycle.

    Parameters
    ----------
    scenario : Scenario or str
        What to run; a controller name is ``Scenario(name)`` (Table 3 settings, 60 cycles).
    cycles : int, optional
        Override the scenario's number of gait cycles.
    base_step : float, optional
        Macro step of the master [s] (default: the FMUs' DefaultExperiment step, 1 ms).
    record_interval : float
        Recording interval [s], a multiple of ``base_step``.
    algorithm : {"jacobi", "gauss-seidel"}
        Master algorithm.
    fmu_dir : path
        Folder of the FMUs; they are built there if missing or built from other code.
    progress : callable, optional
        Called with the simulated time [s] after every recorded sample.
    stream_to : path, optional
        A folder to write ``timeseries.csv`` into while the run goes on: memory stays bounded
        for runs of thousands of cycles (``Run.timeseries`` then reads the file).
    announce : callable, optional
        Called with a one-line message before the FMUs are (re)built (builds take a while).
    params : ParameterSet, str or path, optional
        Run on this parameter set instead of the scenario's (``"physiological"``,
        ``"paper-fit"``, an ``.ssv`` file); the scenario's overrides stay on top. Recorded in
        ``summary["settings"]["parameter_set"]``.

    Returns
    -------
    Run

    Raises
    ------
    dropfoot.errors.SettingsError, dropfoot.errors.ParameterError
        Bad settings or parameters (each named, with the allowed range).
    cosim.errors.CosimError
        An FMU failed during the run.
    """
    from dropfoot.fmi.build import DEFAULT_MACRO_STEP
    from dropfoot.fmi.library import ensure_fmus
    from dropfoot.sim.cosimulation import SimulationSettings, run_simulation

    scenario = _scenario(scenario, cycles, params)
    settings = SimulationSettings.from_scenario(
        scenario, base_step=DEFAULT_MACRO_STEP if base_step is None else base_step,
        record_interval=record_interval, algorithm=algorithm)
    ensure_fmus(fmu_dir, announce=announce)
    result = run_simulation(settings, fmu_dir, progress=progress, stream_to=stream_to)
    return Run(scenario, result.cycles, result.summary, result)


def evaluate(scenario: Scenario | str = "hybrid", *, cycles: int | None = None,
             engine: Literal["compiled", "reference", "cosim"] = "reference",
             fmu_dir: Path | str = DEFAULT_FMU_DIR, params: ParamsSpec | None = None) -> Any:
    """Score a scenario's controller setting over its gait cycles on either engine.

    Parameters
    ----------
    scenario : Scenario or str
        One of our controllers (``hybrid``, ``fes``, ``pam``, ``none``) with its overrides.
    engine : {"compiled", "reference", "cosim"}
        The compiled closed loop (generated from the equations; fast, within 1e-5 of the
        reference's J), the monolithic reference (scipy, tight tolerances, the ground truth) or
        the FMU co-simulation.
    params : ParameterSet, str or path, optional
        Score on this parameter set instead of the scenario's.

    Returns
    -------
    dropfoot.sim.evaluation.Evaluation
        ``.J``, ``.accuracy_mean`` and ``.cycles`` (one row per cycle).
    """
    from dropfoot.errors import SettingsError
    from dropfoot.sim.evaluation import evaluate as run_evaluation

    scenario = _scenario(scenario, cycles, params)
    if scenario.controller_name is None:
        raise SettingsError("evaluate scores our controllers only; co-simulate a third-party "
                            "controller FMU with dropfoot.simulate")
    return run_evaluation(scenario, engine=engine, fmu_dir=fmu_dir)


def optimize(controller: str = "hybrid", *, cycles: int = 3, popsize: int = 6,
             maxiter: int = 8, seed: int = 1, starts: Sequence[Mapping[str, float]] = (),
             fixed: Mapping[str, float] | None = None, executor: Any = None,
             progress: Callable[[int, int], None] | None = None,
             engine: Literal["compiled", "reference"] = "compiled",
             params: ParamsSpec = "physiological", J_horizon: str = "mean") -> Any:
    """Minimise J of eq. (20) over a controller's tunable parameters.

    Differential evolution (seeded) then a Nelder-Mead polish, on ``engine`` (the compiled
    closed loop by default), on the parameter set ``params``, of J read with ``J_horizon``
    (``"mean"`` per cycle, ``"first"`` cycle or ``"sum"``, docs/equations.md §8);
    see :func:`dropfoot.studies.tuning.optimize` for every setting.

    Returns
    -------
    dropfoot.studies.tuning.OptimizationResult
        ``.parameters``, ``.J``, ``.accuracy_mean``, ``.evaluations``; ``.tuned_set()`` is
        ``params`` with the tuned controller in it (:func:`write_parameter_set` saves it).
    """
    from dropfoot.studies.tuning import optimize as run_optimize

    return run_optimize(controller, cycles, executor=executor, starts=starts, popsize=popsize,
                        maxiter=maxiter, seed=seed, fixed=fixed, progress=progress,
                        engine=engine, params=params, J_horizon=J_horizon)


def build_fmus(out_dir: Path | str = DEFAULT_FMU_DIR) -> list[Path]:
    """Build every FMU of this checkout (plant, gait, the four controllers) into ``out_dir``;
    returns their paths."""
    from dropfoot.fmi.build import build_all

    return build_all(out_dir)


def validate_fmu(path: Path | str, role: str | None = None) -> Any:
    """Check any FMU against the FMI 2.0 rules and, when its role is known (or given:
    ``"controller"``, ``"muscle"``, ...), our interface contract.

    Returns
    -------
    dropfoot.system.validate.Report
        ``.ok``, ``.role`` and ``.problems`` (each with ``.check`` and ``.message``).
    """
    from dropfoot.system.validate import validate

    return validate(path, role)


# ------------------------------------------------------------------ identification (issue 12)
@dataclass
class Identified:
    """A patient's model identified from clinical tests (what :func:`identify` returns).

    Attributes
    ----------
    parameter_set : ParameterSet
        The identified values, each with its provenance (test, file, 95 % CI); the rest from
        the base set. ``write_parameter_set`` saves it; ``--params`` loads it.
    identification : dropfoot.identification.procedure.Identification
        Every test's fit: ``.results[test].fit.values``, ``.interval(name)``, accuracies.
    J_check : float
        J of eq. (20) of the hybrid controller on the set, 2 cycles of the compiled closed
        loop (the set runs).
    settings : dict
        What was run (data, tests, split, CI method, seed, base set).
    """

    parameter_set: ParameterSet
    identification: Any
    J_check: float
    settings: dict[str, Any]

    @property
    def accuracy(self) -> pd.DataFrame:
        """One row per test: eq. (22) fitting and prediction accuracy (Tables 1-2)."""
        from dropfoot.identification.report import accuracy_table

        return accuracy_table(self.identification)

    @property
    def parameters(self) -> pd.DataFrame:
        """One row per fitted value: value, 95 % CI, how it was found, status."""
        from dropfoot.identification.report import parameter_table

        return parameter_table(self.identification)

    def write(self, out: Path | str, report: Path | str | None = None) -> list[Path]:
        """Write the set to ``out`` (``.ssv``, atomically) and the report (accuracy.csv,
        parameters.csv, residual plots, identification.json) into ``report`` (default
        ``<out>_report`` beside it, staged). Returns the files written."""
        from dropfoot.identification.report import write_report
        from dropfoot.io.outputs import staged_output, write_provenance

        out = Path(out)
        report = Path(report) if report is not None else out.with_name(f"{out.stem}_report")
        out.parent.mkdir(parents=True, exist_ok=True)
        with staged_output(report) as staging:
            written = write_report(self.identification, staging)
            write_provenance(staging / "identification.json",
                             {**self.settings, "out": str(out), "J_check": self.J_check})
            # last in the block: a set that cannot be written publishes no report either
            write_parameter_set(self.parameter_set, out)
        return [report / p.name for p in written] + [report / "identification.json", out]


def identify(data: Path | str | Sequence[Path | str], out: Path | str | None = None, *,
             params: ParamsSpec = "physiological", tests: Sequence[str] | None = None,
             split: float = 0.5, ci: Literal["auto", "bootstrap", "jacobian"] = "auto",
             samples: int | None = None, seed: int = 0, name: str = "identified",
             report: Path | str | None = None,
             progress: Callable[[str], None] | None = None) -> Identified:
    """Identify a patient's model from clinical test data (Definition 1 of the paper).

    Parameters
    ----------
    data : path or sequence of paths
        A folder of ``<test>.csv`` files, or files named after their tests (formats:
        docs/identification.md).
    out : path, optional
        Write the parameter set there (``.ssv``) and the report beside it
        (:meth:`Identified.write`); nothing is written when the run fails.
    params : ParameterSet, str or path
        The set that starts the fits and keeps every value not identified.
    tests : sequence of str, optional
        Only these tests (default: every file found).
    split : float
        Share of the trials (or rows) fitted for the fitting accuracy; the rest is predicted.
    ci : {"auto", "bootstrap", "jacobian"}
        Confidence intervals: a seeded bootstrap (trials resampled, or residual blocks), the
        Jacobian's (assume independent residuals; tests 2-3 from their joint fit), or
        ``auto``: bootstrap where there are at least 3 trials or blocks. On three clinic seeds
        they covered the truth about equally (docs/identification.md); the bootstrap costs N
        refits per test.
    samples : int, optional
        Bootstrap refits per test (default 100).
    seed : int
        Seed of the bootstrap.
    name : str
        Name of the parameter set.
    report : path, optional
        Report folder (default ``<out>_report``).
    progress : callable, optional
        Called with a line saying what starts.

    Returns
    -------
    Identified

    Raises
    ------
    dropfoot.identification.data.DataError
        Bad data: one line naming the file, line and column.
    dropfoot.identification.procedure.IdentificationError
        A fit that fails, inconsistent values, or a set that does not run in closed loop.
    dropfoot.errors.ParameterSetError
        A bad ``params``.

    Examples
    --------
    >>> found = dropfoot.identify("clinic/", "patient.ssv")          # doctest: +SKIP
    >>> found.parameters[["parameter", "value", "ci_low", "ci_high"]]  # doctest: +SKIP
    """
    from dropfoot.identification.data import read_protocol
    from dropfoot.identification.procedure import (
        BOOTSTRAP_SAMPLES,
        check_closed_loop,
        identified_set,
    )
    from dropfoot.identification.procedure import identify as run_identification

    base = load_parameter_set(params)
    samples = BOOTSTRAP_SAMPLES if samples is None else samples
    sources = [data] if isinstance(data, (str, Path)) else list(data)
    protocol = read_protocol(sources, tests)
    ident = run_identification(protocol, base, split, progress=progress, ci=ci,
                               samples=samples, seed=seed)
    found = identified_set(ident, name)
    if progress:
        progress("checking the set in closed loop")
    settings = {"data": [str(d) for d in sources], "tests": list(ident.results),
                "split": split, "ci": ci, "bootstrap_samples": samples, "seed": seed,
                "ci_by_test": {t: r.fit.ci for t, r in ident.results.items()},
                "coupled_passes": ident.coupled_passes,
                "coupled_converged": ident.coupled_converged, "base": base.provenance()}
    result = Identified(found, ident, check_closed_loop(found), settings)
    if out is not None:
        result.write(out, report)
    return result


def virtual_patient(seed: int) -> ParameterSet:
    """Patient ``seed`` of the virtual population (the distributions of ``dropfoot
    cohort``): its sampled values, the rest physiological."""
    from dropfoot.model.parameter_sets import physiological
    from dropfoot.studies.population import patient_overrides, sample_patient

    return physiological().with_values(
        patient_overrides(sample_patient(seed)),
        f"virtual patient of seed {seed} (dropfoot.studies.population)",
        name=f"patient-{seed}", description=f"virtual patient of seed {seed}: the sampled "
        f"values of dropfoot.studies.population, the rest physiological")


@dataclass
class Clinic:
    """The tests of a virtual clinic (what :func:`clinic` returns).

    Attributes
    ----------
    truth : ParameterSet
        The patient the tests ran on.
    records : dict
        ``{test: {column: array}}`` with a ``trial`` column, as written to ``<test>.csv``.
    seed : int
        Seed of the sensor noise and the protocols' random levels.
    """

    truth: ParameterSet
    records: dict[str, Any]
    seed: int

    def write(self, out: Path | str) -> list[Path]:
        """``<test>.csv`` per test, ``truth.ssv`` and ``clinic.json`` into ``out`` (staged:
        nothing half-written). Returns the files written."""
        from dropfoot.identification.clinic import (
            TRUTH_FILE,
            Sensors,
            sensors_record,
            write_clinic,
        )
        from dropfoot.io.outputs import staged_output, write_provenance

        out = Path(out)
        with staged_output(out) as staging:
            names = [p.name for p in write_clinic(self.records, staging, {
                "patient": self.truth.name, "noise seed": self.seed,
                "generated by": "dropfoot clinic"})]
            write_parameter_set(self.truth, staging / TRUTH_FILE)
            write_provenance(staging / "clinic.json", {
                "patient": self.truth.name, "seed": self.seed, "tests": list(self.records),
                "sensors": sensors_record(Sensors()), "truth": TRUTH_FILE})
        return [out / n for n in names + [TRUTH_FILE, "clinic.json"]]


def clinic(patient: int | ParamsSpec, out: Path | str | None = None, *, seed: int = 0,
           tests: Sequence[str] | None = None) -> Clinic:
    """Run the seven tests of Definition 1 on a virtual patient, as a clinic records them.

    Parameters
    ----------
    patient : int, ParameterSet, str or path
        A seed of the virtual population (:func:`virtual_patient`) or a parameter set.
    out : path, optional
        Write the tests there (:meth:`Clinic.write`).
    seed : int
        Seed of the sensor noise and of the protocols' random levels and phases.
    tests : sequence of str, optional
        Which tests (default all; names in docs/identification.md).

    Returns
    -------
    Clinic

    Examples
    --------
    >>> visit = dropfoot.clinic(7, "clinic/")                 # doctest: +SKIP
    >>> found = dropfoot.identify("clinic/", "patient.ssv")   # doctest: +SKIP
    """
    from dropfoot.errors import SettingsError
    from dropfoot.identification.clinic import PROTOCOLS, Sensors, run_clinic

    if isinstance(patient, bool):
        raise SettingsError(f"patient must be a seed or a parameter set, got {patient!r}")
    truth = virtual_patient(patient) if isinstance(patient, int) else load_parameter_set(patient)
    unknown = [t for t in (tests or ()) if t not in PROTOCOLS]
    if unknown:
        raise SettingsError(f"unknown test(s) {', '.join(unknown)} (known: "
                            f"{', '.join(PROTOCOLS)})")
    visit = Clinic(truth, run_clinic(truth, seed, Sensors(), tests), seed)
    if out is not None:
        visit.write(out)
    return visit
