"""Controller tuning: eq. (20) minimised over the structured controllers of eq. (21).

* :func:`optimize` minimises J (by default the mean per cycle; ``J_horizon``) over a controller's
  own parameters (hybrid: kp, ki, kd, t_pc, t_pr; fes: kp, ki, kd; pam: t_pc, t_pr) with the
  constraints of eq. (18) (the controllers clamp 0..300 us and the supply caps the pressure at 600
  kPa by construction) and ``t_pc <= t_pr``. The inner loop runs on the compiled closed loop (or the
  reference, ``engine=``); the answer is confirmed by a full FMU co-simulation and both values of J
  are reported.
* :func:`sweep` evaluates J on a grid of two parameters (the paper's Tables 4 and 5).

Every evaluation is an independent task mapped through a :mod:`dropfoot.studies.executor` (local
processes or a Dask cluster): results do not depend on the executor.

``t_pc <= t_pr`` is kept by searching over ``t_pc`` and the inflation length
``t_pr - t_pc >= 0`` instead of ``t_pr``; ``t_pc = t_pr`` means no inflation (Table 5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import pandas as pd

from dropfoot.model.parameter_sets import ParameterSet, controller_entries
from dropfoot.model.parameters import CONTROLLERS, GAIT, make_params, tuned
from dropfoot.sim.evaluation import evaluate
from dropfoot.sim.metrics import DEFAULT_J_HORIZON, check_horizon
from dropfoot.system.parameter_files import ParamsSpec, load_parameter_set
from dropfoot.system.scenario import Scenario

__all__ = ["TUNED", "PER_SAMPLE_GAINS", "tuned_names", "pid_form_of", "search_range", "Task",
           "evaluate_task", "sweep", "TABLE4", "TABLE5",
           "OptimizationResult", "optimize", "hybrid_starts", "cycle_period_of", "STUDY_OPTIMA"]

TUNED: dict[str, tuple[str, ...]] = {
    name: tuple(p.name for p in tuned(table))
    for name, table in CONTROLLERS.items() if tuned(table)}
"""The parameters eq. (20) is minimised over, per controller (§3.2): those of the controller's
parameter table that carry a search range (the continuous PID form, ``pid_form`` 0; see
:func:`tuned_names` for the per-sample form)."""

PER_SAMPLE_GAINS: dict[str, str] = {"ki": "ki_sample", "kd": "kd_sample"}
"""The gains the per-sample PID form (``pid_form`` 1) uses in place of the continuous ones."""


def pid_form_of(controller: str, values: Mapping[str, float]) -> float:
    """The PID form ``values`` select for ``controller`` (its table's default when absent)."""
    table = {p.name: p.default for p in CONTROLLERS[controller]}
    return float(values.get("pid_form", table.get("pid_form", 0.0)))


def tuned_names(controller: str, pid_form: float | None = None) -> tuple[str, ...]:
    """The parameters the optimiser tunes for ``controller`` under the PID form ``pid_form``
    (default: its table's): :data:`TUNED`, with ``ki_sample``, ``kd_sample`` in place of
    ``ki``, ``kd`` for the per-sample form (1)."""
    if pid_form is None:
        pid_form = pid_form_of(controller, {})
    names = TUNED[controller]
    if pid_form == 1.0:
        names = tuple(PER_SAMPLE_GAINS.get(n, n) for n in names)
    return names


def search_range(controller: str, name: str, period: float) -> tuple[float, float]:
    """The search range of one tuned parameter, valve times up to ``period``. The per-sample
    gains are searched over the same numbers as the continuous ones: both readings take the
    numbers of Tables 3-4 at face value, each in its own unit (docs/equations.md §8)."""
    continuous = {v: k for k, v in PER_SAMPLE_GAINS.items()}.get(name, name)
    table = {p.name: p for p in CONTROLLERS[controller]}
    return table[continuous].search_range(period)

STUDY_OPTIMA: dict[str, dict[str, float]] = {
    "fes": {"kp": 0.0, "ki_sample": 0.0, "kd_sample": 1000.0},
    "pam": {"t_pc": 0.03481542078600751, "t_pr": 0.16578915053609394},
    "hybrid": {"kp": 0.0, "ki_sample": 0.0, "kd_sample": 7.750517392206402e-05,
               "t_pc": 0.0372534819170007, "t_pr": 0.16783074435840997},
}
"""Each controller's optimum of J (mean per cycle) over the paper's 60-cycle horizon on the
``paper-fit`` set, with the default readings (per-sample PID, valve times from toe-off): the
study's tuning (``studies.study.obtain_parameters``, the defaults of
``studies.search_defaults``, seed 1, compiled engine) as run by
``.venv/bin/python scripts/results.py --out docs/results.md --workers 2``, which
``dropfoot study --params paper-fit --cycles 60 --workers 2`` repeats. Used by the tests of the
paper's qualitative claims (``tests/integration/test_paper_claims.py``); rerun after a change
of the model or of paper-fit and copy the optima from ``docs/results.json``."""

def _gain(name: str) -> str:
    """``name`` (``ki``, ``kd``) as the FES controller's default PID form calls it."""
    return PER_SAMPLE_GAINS.get(name, name) if pid_form_of("fes", {}) == 1.0 else name


TABLE4 = {"x": ("kp", (10.0, 100.0, 500.0, 1000.0)), "y": (_gain("kd"), (10.0, 100.0, 500.0)),
          "fixed": {_gain("ki"): 5.0}, "controller": "fes"}
"""The paper's Table 4: FES-only J over kp x kd with ki = 5, the gains named as the default PID
form reads them (per sample: ``kd_sample``, ``ki_sample``)."""
TABLE5 = {"x": ("t_pc", (0.0, 0.2, 0.4, 0.6)), "y": ("t_pr", (0.2, 0.4, 0.6, 0.8)),
          "fixed": {}, "controller": "pam"}
"""The paper's Table 5: PAM-only J over t_pc x t_pr (N/A where t_pc > t_pr)."""


@dataclass(frozen=True)
class Task:
    """One evaluation: a scenario, the engine to score it on and the reading of J's horizon
    (:data:`~dropfoot.sim.metrics.J_HORIZONS`); picklable, so that any executor can run it."""

    scenario: Scenario
    engine: str = "compiled"
    J_horizon: str = DEFAULT_J_HORIZON

    @classmethod
    def of(cls, controller: str, cycles: int, parameters: Mapping[str, float],
           gait: Mapping[str, float] | None = None, engine: str = "compiled",
           params: ParamsSpec = "physiological",
           J_horizon: str = DEFAULT_J_HORIZON) -> "Task":
        """The task of ``controller`` with ``parameters`` (and gait overrides) over
        ``cycles``, on the parameter set ``params``, J read with ``J_horizon``."""
        overrides = {"controller": dict(parameters), **({"gait": dict(gait)} if gait else {})}
        return cls(Scenario(controller, overrides, cycles, params), engine, J_horizon)


def evaluate_task(task: Task) -> dict[str, float]:
    """Run one task on its engine: J and its terms (under the task's ``J_horizon``) and the
    mean accuracy."""
    result = evaluate(task.scenario, engine=task.engine,  # type: ignore[arg-type]
                      J_horizon=task.J_horizon)
    return {**result.costs, "accuracy_mean": result.accuracy_mean}


def _map(executor, tasks: Sequence[Task], progress, description: str) -> list[dict]:
    if executor is None:
        return [evaluate_task(t) for t in tasks]
    return executor.map(evaluate_task, list(tasks), progress=progress, description=description)


def sweep(controller: str, x: tuple[str, Sequence[float]], y: tuple[str, Sequence[float]],
          fixed: Mapping[str, float] | None = None, cycles: int = 3, executor=None,
          progress: Callable[[int, int], None] | None = None,
          engine: str = "compiled", params: ParamsSpec = "physiological",
          J_horizon: str = DEFAULT_J_HORIZON) -> pd.DataFrame:
    """J on the grid ``x`` x ``y`` (one row per point, ``J`` NaN where ``t_pc > t_pr``).

    Parameters
    ----------
    controller
        ``fes``, ``pam`` or ``hybrid``.
    x, y
        ``(parameter, values)`` of the two swept parameters.
    fixed
        Other controller parameters held at these values.
    cycles
        Gait cycles per evaluation.
    executor
        A :mod:`dropfoot.studies.executor` executor; ``None`` runs in this process.
    params
        The parameter set every point runs on (:class:`~dropfoot.system.scenario.Scenario`).
    J_horizon
        How the per-cycle costs make each point's J (default: the mean per cycle).
    """
    check_horizon(J_horizon)
    params = load_parameter_set(params)  # once, not per point
    names = (x[0], y[0])
    points, tasks = [], []
    for vx in x[1]:
        for vy in y[1]:
            point = {**dict(fixed or {}), names[0]: float(vx), names[1]: float(vy)}
            points.append(point)
            if point.get("t_pc", -math.inf) > point.get("t_pr", math.inf):
                continue  # N/A in Table 5: exhausting before inflating
            tasks.append(Task.of(controller, cycles, point, engine=engine, params=params,
                                 J_horizon=J_horizon))
    results = iter(_map(executor, tasks, progress, f"sweep {controller}"))
    rows = []
    for point in points:
        na = point.get("t_pc", -math.inf) > point.get("t_pr", math.inf)
        values = {"J": math.nan, "J_tracking": math.nan, "J_fatigue": math.nan,
                  "J_pressure": math.nan, "accuracy_mean": math.nan} if na else next(results)
        rows.append({names[0]: point[names[0]], names[1]: point[names[1]], **values})
    return pd.DataFrame(rows)


@dataclass
class OptimizationResult:
    """The optimum and how it was confirmed."""

    controller: str
    parameters: dict[str, float]
    J: float
    """J (under :attr:`J_horizon`) on the engine of the search (the inner loop)."""
    accuracy_mean: float
    evaluations: int
    J_cosim: float | None = None
    """The same setting confirmed by the FMU co-simulation."""
    accuracy_cosim: float | None = None
    params: ParameterSet | None = None
    """The parameter set the controller was tuned on."""
    search: str = ""
    """How the optimum was found (method, settings, horizon, engine): its provenance."""
    J_horizon: str = DEFAULT_J_HORIZON
    """The reading of J's horizon minimised (and of :attr:`J`, :attr:`J_cosim`)."""

    def tuned_set(self) -> ParameterSet:
        """The tuning parameter set with the tuned controller in it (what ``dropfoot optimize``
        writes as ``optimum_<controller>.ssv``): every own parameter of the controller, the
        tuned ones with :attr:`search` as provenance, the others as the set (or the
        controller's table) gives them."""
        base = self.params if self.params is not None else load_parameter_set("physiological")
        own = base.values("controller") if base.controller == self.controller else {}
        provenance = {name: f"{self.search}; J = {self.J:.6g}" for name in self.parameters}
        for name in own:
            entry = base.entry("controller", name)
            if name not in provenance and entry is not None:
                provenance[name] = entry.provenance
        origin = f"'{base.name}'" + (f" ({base.path}, sha256 {base.sha256})" if base.path
                                     else "")
        return base.with_entries(
            controller_entries(self.controller, {**own, **self.parameters}, provenance),
            name=f"optimum_{self.controller}", controller=self.controller,
            description=f"the {self.controller} controller tuned by dropfoot optimize "
                        f"(J = {self.J:.6g}) on parameter set {origin}")

    def row(self) -> dict[str, float | str | None]:
        """One row of a Table-3-like table."""
        return {"controller": self.controller, **self.parameters, "J": self.J,
                "J_horizon": self.J_horizon,
                "J_cosim": self.J_cosim, "accuracy_mean": self.accuracy_mean,
                "accuracy_cosim": self.accuracy_cosim, "evaluations": self.evaluations}


def hybrid_starts(fes: Mapping[str, float] | None, pam: Mapping[str, float] | None,
                  period: float | None = None, pid_form: float | None = None
                  ) -> list[dict[str, float]]:
    """Hybrid starting points made of the FES-only and PAM-only optima.

    The hybrid law (21) with no inflation (``t_pc = t_pr``) is the FES-only controller, and with
    zero gains it is the PAM-only controller, so both optima are points of the hybrid search
    space; so is their combination. Started from them, the hybrid optimum cannot be worse than
    either single-actuator optimum (the paper's claim that hybrid J is lower is then a question
    of whether the combination helps, not of the optimiser's luck). ``period`` is the gait's
    cycle period (default: the physiological set's); ``pid_form`` names the gains
    (:func:`tuned_names`; default: the table's form) and is part of every start.
    """
    if period is None:
        period = cycle_period_of(load_parameter_set("physiological"))
    if pid_form is None:
        pid_form = pid_form_of("hybrid", {})
    gains, valves = tuned_names("fes", pid_form), TUNED["pam"]
    form = {"pid_form": float(pid_form)}
    starts = []
    if fes is not None:
        starts.append({**form, **{k: fes[k] for k in gains}, "t_pc": period, "t_pr": period})
    if pam is not None:
        starts.append({**form, **{k: 0.0 for k in gains}, **{k: pam[k] for k in valves}})
    if fes is not None and pam is not None:
        starts.append({**form, **{k: fes[k] for k in gains}, **{k: pam[k] for k in valves}})
    return starts


def cycle_period_of(params: ParameterSet) -> float:
    """The gait cycle period [s] of ``params`` (the valve times range over the cycle)."""
    return float(make_params(GAIT, params.values("gait")).cycle_period)


def _initial_population(names: Sequence[str], bounds: Sequence[tuple[float, float]],
                        starts: Sequence[Mapping[str, float]], popsize: int, seed: int,
                        fixed: Mapping[str, float]) -> np.ndarray:
    """A seeded Latin hypercube over ``bounds`` whose first rows are the ``starts``.

    The starts are written in search coordinates (``t_pr`` as the inflation length from
    ``t_pc``, searched or ``fixed``) and clipped into the bounds. A zero-width bound (``t_pc``
    fixed at the cycle end) is filled with its one value.
    """
    from scipy.stats import qmc

    low, high = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    size = max(popsize * len(names), len(starts), 5)  # scipy needs at least 5 members
    unit = qmc.LatinHypercube(d=len(names), seed=seed).random(size)
    population = low + unit * (high - low)  # qmc.scale refuses zero-width bounds
    for row, start in enumerate(starts):
        s = {n: float(start[n]) for n in names}
        if "t_pr" in s:
            s["t_pr"] = max(0.0, s["t_pr"] - float(s.get("t_pc", fixed.get("t_pc", 0.0))))
        population[row] = np.clip([s[n] for n in names], low, high)
    return population


def optimize(controller: str, cycles: int = 3, *, executor=None,
             starts: Sequence[Mapping[str, float]] = (), popsize: int = 6, maxiter: int = 8,
             seed: int = 1,
             fixed: Mapping[str, float] | None = None,
             progress: Callable[[int, int], None] | None = None,
             engine: str = "compiled",
             params: ParamsSpec = "physiological",
             J_horizon: str = DEFAULT_J_HORIZON) -> OptimizationResult:
    """Minimise J of eq. (20) (by default the mean per cycle) over the controller's
    parameters.

    A global search (scipy's differential evolution, seeded, generations evaluated in parallel
    through ``executor``) followed by a local polish (Nelder-Mead), both on ``engine``
    (the compiled closed loop by default; ``"reference"`` for the scipy ground truth).

    Parameters
    ----------
    controller
        ``hybrid``, ``fes`` or ``pam``.
    cycles
        Gait cycles per evaluation.
    executor
        Where generations are evaluated; ``None`` in this process.
    starts
        Initial guesses placed in the first population (e.g. the paper's Table 3, or for the
        hybrid controller the FES-only and PAM-only optima, which are points of its own search
        space: with them the hybrid optimum can be no worse than either). The rest of the
        population is a seeded Latin hypercube, as differential evolution's default.
    popsize, maxiter, seed
        Differential-evolution settings (population ``popsize`` x number of parameters).
    fixed
        Tuned parameters held fixed (removed from the search); a ``pid_form`` here (or in the
        set's values for this controller) selects which gains are tuned (:func:`tuned_names`).
    params
        The parameter set the controller is tuned on (the plant, the gait and, when the set
        carries them for this controller, its other controller values); the valve times range
        over its gait cycle.
    J_horizon
        The reading of J minimised: ``"mean"`` per cycle (default), ``"first"`` cycle from a
        rested muscle or ``"sum"`` over the cycles (:data:`~dropfoot.sim.metrics.J_HORIZONS`).
    """
    from scipy.optimize import differential_evolution, minimize

    if controller not in TUNED:
        raise ValueError(f"controller must be one of {', '.join(TUNED)}, got '{controller}'")
    check_horizon(J_horizon)
    params = load_parameter_set(params)  # once, not per candidate
    period = cycle_period_of(params)
    fixed = dict(fixed or {})
    own = params.values("controller") if params.controller == controller else {}
    pid_form = pid_form_of(controller, {**own, **fixed})
    names = [n for n in tuned_names(controller, pid_form) if n not in fixed]
    bounds = [search_range(controller, n, period) for n in names]
    if "t_pc" in fixed and "t_pr" in names:  # the inflation length can only reach the cycle end
        bounds[names.index("t_pr")] = (0.0, period - float(fixed["t_pc"]))
    counter = {"n": 0}

    def params_of(z) -> dict[str, float]:
        full = dict(fixed)
        full.update({n: float(v) for n, v in zip(names, z)})
        if "t_pc" in full and "t_pr" in full and "t_pr" in names:
            full["t_pr"] = min(full["t_pc"] + full["t_pr"], period)  # search holds the length
        return full

    def tasks_of(zs) -> list[Task]:
        return [Task.of(controller, cycles, params_of(z), engine=engine, params=params,
                        J_horizon=J_horizon) for z in zs]

    def batch(zs) -> list[float]:
        counter["n"] += len(zs)
        return [r["J"] for r in _map(executor, tasks_of(zs), progress, f"optimize {controller}")]

    def mapper(func, zs):  # differential_evolution's `workers`: evaluate a generation at once
        return batch(list(zs))

    init = _initial_population(names, bounds, starts, popsize, seed, fixed)
    result = differential_evolution(lambda z: batch([z])[0], bounds, popsize=popsize,
                                    maxiter=maxiter, seed=seed, polish=False, init=init,
                                    workers=mapper, updating="deferred", tol=1e-3)
    local = minimize(lambda z: batch([np.clip(z, [b[0] for b in bounds],
                                              [b[1] for b in bounds])])[0],
                     result.x, method="Nelder-Mead",
                     options={"maxfev": 10 * len(names), "xatol": 1e-3, "fatol": 1e-3})
    best = local.x if local.fun < result.fun else result.x
    best = np.clip(best, [b[0] for b in bounds], [b[1] for b in bounds])
    final = evaluate_task(tasks_of([best])[0])
    search = (f"dropfoot optimize: differential evolution (popsize {popsize}, maxiter "
              f"{maxiter}, seed {seed}) and a Nelder-Mead polish of J of eq. (20) (J_horizon "
              f"'{J_horizon}') over "
              f"{cycles} cycles on the {engine} engine, parameter set '{params.name}'")
    return OptimizationResult(controller, params_of(best), final["J"], final["accuracy_mean"],
                              counter["n"] + 1, params=params, search=search,
                              J_horizon=J_horizon)
