"""Calibration to the paper: fit what the paper leaves unpublished to every number it publishes.

The paper (Hodgins & Freeman) publishes results, not the plant: its §4.1 sizing, Table 3's J and
accuracy, the J grids of Tables 4 and 5, the fatigue plateaus of Fig. 9 and the accuracy trends
of Fig. 8 (and Table 7's probe, an FMU co-simulation too slow to fit to). This module states
each as a :class:`Target` (what, where in the paper, the paper's value, how ours is computed, a
residual), bounds the unpublished plant parameters by ranges justified one by one in
:data:`FREE` and fits them by differential evolution on the compiled closed loop:

1. **Screening** (:func:`screen`): the loss at the start point under every combination of the
   paper's readings (``pid_form``, ``valve_origin``, ``exhaust_law``, ``J_horizon``;
   docs/equations.md §8). Cheap: one loss per reading.
2. **Fit** (:func:`fit`) of the continuous parameters under the best reading(s), seeded, its
   generations mapped over an executor, stopped cleanly by a time budget (the best point so far
   is kept) and never crashed by a failing candidate (a large finite penalty instead).
3. **Result** (:class:`Calibration`): the fitted values as a parameter set ``paper-fit``
   (:meth:`Calibration.parameter_set`), and a report (:func:`write_calibration`).

The paper's gains and valve times are inputs of the targets, never fitted. Nothing here
hard-codes a default of the parameter tables: the start point is the base parameter set's values
(clipped into the bounds), and the bounds are this module's own table.
"""
from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from dropfoot.errors import ParameterError
from dropfoot.model.parameter_sets import ParameterSet
from dropfoot.model.parameters import (
    ANKLE,
    CONTROLLERS,
    DEG,
    EXHAUST_MATCH_PA,
    MUSCLE,
    PAM_VALVE,
    make_params,
)
from dropfoot.model.statics import check_pam_size
from dropfoot.sim.evaluation import evaluate
from dropfoot.studies.paper import median_abs_log_ratio, paper_grid, paper_results, spearman
from dropfoot.studies.plateau import PLATEAU_TOLERANCE, PLATEAU_WINDOW, fitted_change
from dropfoot.studies.tuning import PER_SAMPLE_GAINS
from dropfoot.system.parameter_files import load_parameter_set
from dropfoot.system.scenario import Scenario

__all__ = ["FreeParameter", "FREE", "free_for", "Reading", "READINGS", "Settings", "Target",
           "TARGET_SETS", "paper_targets", "Problem", "observe", "safe_observe", "loss_from",
           "loss_of", "screen", "fit",
           "FitResult", "Calibration", "calibrate", "synthetic_targets", "write_calibration",
           "PENALTY_RESIDUAL", "goals"]

PENALTY_RESIDUAL = 100.0
"""Normalised residual of a target ours cannot compute (a failing or non-finite evaluation),
and the cap of every normalised residual: the loss stays finite, and one wild candidate cannot
dominate a generation's comparison more than a hundred scale units do."""

PAPER_CYCLES = int(paper_results()["fatigue_plateaus"]["cycles"])
"""The horizon of Figs. 8 and 9 (60 gait cycles)."""


# --------------------------------------------------------------------------------------------
# Free parameters and their justified ranges
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FreeParameter:
    """One fitted coordinate: ``component.name`` within ``[lower, upper]``, and why.

    ``name`` is a parameter of the component's table, or :data:`PASSIVE_SCALE` (a factor on both
    exponential terms of the passive moment, applied as a shift of ``passive_a1`` and
    ``passive_a2`` by its logarithm). ``log`` searches the logarithm (a positive quantity known
    to a factor). ``exhaust_law`` restricts the coordinate to one reading of eq. (8): its
    coefficients are ignored under the other.
    """

    component: str
    name: str
    lower: float
    upper: float
    why: str
    log: bool = False
    exhaust_law: float | None = None

    @property
    def qualified(self) -> str:
        """``component.name``."""
        return f"{self.component}.{self.name}"

    def search_bounds(self) -> tuple[float, float]:
        """The bounds in search coordinates (logarithms when :attr:`log`)."""
        if self.log:
            return math.log(self.lower), math.log(self.upper)
        return self.lower, self.upper

    def to_search(self, value: float) -> float:
        """``value`` (clipped into the bounds) in search coordinates."""
        value = min(max(value, self.lower), self.upper)
        return math.log(value) if self.log else value

    def from_search(self, u: float) -> float:
        """The value of search coordinate ``u`` (clipped into the bounds against round-off)."""
        value = math.exp(u) if self.log else u
        return min(max(value, self.lower), self.upper)


PASSIVE_SCALE = "passive_scale"
"""The derived coordinate scaling both exponential terms of the passive ankle moment."""

_SQRT_MATCH = math.sqrt(EXHAUST_MATCH_PA)
"""The linear exhaust coefficients are the square-root ones over sqrt(300 kPa): the same flow at
half the supply (parameters.EXHAUST_MATCH_PA), so both readings search the same flows."""

_FILL = ("fully open, the valve fills the 9 mm x 30 cm PAM from 0 to 90 % of 600 kPa in "
         "0.2-0.4 s (a slow PAM, paper §1; the plant's plausibility range, "
         "tests/model/test_plausible_plant.py; the fill time scales as 1/(m1 + m2))")

FREE: tuple[FreeParameter, ...] = (
    FreeParameter("muscle", "tau_fat", 1.0, 60.0,
                  "a plateau near 0.5 within 60 cycles of swing-only FES needs lambda/tau_fat "
                  "~0.2-0.5 1/s (issue 11), i.e. tau_fat of a few s; up to twice the Riener & "
                  "Fuhr 30 s; Table 7's 35-87 % probe drop after 60 cycles supports fast "
                  "fatigue", log=True),
    FreeParameter("muscle", "tau_rec", 15.0, 110.0,
                  "recovery over stance must balance swing fatigue at a plateau reached within "
                  "60 cycles (66 s): 15-110 s (issue 11), around Riener & Fuhr's 50 s"),
    FreeParameter("muscle", "f_min", 0.0, 0.45,
                  "a fatigue plateau of 0.51 needs 1 - f_min > 0.51; Riener & Fuhr's 0.2 is "
                  "inside"),
    FreeParameter("muscle", "lambda_f", 0.2, 1.0,
                  "the Riener-Fuhr frequency factor 1 - 0.6 + 0.6 (f/100)^2 lies in 0.4-1 for "
                  "any f; down to 0.2 for a muscle less sensitive to frequency"),
    FreeParameter("muscle", "u_threshold", 40.0, 80.0,
                  "TA recruitment threshold 40-80 us (PARAMETERS.md)"),
    FreeParameter("muscle", "u_saturation", 200.0, 300.0,
                  "TA recruitment saturation 200-300 us (PARAMETERS.md), within the "
                  "stimulator's 0-300 us"),
    FreeParameter("muscle", "omega_n", 9.7, 17.6,
                  "double real poles at 1.55-2.8 Hz (Baratta & Solomonow 1990), 16.8 rad/s "
                  "(Mugge et al. 2010)"),
    FreeParameter("muscle", "force_max", 270.0, 405.0,
                  "with the 3.7 cm moment arm: 10-15 N.m, the maximal dorsiflexion torque of "
                  "surface FES (PARAMETERS.md; the plant's plausibility range)"),
    FreeParameter("ankle", PASSIVE_SCALE, 0.5, 2.0,
                  "the passive moment of Riener & Edrich 1999 is a population fit [recalled]; "
                  "a drop-foot ankle may be up to twice as stiff or half as stiff", log=True),
    FreeParameter("ankle", "knee_flexion", 40.0 * DEG, 65.0 * DEG,
                  "the knee flexion the passive moment sees in swing: about 40 deg at toe-off "
                  "to 60 deg at mid-swing (Perry & Burnfield; docs/equations.md §8, 'Knee "
                  "angle')"),
    FreeParameter("ankle", "passive_c", 0.0, 3.6,
                  "the offset sets the relaxed angle (-19 deg at 1.79 N.m); 0-3.6 N.m moves it "
                  "by about +-10 deg, the spread of resting drop-foot angles"),
    FreeParameter("pam_valve", "m1", 3.9e-7, 7.75e-7, f"inflow, linear in duty: {_FILL}",
                  log=True),
    FreeParameter("pam_valve", "m2", 1.9e-7, 3.9e-7, f"inflow, quadratic in duty: half of m1's "
                  f"range ({_FILL})", log=True),
    FreeParameter("pam_valve", "m3", 3.9e-7, 7.75e-7, "exhaust (square-root law), linear in "
                  "duty: m1's range, so that the exhaust stays within about a factor 2 of the "
                  "fill (the plant's plausibility range)", log=True, exhaust_law=1.0),
    FreeParameter("pam_valve", "m4", 1.9e-7, 3.9e-7, "exhaust (square-root law), quadratic in "
                  "duty: half of m3's range", log=True, exhaust_law=1.0),
    FreeParameter("pam_valve", "m3_linear", 3.9e-7 / _SQRT_MATCH, 7.75e-7 / _SQRT_MATCH,
                  "exhaust (linear law): m3's range over sqrt(300 kPa), the same flows at half "
                  "the supply", log=True, exhaust_law=0.0),
    FreeParameter("pam_valve", "m4_linear", 1.9e-7 / _SQRT_MATCH, 3.9e-7 / _SQRT_MATCH,
                  "exhaust (linear law): m4's range over sqrt(300 kPa)", log=True,
                  exhaust_law=0.0),
    FreeParameter("pam_valve", "alpha0", 20.0 * DEG, 35.0 * DEG,
                  "braid angle of McKibben muscles, typically 20-30 deg (Tondu & Lopez 2000), "
                  "up to 35 deg: the 25 % contraction real McKibben muscles reach needs 33 deg "
                  "with k_shape 1.25 (the physiological set's alpha0)"),
    FreeParameter("pam_valve", "k_shape", 1.25, 1.5,
                  "non-cylindrical shape factor 1.25-1.5 (Tondu & Lopez 2000)"),
    FreeParameter("pam_valve", "theta0", -40.0 * DEG, -10.0 * DEG,
                  "the 30 cm PAM (r0 and l0 fixed by §4.1) is strapped taut near or below the "
                  "bottom of the swing range (toe-off at about -14 to -20 deg), so that the "
                  "braid does not stop plantarflexion: -40 to -10 deg"),
    FreeParameter("pam_valve", "l_f", 0.05, 0.12,
                  "foot anchor on the dorsum of an adult foot, 5-12 cm from the ankle axis"),
    FreeParameter("gait", "contact_stiffness", 50.0, 1000.0,
                  "stance hold of the ground: from about the passive ankle stiffness to 25x "
                  "it; the contact law is ours, not the paper's", log=True),
    FreeParameter("gait", "contact_damping", 0.5, 10.0,
                  "damping ratio of about 0.1-2 with the foot inertia and contact stiffness",
                  log=True),
)
"""Every parameter the calibration may fit, with its bounds and why. The controller gains and
valve times are the paper's (inputs of the targets), ``r0`` and ``l0`` are §4.1's."""


def free_for(exhaust_law: float, free: Sequence[FreeParameter] = FREE
             ) -> tuple[FreeParameter, ...]:
    """The coordinates of ``free`` that act under ``exhaust_law`` (the other law's exhaust
    coefficients are ignored by the model, so fitting them would only add flat directions)."""
    return tuple(f for f in free if f.exhaust_law is None or f.exhaust_law == exhaust_law)


# --------------------------------------------------------------------------------------------
# Readings of the paper (screened, not fitted)
# --------------------------------------------------------------------------------------------
_HYBRID_DEFAULTS = {p.name: p.default for p in CONTROLLERS["hybrid"]}


@dataclass(frozen=True)
class Reading:
    """One combination of the paper's readings (docs/equations.md §8)."""

    pid_form: float = _HYBRID_DEFAULTS["pid_form"]
    valve_origin: float = _HYBRID_DEFAULTS["valve_origin"]
    exhaust_law: float = 1.0
    J_horizon: str = "mean"

    def controller_defaults(self) -> bool:
        """Whether the controller readings are the tables' defaults. Only such a reading can
        be fitted: a parameter set carries plant values (``exhaust_law`` among them), not the
        controllers' readings, which are global choices argued in docs/equations.md §8, so a
        set fitted under other ones would not reproduce its fit. The others are screened, as
        evidence for those defaults."""
        return (self.pid_form, self.valve_origin) == (_HYBRID_DEFAULTS["pid_form"],
                                                      _HYBRID_DEFAULTS["valve_origin"])

    def label(self) -> str:
        """``pid_form=1 valve_origin=0 exhaust_law=1 J_horizon=first``."""
        return (f"pid_form={self.pid_form:g} valve_origin={self.valve_origin:g} "
                f"exhaust_law={self.exhaust_law:g} J_horizon={self.J_horizon}")

    def controller_values(self, controller: str, gains: Mapping[str, float]) -> dict[str, float]:
        """The paper's ``gains`` for ``controller`` under this reading: per-sample names
        (``ki_sample``, ``kd_sample``) under ``pid_form`` 1, and the readings the controller has.
        """
        names = {p.name for p in CONTROLLERS[controller]}
        rename = PER_SAMPLE_GAINS if self.pid_form == 1.0 else {}
        values = {rename.get(k, k): float(v) for k, v in gains.items()}
        for option in ("pid_form", "valve_origin"):
            if option in names:
                values[option] = float(getattr(self, option))
        return values


SCREENED_HORIZONS = ("mean", "first")
"""The J horizons screened: the mean per cycle and the first cycle from a rested muscle. A sum
over the few cycles of a J evaluation is no reading of the paper (its value is set by how many
cycles we chose to run), so it is left out."""

READINGS: tuple[Reading, ...] = tuple(
    Reading(pid, origin, law, horizon) for pid, origin, law, horizon in
    itertools.product((0.0, 1.0), (0.0, 1.0), (1.0, 0.0), SCREENED_HORIZONS))
"""Every combination: 2 PID forms x 2 valve origins x 2 exhaust laws x 2 horizons."""


@dataclass(frozen=True)
class Settings:
    """How ours is computed.

    Parameters
    ----------
    j_cycles
        Gait cycles of each J evaluation (Table 3, every cell of Tables 4 and 5), as ``dropfoot
        sweep`` scores its grids; 1 under ``J_horizon`` ``first`` (later cycles do not change
        the first).
    long_cycles
        Gait cycles of the Fig. 8/9 runs (the paper's 60).
    engine
        The engine of every evaluation.
    """

    j_cycles: int = 3
    long_cycles: int = PAPER_CYCLES
    engine: str = "compiled"

    def cycles_for(self, horizon: str) -> int:
        """Cycles of a J evaluation under ``horizon``."""
        return 1 if horizon == "first" else self.j_cycles


# --------------------------------------------------------------------------------------------
# Targets
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """One published number and how ours is compared with it.

    Parameters
    ----------
    name
        The observation it compares (a key of :func:`observe`), e.g. ``table4.kp10.kd500``.
    what, where, how
        What it is, where in the paper, how ours is computed.
    paper
        The paper's value.
    kind
        The residual: ``log`` ``log(ours / paper)``; ``diff`` ``ours - paper``; ``at_most``
        ``max(0, ours - paper)``; ``within`` ``max(0, |ours| - paper)``.
    scale
        The residual's unit: residual / scale is squared in the loss.
    weight
        Its weight in the loss.
    unit
        The unit of ``paper`` and ours, for the report.
    """

    name: str
    what: str
    where: str
    paper: float
    how: str
    kind: str = "diff"
    scale: float = 1.0
    weight: float = 1.0
    unit: str = ""

    def residual(self, ours: float) -> float:
        """The raw residual (see ``kind``); NaN when ours is undefined."""
        if ours is None or not math.isfinite(ours):
            return math.nan
        if self.kind == "log":
            return math.log(ours / self.paper) if ours > 0 else math.nan
        if self.kind == "at_most":
            return max(0.0, ours - self.paper)
        if self.kind == "within":
            return max(0.0, abs(ours) - self.paper)
        return ours - self.paper

    def normalised(self, ours: float) -> float:
        """``residual / scale``, capped at :data:`PENALTY_RESIDUAL`; the cap when undefined."""
        r = self.residual(ours)
        if not math.isfinite(r):
            return PENALTY_RESIDUAL
        return float(np.clip(r / self.scale, -PENALTY_RESIDUAL, PENALTY_RESIDUAL))

    @property
    def group(self) -> str:
        """The simulations it needs: ``sizing``, ``table3``, ``table4``, ``table5``, ``long``."""
        head = self.name.split(".")[0]
        return "long" if head in ("fig8", "fig9") else head


def _cell_name(table: int, grid, row: float, column: float) -> str:
    return f"table{table}.{grid.rows}{row:g}.{grid.columns}{column:g}"


def _grid_targets(table: int, weight: float) -> list[Target]:
    """One log-ratio target per numeric cell of Table 4 or 5, the group weighing ``weight``."""
    grid = paper_grid(table)
    cells = grid.cells()
    return [Target(_cell_name(table, grid, r, c), f"{grid.controller}-only J at "
                   f"{grid.rows} {r:g}, {grid.columns} {c:g}",
                   paper_results()[f"table{table}"]["where"], J,
                   f"J of eq. (20) under the reading's J_horizon, {grid.controller} controller "
                   f"at the cell's values" + "".join(f", {k} {v:g}" for k, v in
                                                     grid.fixed.items()),
                   kind="log", scale=0.3, weight=weight / len(cells))
            for r, c, J in cells]


def _table5_relative_targets(weight: float) -> list[Target]:
    """Table 5's inflations relative to its own no-inflation J, in log ratio.

    Table 5's absolute numbers are out of any plant's reach: its no-inflation J of 1815 is the
    tracking term alone (no FES, no pressure), which over the 0.44 s swing needs an RMS error of
    about 64 deg, beyond the ankle's whole range; ours is 100-111. What a plant can show is how
    much each inflation changes J against no inflation, so that is what is fitted; the absolute
    cells are reported (weight 0).
    """
    grid = paper_grid(5)
    _, _, unassisted = grid.diagonal_cell()
    cells = [(r, c, J) for r, c, J in grid.cells() if r != c]
    return [Target("table5rel" + _cell_name(5, grid, r, c)[len("table5"):],
                   f"pam-only J at t_pc {r:g}, t_pr {c:g} over no inflation",
                   paper_results()["table5"]["where"], J / unassisted,
                   "J of the cell over J with no inflation (t_pc = t_pr), same reading",
                   kind="log", scale=0.3, weight=weight / len(cells))
            for r, c, J in cells]


def paper_targets() -> tuple[Target, ...]:
    """Every number of the paper the calibration fits to (Table 7 excepted: see the module
    doc), from :func:`~dropfoot.studies.paper.paper_results`.

    Weights: each of Tables 4 and 5 weighs 4 in all (its cells share it; Table 5's as ratios to
    its no-inflation J, :func:`_table5_relative_targets`), the other targets 1 or 2; residual
    scales are the issue's tolerances (0.3 in log J, 0.03 in fatigue, points of accuracy,
    degrees of angle).
    """
    data = paper_results()
    s, t3, fat, acc = data["sizing"], data["table3"], data["fatigue_plateaus"], \
        data["accuracy_trend"]
    n = fat["cycles"]
    flat = (f"change of fatigue over the last {PLATEAU_WINDOW} of {n} cycles relative to the "
            f"final value (studies.plateau)")
    return (
        Target("sizing.theta_0kPa", "static ankle angle unassisted (p = 0)", s["where"],
               s["theta_deg_at_0_kPa"], "statics.check_pam_size: theta_eq(0)", scale=1.0,
               unit="deg"),
        Target("sizing.theta_600kPa", "static ankle angle at 600 kPa", s["where"],
               s["theta_deg_at_600_kPa"], "statics.check_pam_size: theta_eq(600 kPa)",
               scale=1.0, unit="deg"),
        Target("table3.J", "hybrid J with Table 3's values", t3["where"], t3["J_hybrid"],
               "J of eq. (20) under the reading's J_horizon, hybrid with Table 3's gains",
               kind="log", scale=0.3, weight=2.0),
        Target("table3.accuracy", "hybrid tracking accuracy with Table 3's values",
               t3["where"], t3["accuracy_hybrid_percent"],
               "mean of eq. (23) over the cycles of the J evaluation", scale=2.0, weight=2.0,
               unit="%"),
        *_grid_targets(4, 4.0),
        *_grid_targets(5, 0.0),  # reported; fitted relative to no inflation (next)
        *_table5_relative_targets(4.0),
        Target("fig9.fes", f"FES-only fatigue after {n} cycles", fat["where"], fat["fes"],
               f"1 - fitness at the end of cycle {n}, fes with Table 3's gains", scale=0.03,
               weight=2.0),
        Target("fig9.hybrid", f"hybrid fatigue after {n} cycles", fat["where"], fat["hybrid"],
               f"1 - fitness at the end of cycle {n}, hybrid with Table 3's values",
               scale=0.03, weight=2.0),
        Target("fig9.fes_flat", "FES-only fatigue has flattened", fat["where"],
               PLATEAU_TOLERANCE, flat, kind="at_most", scale=PLATEAU_TOLERANCE),
        Target("fig9.hybrid_flat", "hybrid fatigue has flattened", fat["where"],
               PLATEAU_TOLERANCE, flat, kind="at_most", scale=PLATEAU_TOLERANCE),
        Target("fig8.fes_change", f"FES-only accuracy falls by at least "
               f"{acc['fes_fall_points_at_least']:g} points", acc["where"],
               -acc["fes_fall_points_at_least"],
               f"change of eq. (23) along a least-squares line over {n} cycles "
               f"(studies.plateau.fitted_change)", kind="at_most", scale=1.0, unit="points"),
        Target("fig8.hybrid_change", f"hybrid accuracy changes by at most "
               f"{acc['hybrid_change_points_within']:g} point", acc["where"],
               acc["hybrid_change_points_within"],
               f"change of eq. (23) along a least-squares line over {n} cycles",
               kind="within", scale=1.0, unit="points"),
    )


TARGET_SETS: dict[str, Callable[[], tuple[Target, ...]]] = {"paper": paper_targets}
"""The target sets ``dropfoot calibrate --targets`` takes, by name."""


# --------------------------------------------------------------------------------------------
# The problem: from a search point to observations and a loss
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """Everything one loss needs (picklable, so a worker process can evaluate it)."""

    targets: tuple[Target, ...]
    free: tuple[FreeParameter, ...]
    reading: Reading = Reading()
    settings: Settings = Settings()
    base: ParameterSet | str = "physiological"

    def __post_init__(self) -> None:
        object.__setattr__(self, "base", load_parameter_set(self.base))

    @property
    def base_set(self) -> ParameterSet:
        """The resolved base set."""
        assert isinstance(self.base, ParameterSet)
        return self.base

    def base_value(self, p: FreeParameter) -> float:
        """The value of ``p`` in the base set (the table default where the set has none)."""
        if p.name == PASSIVE_SCALE:
            return 1.0
        tables = {"muscle": MUSCLE, "pam_valve": PAM_VALVE, "ankle": ANKLE}
        if p.component in tables:
            values = make_params(tables[p.component], self.base_set.values(p.component))
        else:
            values = Scenario("none", cycles=1, params=self.base_set).gait
        return float(getattr(values, p.name))

    def start(self) -> np.ndarray:
        """The base set's point in search coordinates (clipped into the bounds)."""
        return np.array([p.to_search(self.base_value(p)) for p in self.free])

    def bounds(self) -> list[tuple[float, float]]:
        """The search bounds, one per free coordinate."""
        return [p.search_bounds() for p in self.free]

    def values(self, u: Sequence[float]) -> dict[str, float]:
        """``{component.name: value}`` of the search point ``u``."""
        return {p.qualified: p.from_search(float(x)) for p, x in zip(self.free, u)}

    def plant_overrides(self, u: Sequence[float]) -> dict[str, dict[str, float]]:
        """The parameter overrides of ``u`` (and of the reading's ``exhaust_law``), with the
        passive scale applied to ``passive_a1`` and ``passive_a2`` of the base set."""
        found: dict[str, dict[str, float]] = {"pam_valve": {
            "exhaust_law": self.reading.exhaust_law}}
        for p, x in zip(self.free, u):
            value = p.from_search(float(x))
            if p.name == PASSIVE_SCALE:
                ankle = make_params(ANKLE, self.base_set.values("ankle"))
                found.setdefault("ankle", {}).update(
                    passive_a1=ankle.passive_a1 + math.log(value),
                    passive_a2=ankle.passive_a2 + math.log(value))
            else:
                found.setdefault(p.component, {})[p.name] = value
        return found


def _scenario(problem: Problem, plant: Mapping[str, Mapping[str, float]], controller: str,
              gains: Mapping[str, float], cycles: int) -> Scenario:
    values = problem.reading.controller_values(controller, gains)
    return Scenario(controller, {**{c: dict(v) for c, v in plant.items()},
                                 "controller": values}, cycles, problem.base_set)


def _J(problem: Problem, plant, controller: str, gains: Mapping[str, float]) -> dict[str, float]:
    horizon = problem.reading.J_horizon
    cycles = problem.settings.cycles_for(horizon)
    e = evaluate(_scenario(problem, plant, controller, gains, cycles),
                 engine=problem.settings.engine, J_horizon=horizon)  # type: ignore[arg-type]
    return {"J": e.J, "accuracy": e.accuracy_mean}


def _sizing(plant) -> dict[str, float]:
    try:
        check = check_pam_size(None, plant.get("pam_valve"), plant.get("ankle"))
    except ValueError:  # no static equilibrium in range: only these targets are undefined
        return {"sizing.theta_0kPa": math.nan, "sizing.theta_600kPa": math.nan}
    return {"sizing.theta_0kPa": math.degrees(check.theta_unassisted),
            "sizing.theta_600kPa": math.degrees(check.theta_full)}


def _grid_cells(problem: Problem, plant, table: int, wanted: set[str]) -> dict[str, float]:
    grid = paper_grid(table)
    found = {}
    for r, c, _ in grid.cells():
        name = _cell_name(table, grid, r, c)
        if name in wanted:
            gains = {**grid.fixed, grid.rows: r, grid.columns: c}
            found[name] = _J(problem, plant, grid.controller, gains)["J"]
    return found


def _table5_cells(problem: Problem, plant, wanted: set[str]) -> dict[str, float]:
    """Table 5's cells and, for the ``table5rel`` targets, each over the no-inflation J."""
    grid = paper_grid(5)
    r0, c0, _ = grid.diagonal_cell()
    relative = {n for n in wanted if n.startswith("table5rel")}
    absolute = {n.replace("table5rel", "table5", 1) for n in relative}
    found = _grid_cells(problem, plant, 5, wanted | absolute | {_cell_name(5, grid, r0, c0)})
    unassisted = found[_cell_name(5, grid, r0, c0)]
    for name in relative:
        found[name] = found[name.replace("table5rel", "table5", 1)] / unassisted
    return found


def _long_runs(problem: Problem, plant, wanted: set[str]) -> dict[str, float]:
    gains = paper_results()["table3"]["gains"]
    found = {}
    for controller in ("fes", "hybrid"):
        if not any(w.startswith(("fig8.", "fig9.")) and controller in w for w in wanted):
            continue
        cycles = evaluate(_scenario(problem, plant, controller, gains[controller],
                                    problem.settings.long_cycles),
                          engine=problem.settings.engine).cycles  # type: ignore[arg-type]
        fatigue = cycles["fatigue"].to_numpy(float)
        final = float(fatigue[-1])
        window = fatigue[-(PLATEAU_WINDOW + 1):]
        found[f"fig9.{controller}"] = final
        found[f"fig9.{controller}_flat"] = float(np.ptp(window) / final) if final > 0 else 0.0
        found[f"fig8.{controller}_change"] = fitted_change(cycles["accuracy"])
    return found


def observe(problem: Problem, u: Sequence[float]) -> dict[str, float]:
    """Ours for every target of ``problem`` at search point ``u`` (NaN where undefined).

    Raises
    ------
    Exception
        Whatever the model raises for an unusable point (see :func:`loss_of`, which does not).
    """
    plant = problem.plant_overrides(u)
    wanted = {t.name for t in problem.targets}
    groups = {t.group for t in problem.targets}
    found: dict[str, float] = {}
    if "sizing" in groups:
        found.update(_sizing(plant))
    if "table3" in groups:
        hybrid = _J(problem, plant, "hybrid", paper_results()["table3"]["gains"]["hybrid"])
        found.update({"table3.J": hybrid["J"], "table3.accuracy": hybrid["accuracy"]})
    if "table4" in groups:
        found.update(_grid_cells(problem, plant, 4, wanted))
    if groups & {"table5", "table5rel"}:
        found.update(_table5_cells(problem, plant, wanted))
    if "long" in groups:
        found.update(_long_runs(problem, plant, wanted))
    return {name: float(found.get(name, math.nan)) for name in wanted}


def safe_observe(problem: Problem, u: Sequence[float]) -> dict[str, float]:
    """:func:`observe`, with every target NaN when the model refuses or fails at ``u``."""
    try:
        return observe(problem, u)
    except Exception:  # noqa: BLE001 - any failure of one candidate is its penalty, not the fit's
        return {t.name: math.nan for t in problem.targets}


def loss_from(targets: Sequence[Target], ours: Mapping[str, float]) -> float:
    """Weighted sum of squared normalised residuals (finite: see :data:`PENALTY_RESIDUAL`)."""
    return float(sum(t.weight * t.normalised(ours.get(t.name, math.nan)) ** 2 for t in targets))


def loss_of(problem: Problem, u: Sequence[float]) -> float:
    """The loss at ``u``; a failing or non-finite evaluation scores the penalty, never raises."""
    return loss_from(problem.targets, safe_observe(problem, u))


def _loss_task(item: tuple[Problem, np.ndarray]) -> float:
    """Executor entry point (top level, picklable): the loss of one point."""
    problem, u = item
    return loss_of(problem, u)


def _map_losses(executor, problems_and_points: list, description: str,
                progress: Callable[[int], None] | None = None) -> list[float]:
    """The losses of ``(problem, point)`` items, in order, on ``executor`` (None: here)."""
    if executor is None:
        return [_loss_task(item) for item in problems_and_points]
    report = None if progress is None else (lambda done, total: progress(done))
    return executor.map(_loss_task, problems_and_points, progress=report,
                        description=description)


# --------------------------------------------------------------------------------------------
# Screening and fit
# --------------------------------------------------------------------------------------------
def screen(targets: Sequence[Target], settings: Settings, base: ParameterSet | str,
           readings: Sequence[Reading] = READINGS, executor=None,
           free: Sequence[FreeParameter] = FREE,
           progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """The loss at the start point under each reading, best first.

    Returns
    -------
    list of dict
        ``{"reading": Reading, "loss": float}``, sorted by loss.
    """
    problems = [Problem(tuple(targets), free_for(r.exhaust_law, free), r, settings, base)
                for r in readings]
    losses = _map_losses(executor, [(p, p.start()) for p in problems], "calibration screening",
                         progress)
    rows = [{"reading": r, "loss": loss} for r, loss in zip(readings, losses)]
    return sorted(rows, key=lambda row: row["loss"])


@dataclass
class FitResult:
    """The outcome of :func:`fit` for one reading."""

    problem: Problem
    u: np.ndarray
    loss: float
    start_loss: float
    evaluations: int
    generations: int
    stopped_by_budget: bool
    history: list[dict[str, float]] = field(default_factory=list)
    """Per generation: ``generation``, ``evaluations``, ``elapsed_s``, ``best_loss``."""


def _initial_population(problem: Problem, popsize: int, seed: int) -> np.ndarray:
    """A seeded Latin hypercube over the bounds whose first member is the start point."""
    from scipy.stats import qmc

    bounds = np.array(problem.bounds())
    size = max(popsize * len(bounds), 5)  # scipy needs at least 5 members
    unit = qmc.LatinHypercube(d=len(bounds), seed=seed).random(size)
    population = bounds[:, 0] + unit * (bounds[:, 1] - bounds[:, 0])
    population[0] = problem.start()
    return population


class _Budget:
    """The losses of the fit, batch by batch, stopping at a deadline: after it every candidate
    scores the penalty at once, so differential evolution keeps its population and the
    callback ends the search at the generation's end."""

    def __init__(self, problem: Problem, executor, deadline: float, chunk: int,
                 clock: Callable[[], float], progress: Callable[[int], None] | None):
        self.problem, self.executor, self.deadline = problem, executor, deadline
        self.chunk, self.clock, self.progress = chunk, clock, progress
        self.best_u, self.best_loss = problem.start(), math.inf
        self.evaluations, self.expired = 0, False

    def __call__(self, func, points) -> list[float]:  # differential_evolution's `workers`
        points = [np.asarray(u, float) for u in points]
        losses: list[float] = []
        for i in range(0, len(points), self.chunk):
            chunk = points[i:i + self.chunk]
            if self.clock() >= self.deadline:
                self.expired = True
                losses += [math.inf] * len(chunk)  # DE rejects these trials
                continue
            found = _map_losses(self.executor, [(self.problem, u) for u in chunk],
                                "calibration")
            for u, loss in zip(chunk, found):
                if loss < self.best_loss:
                    self.best_u, self.best_loss = u.copy(), loss
            losses += found
            self.evaluations += len(chunk)
            if self.progress is not None:
                self.progress(self.evaluations)
        return losses


def fit(problem: Problem, *, executor=None, seed: int = 1, maxiter: int = 30,
        popsize: int = 4, budget: float | None = None, workers: int = 1,
        progress: Callable[[int], None] | None = None,
        clock: Callable[[], float] = time.monotonic) -> FitResult:
    """Minimise :func:`loss_of` over ``problem``'s free coordinates by differential evolution.

    Parameters
    ----------
    problem
        Targets, free coordinates, reading, settings and base set.
    executor
        Where the candidates are evaluated (:mod:`dropfoot.studies.executor`); ``None`` in this
        process.
    seed, maxiter, popsize
        Differential-evolution settings (population ``popsize`` x coordinates, the start point
        its first member; no polish).
    budget
        Seconds after which the search stops cleanly, keeping the best point so far; ``None``
        for no limit.
    workers
        The executor's parallelism: candidates are sent in batches of a few per worker, so a
        budget stops within one batch.
    progress
        Called with the number of evaluations done.
    clock
        Seconds, monotonic (for tests).
    """
    from scipy.optimize import differential_evolution

    started = clock()
    deadline = math.inf if budget is None else started + budget
    start_loss = loss_of(problem, problem.start())
    losses = _Budget(problem, executor, deadline, max(1, 2 * workers), clock, progress)
    losses.best_loss = start_loss
    history: list[dict[str, float]] = []

    def callback(intermediate_result) -> bool:
        history.append({"generation": len(history) + 1, "evaluations": losses.evaluations,
                        "elapsed_s": clock() - started, "best_loss": losses.best_loss})
        return losses.expired or clock() >= deadline

    if clock() < deadline:
        differential_evolution(
            lambda u: loss_of(problem, u), problem.bounds(), popsize=popsize, maxiter=maxiter,
            seed=seed, polish=False, init=_initial_population(problem, popsize, seed),
            workers=losses, updating="deferred", tol=0.0, callback=callback)
    return FitResult(problem, losses.best_u, losses.best_loss, start_loss,
                     losses.evaluations + 1, len(history),
                     losses.expired or clock() >= deadline, history)


# --------------------------------------------------------------------------------------------
# The whole calibration and its result
# --------------------------------------------------------------------------------------------
@dataclass
class Calibration:
    """A calibration: the screening, the fit, ours before and after, and its settings."""

    target_set: str
    screening: list[dict[str, Any]]
    result: FitResult
    before: dict[str, float]
    after: dict[str, float]
    na_cells: list[dict[str, Any]]
    settings: dict[str, Any]
    wall_time_s: float
    fits: list[FitResult] = field(default_factory=list)

    @property
    def problem(self) -> Problem:
        """The problem of the chosen reading."""
        return self.result.problem

    def fitted_values(self) -> dict[str, float]:
        """``{component.name: value}`` of the fitted coordinates."""
        return self.problem.values(self.result.u)

    def provenance(self) -> str:
        """What every fitted value of the set says of where it came from."""
        r = self.result
        return (f"fitted to {self.target_set} targets by dropfoot calibrate (seed "
                f"{self.settings['seed']}, loss {r.loss:.6g}; reading "
                f"{self.problem.reading.label()})")

    def parameter_set(self, name: str = "paper-fit") -> ParameterSet:
        """The base set with the fitted values (and the chosen ``exhaust_law``), each with
        :meth:`provenance`; the controller readings, which a plant set cannot carry for every
        controller, in its description."""
        values: dict[str, dict[str, float]] = {}
        for component, named in self.problem.plant_overrides(self.result.u).items():
            values[component] = dict(named)
        reading = self.problem.reading
        description = (f"the fit of the model to the paper's published numbers ({self.target_set}"
                       f" targets, issue 11) by dropfoot calibrate, loss {self.result.loss:.6g}; "
                       f"fitted under the readings {reading.label()}: run controllers with "
                       f"controller.pid_form={reading.pid_form:g} and "
                       f"controller.valve_origin={reading.valve_origin:g}, and read J with "
                       f"J_horizon '{reading.J_horizon}' to reproduce it")
        base = self.problem.base_set.without_controller()
        return base.with_values(values, self.provenance(), name=name, description=description,
                                placeholder="")


def _na_cells(problem: Problem, u: np.ndarray) -> list[dict[str, Any]]:
    """Table 5's N/A cells: does our model define J there (it refuses t_pc > t_pr)?"""
    grid = paper_grid(5)
    plant = problem.plant_overrides(u)
    rows = []
    for i, r in enumerate(grid.row_values):
        for j, c in enumerate(grid.column_values):
            if not math.isnan(grid.J[i, j]):
                continue
            try:
                J = _J(problem, plant, grid.controller, {grid.rows: r, grid.columns: c})["J"]
                defined = math.isfinite(J)
            except ParameterError:
                J, defined = math.nan, False
            rows.append({"t_pc": r, "t_pr": c, "paper": "N/A", "ours_defined": defined,
                         "ours_J": J, "pattern_matches": not defined})
    return rows


def calibrate(target_set: str = "paper", *, base: ParameterSet | str = "physiological",
              settings: Settings = Settings(), executor=None, workers: int = 1, seed: int = 1,
              maxiter: int = 30, popsize: int = 4, budget: float | None = None,
              fit_best: int = 1, readings: Sequence[Reading] = READINGS,
              free: Sequence[FreeParameter] = FREE,
              targets: Sequence[Target] | None = None,
              stage: Callable[[str, int | None], Callable[[int], None] | None] | None = None,
              clock: Callable[[], float] = time.monotonic) -> Calibration:
    """Screen the readings, fit under the best ``fit_best`` of them, keep the best fit.

    Parameters
    ----------
    target_set
        A name of :data:`TARGET_SETS` (ignored for the targets when ``targets`` is given).
    base
        The parameter set the fit starts from and whose other values it keeps.
    budget
        Seconds for screening and fits together (each fit gets what is left, shared equally).
    stage
        ``stage(text, total)`` opens a progress stage and returns its callback (called with
        the evaluations done), or None.

    Raises
    ------
    ValueError
        An unknown target set, a negative budget or an empty set of readings.
    """
    if targets is None:
        if target_set not in TARGET_SETS:
            raise ValueError(f"unknown target set '{target_set}' (known: "
                             f"{', '.join(TARGET_SETS)})")
        targets = TARGET_SETS[target_set]()
    if budget is not None and not budget >= 0:
        raise ValueError(f"the budget must be a non-negative number of seconds, got {budget!r}")
    if not readings or fit_best < 1:
        raise ValueError("at least one reading must be screened and fitted")
    started = clock()
    base = load_parameter_set(base)
    note = stage or (lambda text, total: None)
    screened = note(f"screening {len(readings)} readings", len(readings))
    screening = screen(targets, settings, base, readings, executor, free, screened)
    fits = []
    chosen = [row for row in screening if row["reading"].controller_defaults()][:fit_best]
    if not chosen:
        raise ValueError("no screened reading has the tables' controller readings "
                         "(pid_form, valve_origin): nothing a parameter set can carry to fit")
    for k, row in enumerate(chosen):
        left = None if budget is None else max(0.0, budget - (clock() - started))
        share = None if left is None else left / (len(chosen) - k)
        problem = Problem(tuple(targets), free_for(row["reading"].exhaust_law, free),
                          row["reading"], settings, base)
        n = len(problem.free)
        callback = note(f"fitting {n} parameters under {row['reading'].label()}",
                        popsize * n * (maxiter + 1))
        fits.append(fit(problem, executor=executor, seed=seed, maxiter=maxiter,
                        popsize=popsize, budget=share, workers=workers, progress=callback,
                        clock=clock))
    best = min(fits, key=lambda f: f.loss)
    note("computing the report", None)
    before = safe_observe(best.problem, best.problem.start())
    after = safe_observe(best.problem, best.u)
    record = {"seed": seed, "maxiter": maxiter, "popsize": popsize, "budget_s": budget,
              "workers": workers, "fit_best": fit_best, "j_cycles": settings.j_cycles,
              "long_cycles": settings.long_cycles, "engine": settings.engine,
              "base": base.provenance()}
    return Calibration(target_set, screening, best, before, after, _na_cells(best.problem,
                       best.u), record, clock() - started, fits)


def synthetic_targets(problem: Problem, u: Sequence[float]) -> tuple[Target, ...]:
    """``problem``'s targets with the model's own values at ``u`` as the "paper's" (for the
    test that the calibration recovers a known point).

    Raises
    ------
    ValueError
        When the model does not define every target at ``u``.
    """
    ours = observe(problem, u)
    bad = [name for name, v in ours.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"the model does not define {', '.join(sorted(bad))} at this point")
    return tuple(replace(t, paper=ours[t.name]) for t in problem.targets)


# --------------------------------------------------------------------------------------------
# Goals and report
# --------------------------------------------------------------------------------------------
def _grid_stats(table: int, ours: Mapping[str, float]) -> dict[str, Any]:
    grid = paper_grid(table)
    cells = grid.cells()
    paper = np.array([J for _, _, J in cells])
    mine = np.array([ours.get(_cell_name(table, grid, r, c), math.nan) for r, c, _ in cells])
    arg = int(np.nanargmin(mine)) if np.isfinite(mine).any() else None
    paper_arg = int(np.argmin(paper))
    return {"spearman": spearman(mine, paper), "median_abs_log_ratio":
            median_abs_log_ratio(mine, paper),
            "argmin_paper": list(cells[paper_arg][:2]),
            "argmin_ours": None if arg is None else list(cells[arg][:2]),
            "argmin_matches": arg is not None and cells[arg][:2] == cells[paper_arg][:2]}


def goals(ours: Mapping[str, float]) -> list[dict[str, Any]]:
    """The issue's goals: whether ``ours`` meets each, with the value."""
    rows = []
    for table in (4, 5):
        s = _grid_stats(table, ours)
        rows += [
            {"goal": f"Table {table}: Spearman rho >= 0.8", "value": s["spearman"],
             "met": bool(s["spearman"] >= 0.8)},
            {"goal": f"Table {table}: argmin matches the paper's {s['argmin_paper']}",
             "value": s["argmin_ours"], "met": bool(s["argmin_matches"])},
            {"goal": f"Table {table}: median abs log(ours/paper) <= 0.3",
             "value": s["median_abs_log_ratio"], "met": bool(s["median_abs_log_ratio"] <= 0.3)}]
    data = paper_results()
    for controller in ("fes", "hybrid"):
        value = ours.get(f"fig9.{controller}", math.nan)
        paper = data["fatigue_plateaus"][controller]
        rows.append({"goal": f"Fig. 9: {controller} plateau {paper} +- 0.03", "value": value,
                     "met": bool(abs(value - paper) <= 0.03)})
    acc = ours.get("table3.accuracy", math.nan)
    rows.append({"goal": "Table 3: hybrid accuracy >= 90 %", "value": acc,
                 "met": bool(acc >= 90.0)})
    trend = data["accuracy_trend"]
    fes, hyb = ours.get("fig8.fes_change", math.nan), ours.get("fig8.hybrid_change", math.nan)
    rows.append({"goal": f"Fig. 8: FES accuracy falls >= {trend['fes_fall_points_at_least']:g} "
                         f"points", "value": fes,
                 "met": bool(fes <= -trend["fes_fall_points_at_least"])})
    rows.append({"goal": f"Fig. 8: hybrid accuracy within "
                         f"{trend['hybrid_change_points_within']:g} point", "value": hyb,
                 "met": bool(abs(hyb) <= trend["hybrid_change_points_within"])})
    return rows


def _target_rows(c: Calibration) -> list[dict[str, Any]]:
    return [{"name": t.name, "what": t.what, "where": t.where, "how": t.how, "unit": t.unit,
             "paper": t.paper, "kind": t.kind, "scale": t.scale, "weight": t.weight,
             "ours_before": c.before.get(t.name), "ours_after": c.after.get(t.name),
             "residual_before": t.residual(c.before.get(t.name, math.nan)),
             "residual_after": t.residual(c.after.get(t.name, math.nan)),
             "normalised_after": t.normalised(c.after.get(t.name, math.nan))}
            for t in c.problem.targets]


def report_record(c: Calibration) -> dict[str, Any]:
    """Everything ``calibration.json`` holds."""
    start = c.problem.values(c.problem.start())
    fitted = c.fitted_values()
    table7 = paper_results()["table7"]
    return {
        "target_set": c.target_set, "reading": asdict(c.problem.reading),
        "loss_start": c.result.start_loss, "loss": c.result.loss,
        "evaluations": c.result.evaluations, "generations": c.result.generations,
        "stopped_by_budget": c.result.stopped_by_budget, "wall_time_s": c.wall_time_s,
        "settings": c.settings,
        "targets": _target_rows(c),
        "goals_before": goals(c.before), "goals_after": goals(c.after),
        "table5_na_cells": c.na_cells,
        "table7": {"where": table7["where"], "paper": table7,
                   "fitted": False, "why": "the probe is an FMU co-simulation (seconds per "
                   "probe, four per session): too slow for the loss; run 'dropfoot experiment "
                   "--params paper-fit.ssv' to compare"},
        "parameters": [{"name": p.qualified, "lower": p.lower, "upper": p.upper, "log": p.log,
                        "why": p.why, "start": start[p.qualified],
                        "fitted": fitted[p.qualified]} for p in c.problem.free],
        "screening": [{**asdict(row["reading"]), "loss": row["loss"],
                       "fittable": row["reading"].controller_defaults()}
                      for row in c.screening],
        "fits": [{"reading": asdict(f.problem.reading), "loss": f.loss,
                  "evaluations": f.evaluations, "stopped_by_budget": f.stopped_by_budget}
                 for f in c.fits],
        "loss_history": c.result.history,
    }


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "NaN" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def report_markdown(record: Mapping[str, Any]) -> str:
    """``calibration.md``: the record of :func:`report_record`, readable."""
    lines = ["# Calibration to the paper", "",
             f"Target set `{record['target_set']}`; reading "
             f"`{Reading(**record['reading']).label()}`; loss {_fmt(record['loss_start'])} at "
             f"the start, {_fmt(record['loss'])} fitted ({record['evaluations']} evaluations, "
             f"{record['generations']} generations, "
             f"{'stopped by the budget' if record['stopped_by_budget'] else 'ran to maxiter'}, "
             f"{record['wall_time_s']:.0f} s).", "",
             "## Goals of issue 11", "", "| goal | before | after | met after |",
             "|---|---|---|---|"]
    for b, a in zip(record["goals_before"], record["goals_after"]):
        lines.append(f"| {a['goal']} | {_fmt(b['value'])} | {_fmt(a['value'])} | "
                     f"{_fmt(a['met'])} |")
    lines += ["", "## Targets", "",
              "| target | paper | ours before | ours after | residual before | residual after "
              "| kind / scale | where |", "|---|---|---|---|---|---|---|---|"]
    for t in record["targets"]:
        lines.append(f"| `{t['name']}` {t['what']} | {_fmt(t['paper'])} {t['unit']} | "
                     f"{_fmt(t['ours_before'])} | {_fmt(t['ours_after'])} | "
                     f"{_fmt(t['residual_before'])} | {_fmt(t['residual_after'])} | "
                     f"{t['kind']} / {t['scale']:g} | {t['where']} |")
    best = min(record["targets"], key=lambda t: abs(t["normalised_after"]))
    worst = max(record["targets"], key=lambda t: abs(t["normalised_after"]))
    lines += ["", f"Best normalised residual: `{best['name']}` ({_fmt(best['normalised_after'])});"
              f" worst: `{worst['name']}` ({_fmt(worst['normalised_after'])}).", "",
              "Table 5's N/A cells (t_pc > t_pr): ours is "
              + ("undefined at all of them, as the paper's" if all(
                  r["pattern_matches"] for r in record["table5_na_cells"])
                 else "defined at some of them, unlike the paper's") + ".", "",
              f"Table 7 ({record['table7']['where']}): not fitted; {record['table7']['why']}.",
              "", "## Fitted parameters", "", "| parameter | bounds | start | fitted | why |",
              "|---|---|---|---|---|"]
    for p in record["parameters"]:
        lines.append(f"| `{p['name']}` | {p['lower']:.4g} .. {p['upper']:.4g}"
                     f"{' (log)' if p['log'] else ''} | {p['start']:.4g} | {p['fitted']:.4g} | "
                     f"{p['why']} |")
    lines += ["", "## Screening of the readings (loss at the start point)", "",
              "Only readings with the tables' controller readings (`pid_form`, `valve_origin`: "
              "global choices argued in docs/equations.md §8) are fitted, because a parameter "
              "set carries plant values only; the others are evidence for those defaults.", "",
              "| pid_form | valve_origin | exhaust_law | J_horizon | loss | fittable |",
              "|---|---|---|---|---|---|"]
    for row in record["screening"]:
        lines.append(f"| {row['pid_form']:g} | {row['valve_origin']:g} | {row['exhaust_law']:g} "
                     f"| {row['J_horizon']} | {_fmt(row['loss'])} | "
                     f"{_fmt(row.get('fittable', True))} |")
    return "\n".join(lines) + "\n"


def write_calibration(c: Calibration, folder: Path | str) -> list[Path]:
    """Write ``paper-fit.ssv``, ``calibration.json`` and ``calibration.md`` into ``folder``."""
    from dropfoot._version import __version__
    from dropfoot.io.outputs import json_safe
    from dropfoot.system.parameter_files import write_parameter_set

    folder = Path(folder)
    record = {**report_record(c), "version": __version__}
    ssv = write_parameter_set(c.parameter_set(), folder / "paper-fit.ssv")
    text = json.dumps(json_safe(record), indent=2, allow_nan=False)  # strict JSON: NaN -> null
    (folder / "calibration.json").write_text(text + "\n", encoding="utf-8")
    (folder / "calibration.md").write_text(report_markdown(record), encoding="utf-8")
    return [ssv, folder / "calibration.json", folder / "calibration.md"]
