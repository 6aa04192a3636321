"""The page of ``scripts/results.py``: ``docs/results.md`` rendered from the results JSON.

:func:`render` is a pure function of that JSON (None where a number is undefined), so the page
cannot contradict the file beside it: every number and every comparison in its sentences is
computed here from the JSON's numbers, and the paper's from
:func:`dropfoot.studies.paper.paper_results`. Prose that argues why results differ without
depending on the numbers is static and says "as of this model" where it may go stale.
"""
from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from dropfoot.model.parameters import (
    CONTROLLERS,
    GAIT,
    PULSE_WIDTH_LIMITS_US,
    make_params,
    tuned,
)
from dropfoot.model.statics import BAND_HIGH, BAND_LOW, P_MAX
from dropfoot.sim.metrics import DEFAULT_J_HORIZON, J_HORIZONS, MIN_SWING_EXCURSION, W1, W2
from dropfoot.studies.paper import paper_grid, paper_results
from dropfoot.studies.plateau import PLATEAU_TOLERANCE, PLATEAU_WINDOW
from dropfoot.studies.study import STUDY_CONTROLLERS

__all__ = ["SETS", "LABELS", "PARTS", "CLAIMS", "SETTINGS", "EXPERIMENT_RUN",
           "PAM_INFLATED_KPA", "SIZING_PRESSURES_KPA", "missing", "num", "pct",
           "plateau_text", "render"]

SETS = ("physiological", "paper-fit")
"""The parameter sets compared, in column order."""
PAM_INFLATED_KPA = 10.0
"""A run inflates the PAM when its peak pressure exceeds this: a vented PAM stays well below
(a fraction of a kPa in the FES-only runs, which the page quotes), and an inflation that moves
the foot goes far above (tens to hundreds of kPa)."""
SIZING_PRESSURES_KPA = (0.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0)
EXPERIMENT_RUN = ("fes", "hybrid")
"""The controllers of the paper's §4.4 experiment."""
LABELS = {"fes": "FES", "pam": "PAM", "hybrid": "hybrid"}
"""How the page names the controllers."""
PARTS: tuple[tuple[str, str], ...] = (
    ("table3", "Table 3 settings"), ("optima", "tuning and scoring the optima"),
    ("grids", "Tables 4 and 5"), ("experiment", "Tables 6 and 7"), ("sizing", "§4.1 sizing"))


CLAIMS = (
    ("hybrid_J_lowest", "Hybrid J lower than FES-only and PAM-only"),
    ("both_actuators", "Both actuators act at the hybrid's setting"),
    ("fes_plateau_higher", "FES-only fatigue plateau above the hybrid's"),
    ("fes_accuracy_falls", "FES-only accuracy falls (≥ {fall:g} points) while the hybrid's "
                           "holds (within {hold:g})"),
)
SETTINGS = (("optima", "optima"), ("table3", "Table 3"))


# =============================================================================================
# Formatting
# =============================================================================================
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def missing(x: Any) -> bool:
    """None (JSON's NaN) or a non-finite number."""
    return x is None or (isinstance(x, float) and not math.isfinite(x))


def num(x: Any, digits: int = 4) -> str:
    """``digits`` significant figures (whole numbers from 10**digits on); ``m·10ⁿ`` outside
    [1e-3, 1e5); ``–`` when missing."""
    if missing(x):
        return "–"
    x = float(x)
    if x == 0.0:
        return "0"
    if 1e-3 <= abs(x) < 1e5:
        text = f"{x:.{digits}g}"
        if "e" not in text:
            return text
        if abs(x) >= 1.0:  # 9999.7 rounds to 1e+04: print the whole number instead
            return f"{x:.0f}"
    mantissa, exponent = f"{x:.{digits - 1}e}".split("e")
    return f"{mantissa}·10{str(int(exponent)).translate(_SUPERSCRIPT)}"


def pct(x: Any, signed: bool = False) -> str:
    """A percentage (or points) with one decimal."""
    if missing(x):
        return "–"
    return f"{x:+.1f}" if signed else f"{x:.1f}"


def plateau_text(run: Mapping[str, Any]) -> str:
    """``0.45 from cycle 38``, ``none (+8.6 % over the last 10 cycles)`` or ``not judged``."""
    if run["plateau_reached"]:
        return f"plateau {num(run['fatigue_plateau'], 3)} from cycle {run['plateau_cycle']}"
    if missing(run["fatigue_change_window"]):
        return (f"final {num(run['fatigue_final'], 3)}, plateau not judged (fewer than "
                f"{PLATEAU_WINDOW + 1} cycles)")
    return (f"no plateau (final {num(run['fatigue_final'], 3)}, "
            f"{run['fatigue_change_window']:+.1%} over the last {PLATEAU_WINDOW} cycles)")


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |"
              for row in rows]  # a pipe in a cell (a file's reason, say) would split it
    return "\n".join(lines)


def not_calibrated(found: Mapping[str, Any]) -> str:
    return f"not calibrated ({found['placeholder']})"


def usable(results: Mapping[str, Any]) -> list[str]:
    """The sets that ran, in column order."""
    return [s for s in SETS if results["sets"][s]["calibrated"]]


def _from_toe_off(facts: Mapping[str, float]) -> bool:
    """Whether the valve times count from toe-off (``valve_origin`` 1, docs/equations.md §8)."""
    return facts.get("valve_origin", 0.0) == 1.0


def window_text(t_pc: float, t_pr: float, facts: Mapping[str, float]) -> str:
    """``0.78–0.89 s (in swing)``: where an inflation window lies in the gait cycle, its times
    counted from the valve-time origin (from toe-off the window may wrap past the cycle end)."""
    t_swing, period = facts["t_swing"], facts["cycle_period"]
    if t_pr <= t_pc:
        return "none (t_pc = t_pr: no inflation)"
    shift = t_swing if _from_toe_off(facts) else 0.0
    start, end = t_pc + shift, t_pr + shift
    # the swing of this cycle and, for a window reaching past the cycle end, of none after it
    in_swing = max(0.0, min(end, period) - max(start, t_swing)) / (t_pr - t_pc)
    where = ("in swing" if in_swing > 0.99 else "in stance" if in_swing < 0.01
             else f"{in_swing:.0%} of it in swing")
    origin = " after toe-off" if shift else ""
    return f"{num(t_pc, 3)}–{num(t_pr, 3)} s{origin} ({where})"


def actuators_text(run: Mapping[str, Any]) -> str:
    """Which actuators a run used."""
    return {(True, True): "both actuators", (True, False): "FES only",
            (False, True): "the PAM only", (False, False): "neither actuator"}[
        (bool(run["fes_active"]), bool(run["pam_active"]))]


# =============================================================================================
# The page
# =============================================================================================
def render(results: Mapping[str, Any]) -> str:
    """The whole page, from the JSON-safe results (None where a number is undefined)."""
    sections = (header_section, how_section, definitions_section, sizing_section,
                table3_section, runs_section, grids_section, reasons_section, claims_section,
                experiment_section)
    return "\n\n".join(s(results) for s in sections).rstrip() + "\n"


def header_section(results: Mapping[str, Any]) -> str:
    paper = results["paper"]
    meta = results["meta"]
    return f"""# Our results beside the paper's (§4.1, §4.3–4.5: Tables 3–7, Figs. 7–9)

<!-- Generated by scripts/results.py: do not edit by hand (the command is below). -->

This page is generated by one command, every number on it from that run (the raw numbers are in
the JSON file beside it; the paper's come from `dropfoot.studies.paper.paper_results()`):

```bash
{meta['command']}
```

It compares our model, under the parameter sets {', '.join(f'`{s}`' for s in SETS)}, with the
paper's numerical validation (Hodgins & Freeman, §4.1 and §4.3) and its experiments (§4.4–4.5):
the PAM sizing, the optimal parameters (Table 3) with the cost
J = {num(paper['table3']['J_hybrid'])} and the {pct(paper['table3']['accuracy_hybrid_percent'])} %
tracking accuracy, the sensitivity grids
(Tables 4 and 5), the {paper['fatigue_plateaus']['cycles']}-cycle comparison of FES only, PAM only
and hybrid (Figs. 7–9, fatigue plateaus {num(paper['fatigue_plateaus']['fes'], 3)} for FES and
{num(paper['fatigue_plateaus']['hybrid'], 3)} for hybrid) and the triggered cycles with their
fatigue probes (Tables 6 and 7). Nothing was tuned to match the paper. Where our numbers differ,
the reasons we know of are given; where we do not know the reason, we say so."""


def how_section(results: Mapping[str, Any]) -> str:
    meta, opts = results["meta"], results["meta"]["options"]
    machine = meta["machine"]
    load = machine.get("load_at_start")
    load_text = f", load {load[0]:.1f} at the start" if load else ""
    quick = (" **This is a `--quick` check (a tiny optimiser budget): its numbers are not the "
             "results.**" if opts["quick"] else "")
    rows = []
    for s in SETS:
        found = results["sets"][s]
        prov = found["parameter_set"]
        status = "run" if found["calibrated"] else not_calibrated(found)
        digest = f"`{prov['sha256'][:12]}…`" if prov["sha256"] else "–"
        where = f"`{prov['path']}`" if prov["path"] else "built in"
        rows.append([f"`{s}`", f"`{prov['name']}`", where, digest, status])
    timing = [[title, *[num(results["sets"][s]["wall_time_s"][key], 3) + " s"
                        if results["sets"][s]["calibrated"] else "–" for s in SETS]]
              for key, title in PARTS]
    return f"""## How every number was made

Code: commit `{meta['commit']}` (dropfoot {meta['version']}). Machine: {machine['cores']} cores
({machine['platform']}, Python {machine['python']}{load_text}). Date: {meta['date']}. Wall time
of the whole run: **{num(meta['wall_time_s'], 3)} s** with {opts['workers']} worker
process(es).{quick}

{table(['column', 'set', 'file', 'SHA-256', 'status'], rows)}

Per set, every run on the {opts['engine']} engine (the closed loop generated from the
equations, within 1e-5 of the scipy reference's J; docs/engines.md):

1. the paper's Table 3 settings for FES, PAM and hybrid over {opts['cycles']} cycles;
2. each controller tuned as `dropfoot study` tunes it (`studies.study.obtain_parameters`):
   differential evolution with a population of {opts['popsize']} per tuned parameter,
   {opts['maxiter']} generation(s), seed {opts['seed']}, and a Nelder-Mead polish, every
   candidate scored over {opts['cycles']} cycles; the hybrid search starts from Table 3 **and
   from the FES-only and PAM-only optima** found first (`tuning.hybrid_starts`): eq. (21) with
   no inflation is the FES law, and with zero gains the PAM law, so the hybrid optimum can be no
   worse than either on its tuning horizon. Each optimum is then scored over the same cycles;
3. Tables 4 and 5 (`tuning.sweep`) with {opts['sweep_cycles']} cycles per point, once per
   reading of J's horizon;
4. the triggered experiment with its probes (§4.4–4.5), {opts['cycles']} triggered cycles per
   controller with the Table 3 settings (probes on the plant FMUs);
5. the §4.1 sizing check (`model.statics`).

Every run is deterministic (the optimiser is seeded), and the same seed gives the same numbers
on any executor and any number of workers. `dropfoot study` runs the same tuning and then
co-simulates the optima on the FMUs; `tests/integration/test_paper_claims.py` asserts the claims
on the `paper-fit` set with the optima kept in `tuning.STUDY_OPTIMA`, copied from this page's
`paper-fit` run (`docs/results.json`); on `physiological` they are reported here, not asserted.

{table(['part', *SETS], timing)}"""


def definitions_section(results: Mapping[str, Any]) -> str:
    limits = {s: 1.0 - results["sets"][s]["facts"]["f_min"] for s in usable(results)}
    bound = ", ".join(f"[0, {num(v, 3)}] in `{s}`" for s, v in limits.items())
    vented = [results["sets"][s][k]["fes"]["peak_pressure_kPa"] for s in usable(results)
              for k in ("table3", "optima")]
    vented_text = (f" (the FES-only runs, whose PAM stays vented, peak at "
                   f"{num(max(vented), 3)} kPa)" if vented else "")
    return f"""## Definitions

* **J** is eq. (20) per gait cycle: ∫ over swing of (θ_ref − θ)² [deg² s], plus w1 ∫ (1 − fit)² dt,
  plus w2 ∫ p² dt with p in kPa, where w1 = {num(W1)} and w2 = {num(W2)} (§4.3). The paper does not
  say how its J = {num(results['paper']['table3']['J_hybrid'])} is normalised (one cycle, a sum
  over cycles, or some other horizon), so no single J of ours is directly its counterpart. The
  readings are the scoring option `J_horizon` (docs/equations.md §8): **`mean`** over the cycles
  run (the default, and the reading of every J below unless named), **`first`** (the first
  cycle, from a rested muscle: the likeliest reading of the paper's number) and **`sum`** (the
  integral over the whole horizon). `J_last` is the last cycle's J.
* **Accuracy** is eq. (23) over each cycle's swing samples, with θ_base the angle at the first
  swing sample. It is undefined in a cycle whose swing excursion from θ_base has an RMS below
  {num(math.degrees(MIN_SWING_EXCURSION), 3)}° (`metrics.MIN_SWING_EXCURSION`); means over
  cycles skip such cycles. The **accuracy change** is the change from the first to the last
  cycle along a least-squares line through the per-cycle accuracies, in percentage points.
* **Fatigue** is 1 − fitness at the end of each cycle; it lies in [0, 1 − f_min] ({bound}).
* **Fatigue plateau.** A plateau is **reached** when the cycle-end fatigue changes by at most
  {PLATEAU_TOLERANCE:.0%} of its final value over the last {PLATEAU_WINDOW} cycles (max − min of the
  {PLATEAU_WINDOW + 1} values from the end of cycle N − {PLATEAU_WINDOW} to the end of cycle N); it
  then starts at the first cycle from which every window up to the last is flat. Otherwise
  there is no plateau, and the final fatigue is only a lower bound of it for a rising fatigue;
  the **extrapolated** asymptote fits the last {PLATEAU_WINDOW} increments as a geometric series
  (F_N + d_N r/(1 − r) when 0 < r < 1). It is an estimate, never a plateau (the precise text is
  in the docstring of `dropfoot/studies/study.py`).
* **An actuator acts** in a run when its peak pulse width exceeds the muscle's recruitment
  threshold (`muscle.u_threshold`) or, for the PAM, its peak pressure exceeds
  {num(PAM_INFLATED_KPA, 3)} kPa{vented_text}."""


def sizing_section(results: Mapping[str, Any]) -> str:
    sizing = results["paper"]["sizing"]
    rows, curve_rows = [], []
    sets = usable(results)
    for s in SETS:
        found = results["sets"][s]
        if not found["calibrated"]:
            rows.append([f"`{s}`", not_calibrated(found), "", "", "", ""])
            continue
        z = found["sizing"]
        rows.append([f"`{s}`", f"{num(z['r0_mm'], 3)} mm × {num(z['l0_mm'], 3)} mm",
                     f"{num(z['theta_unassisted_deg'], 3)}°", f"{num(z['theta_full_deg'], 3)}°",
                     f"{num(z['strain_at_top'], 3)} (max {num(z['strain_max'], 3)})",
                     ("**meets it**" if z["satisfied"] else "**does not meet it**")
                     + f"; smallest r0 that does: {num(z['minimal_r0_mm'], 3)} mm"])
    for k, p in enumerate(SIZING_PRESSURES_KPA):
        angles = [results["sets"][s]["sizing"]["curve"]["theta_deg"][k] for s in sets]
        curve_rows.append([num(p, 3), *[f"{num(a, 3)}°" for a in angles]])
    curve = (table(["p [kPa]", *[f"θ_eq, `{s}`" for s in sets]], curve_rows) if sets else "")
    return f"""## §4.1: sizing the PAM

The paper: "{sizing['text']}" ({sizing['where']}). We read it as: every angle of the band
[{num(math.degrees(BAND_LOW), 3)}°, {num(math.degrees(BAND_HIGH), 3)}°] is a static equilibrium
for some pressure in [0, {num(P_MAX / 1e3, 3)}] kPa, with the PAM still contracting at the top
(`model.statics`: θ_eq(0) at or below the band, θ_eq(p_max) at or above it).

{table(['set', 'PAM r0 × l0', 'θ_eq(0 kPa)', f'θ_eq({num(P_MAX / 1e3, 3)} kPa)',
        f'strain at {num(math.degrees(BAND_HIGH), 3)}°', 'the band'], rows)}

Static equilibrium angle against pressure:

{curve}"""


def _param_header() -> list[str]:
    units = {p.name: p.unit.replace("us", "µs") for p in CONTROLLERS["hybrid"]}
    return [f"{n} [{units[n]}]" for n in ("kp", "ki", "kd", "t_pc", "t_pr")]


def _param_cells(parameters: Mapping[str, float]) -> list[str]:
    return [num(parameters[n], 4) if n in parameters else "–"
            for n in ("kp", "ki", "kd", "t_pc", "t_pr")]


def table3_section(results: Mapping[str, Any]) -> str:
    paper = results["paper"]["table3"]["gains"]
    cycles = results["meta"]["options"]["cycles"]
    rows = []
    for c in ("hybrid", "pam", "fes"):
        rows.append([f"**paper, {LABELS[c]}**", *_param_cells(paper[c]), "", ""])
        for s in SETS:
            found = results["sets"][s]
            if not found["calibrated"]:
                rows.append([f"`{s}`, {LABELS[c]}", not_calibrated(found), "", "", "", "", "",
                             ""])
                continue
            o = found["optima"][c]
            rows.append([f"`{s}`, {LABELS[c]}", *_param_cells(o["parameters"]),
                         num(o["J_tuning"]), num(o["evaluations"], 6)])
    bounds = _search_bounds()
    notes = []
    for s in usable(results):
        found = results["sets"][s]
        facts, opt = found["facts"], found["optima"]
        hybrid, pam = opt["hybrid"], opt["pam"]
        notes.append(
            f"* `{s}`: the hybrid optimum uses **{actuators_text(hybrid)}** over the "
            f"{cycles} cycles (peak pulse {num(hybrid['peak_pulse_width_us'], 3)} µs against the "
            f"{num(facts['u_threshold'], 3)} µs recruitment threshold, peak pressure "
            f"{num(hybrid['peak_pressure_kPa'], 3)} kPa; valve window "
            f"{window_text(hybrid['parameters']['t_pc'], hybrid['parameters']['t_pr'], facts)}). "
            f"The PAM optimum inflates "
            f"{window_text(pam['parameters']['t_pc'], pam['parameters']['t_pr'], facts)}; "
            f"the paper's PAM "
            f"{window_text(paper['pam']['t_pc'], paper['pam']['t_pr'], facts)}. Swing is "
            f"{num(facts['t_swing'], 3)}–{num(facts['cycle_period'], 3)} s.")
    return f"""## Table 3: the parameters

Our rows are each controller's optimum of J (`mean`) tuned over {cycles} cycles, with its J on
the tuning engine and the number of evaluations the search took. The search ranges are those of
the parameter tables ({bounds}; the valve times over the gait cycle).

{table(['', *_param_header(), f'tuning J ({cycles} cycles)', 'evaluations'], rows)}

{chr(10).join(notes)}"""


def _search_bounds() -> str:
    period = make_params(GAIT).cycle_period
    return ", ".join(f"{p.name} in [{num(p.search_range(period)[0])}, "
                     f"{num(p.search_range(period)[1])}]"
                     for p in tuned(CONTROLLERS["hybrid"]) if p.name in ("kp", "ki", "kd"))


def _run_row(label: str, setting: str, run: Mapping[str, Any]) -> list[str]:
    J = run["J"]
    return [label, setting, num(J["mean"]), num(J["first"]), num(run["J_last"]), num(J["sum"]),
            f"{pct(run['accuracy_mean'])} / {pct(run['accuracy_first'])} / "
            f"{pct(run['accuracy_last'])}", pct(run["accuracy_change"], signed=True),
            num(run["fatigue_final"], 3), plateau_text(run)]


def runs_section(results: Mapping[str, Any]) -> str:
    paper = results["paper"]
    cycles = results["meta"]["options"]["cycles"]
    trend, plateaus = paper["accuracy_trend"], paper["fatigue_plateaus"]
    rows = [["**paper, hybrid**", "Table 3", f"**{num(paper['table3']['J_hybrid'])}** "
             "(reading not stated)", "", "", "",
             f"**{pct(paper['table3']['accuracy_hybrid_percent'])}** (mean)",
             trend["hybrid"], "", f"plateau **{num(plateaus['hybrid'], 3)}**"],
            ["**paper, FES**", "Table 3", "", "", "", "", "lower at first", trend["fes"], "",
             f"plateau **{num(plateaus['fes'], 3)}**"]]
    for s in SETS:
        found = results["sets"][s]
        if not found["calibrated"]:
            rows.append([f"`{s}`", not_calibrated(found), *[""] * 8])
            continue
        for key, setting in (("table3", "Table 3"), ("optima", f"{cycles}-cycle optimum")):
            rows += [_run_row(f"`{s}`, {LABELS[c]}", setting, found[key][c])
                     for c in STUDY_CONTROLLERS]
    notes = [_runs_note(s, results["sets"][s]) for s in usable(results)]
    return f"""## J, accuracy and fatigue over {cycles} cycles

{table(['', 'setting', 'J (mean)', 'J (first)', 'J_last', 'J (sum)',
        'accuracy mean / first / last [%]', 'accuracy change [pp]', 'fatigue final', 'plateau'],
       rows)}

{chr(10).join(notes)}

FES-only J grows over a run because the fatigue term of eq. (20) grows with fatigue squared
(as of this model), so J under `first`, `mean` and `sum` can rank the same controllers
differently. A J_last close to the paper's {num(paper['table3']['J_hybrid'])} is a coincidence of
horizons, not agreement."""


def _runs_note(label: str, found: Mapping[str, Any]) -> str:
    parts = []
    for key, setting in (("table3", "Table 3"), ("optima", "the optima")):
        runs = found[key]
        asymptotes = ", ".join(f"{LABELS[c]} {num(runs[c]['fatigue_extrapolated'], 3)}"
                               for c in ("fes", "hybrid")
                               if not missing(runs[c]["fatigue_extrapolated"]))
        violations = sum(runs[c]["violations"] for c in STUDY_CONTROLLERS)
        parts.append(f"with {setting}, extrapolated fatigue asymptotes "
                     f"{asymptotes or 'none (no rising geometric trend)'}; "
                     f"{violations} sample(s) outside eq. (18)")
    return f"* `{label}`: " + "; ".join(parts) + "."


def _grid_cell(paper: float | None, ours: Sequence[float | None], na: bool) -> str:
    if na:
        return "N/A"
    return " / ".join([num(paper), *[num(v) for v in ours]])


def _grid_table(results: Mapping[str, Any], table_no: int) -> str:
    grid = paper_grid(table_no)
    sets = usable(results)
    J = {s: results["sets"][s]["grids"][f"table{table_no}"]["J"][DEFAULT_J_HORIZON] for s in sets}
    rows = []
    for i, r in enumerate(grid.row_values):
        cells = []
        for j in range(len(grid.column_values)):
            paper = results["paper"][f"table{table_no}"]["J"][i][j]
            cells.append(_grid_cell(paper, [J[s][i][j] for s in sets],
                                    paper is None and all(missing(J[s][i][j]) for s in sets)))
        rows.append([num(r), *cells])
    return table([f"{grid.rows} \\ {grid.columns}", *[num(v) for v in grid.column_values]], rows)


def grids_section(results: Mapping[str, Any]) -> str:
    opts = results["meta"]["options"]
    sets = usable(results)
    skipped = [f"`{s}` is {not_calibrated(results['sets'][s])}: its cells are left out"
               for s in SETS if s not in sets]
    cells = " / ".join(["paper", *[f"`{s}`" for s in sets]])
    stats_rows = []
    for t in (4, 5):
        for s in sets:
            for h in J_HORIZONS:
                st = results["sets"][s]["grids"][f"table{t}"]["stats"][h]
                stats_rows.append([f"Table {t}", f"`{s}`", f"`{h}`", num(st["spearman"], 3),
                                   _argmin_text(st, t), num(st["median_abs_log_ratio"], 3),
                                   num(st["typical_ratio"], 3)])
        if not sets:
            stats_rows.append([f"Table {t}", *[""] * 6])
    g4, g5 = paper_grid(4), paper_grid(5)
    intro = (f"Cells: {cells}, J (`{DEFAULT_J_HORIZON}`) over {opts['sweep_cycles']} cycles "
             f"per point.")
    if skipped:
        intro += " " + "; ".join(skipped) + "."
    return f"""## Tables 4 and 5: paper / ours

{intro}

**Table 4**, FES only, {', '.join(f'{k} = {num(v)}' for k, v in g4.fixed.items())}:

{_grid_table(results, 4)}

**Table 5**, PAM only (N/A: t_pc > t_pr; the diagonal t_pc = t_pr is no inflation):

{_grid_table(results, 5)}

How the grids compare, under every reading of J (Spearman ρ of the cells; where the minimum
lies, ours against the paper's; the median of |log(ours/paper)|, 0 for equal grids; and the
typical size of ours relative to the paper's, exp of the median log ratio):

{table(['table', 'set', 'reading', 'Spearman ρ', 'argmin (ours; paper)', 'median abs(log ratio)',
        'ours / paper'], stats_rows)}

{_grid_findings(results, g4, g5)}"""


def _argmin_text(st: Mapping[str, Any], t: int) -> str:
    names = ("k_p, k_d") if t == 4 else ("t_pc, t_pr")
    ours = "; ".join(f"({num(a)}, {num(b)})" for a, b in st["ours_argmin"])
    paper = f"({num(st['paper_argmin'][0])}, {num(st['paper_argmin'][1])})"
    verdict = "match" if st["argmin_match"] else "differ"
    return f"{verdict}: {ours} against {paper} [{names}]"


def _grid_findings(results: Mapping[str, Any], g4, g5) -> str:
    lines = ["What they share and where they differ (`mean` reading):", ""]
    for s in usable(results):
        grids = results["sets"][s]["grids"]
        J4 = np.array(grids["table4"]["J"][DEFAULT_J_HORIZON], float)
        J5 = np.array(grids["table5"]["J"][DEFAULT_J_HORIZON], float)
        lines.append(f"* `{s}`:")
        lines.append(f"  * **Size.** {_size_text(grids)}")
        lines.append(f"  * **Table 4, worst column.** {_worst_column_text(J4, g4)}")
        lines.append(f"  * **Table 4, equal cells.** {_equal_cells_text(J4, g4)}")
        lines.append(f"  * **Table 5, no inflation.** {_diagonal_text(J5, g5)}")
        lines.append(f"  * **Table 5, inflation.** {_inflation_text(J5, g5, grids['table5'])}")
    facts = results["sets"][usable(results)[0]]["facts"] if usable(results) else {}
    if _from_toe_off(facts):
        valves = (f"the grid's valve times count from toe-off (`valve_origin` 1): its "
                  f"inflations start in swing and those longer than the "
                  f"{num(facts['cycle_period'] - facts['t_swing'], 3)} s swing go on into the "
                  f"next stance, where the ground contact holds the foot and the pressure buys "
                  f"no tracking")
    else:
        valves = (f"an inflation that ends by {num(max(g5.column_values))} s lies mostly in "
                  f"stance, where the ground contact holds the foot, so it buys little "
                  f"tracking for much pressure, and every inflation of the grid starts by "
                  f"{num(max(g5.row_values))} s")
    lines += ["", f"As of this model, cells equal to many digits in Table 4 mean the "
              f"stimulator saturates, so the gains stop mattering; and {valves} (where the "
              f"optima inflate is in the notes under Table 3)."]
    return "\n".join(lines)


def _size_text(grids: Mapping[str, Any]) -> str:
    parts = []
    for t in (4, 5):
        st = grids[f"table{t}"]["stats"][DEFAULT_J_HORIZON]
        lo, hi = st["paper_over_ours_min"], st["paper_over_ours_max"]
        if missing(lo):
            parts.append(f"Table {t}: no comparable cells")
        elif lo >= 1.0:
            parts.append(f"Table {t}: ours is {num(lo, 2)}–{num(hi, 2)}× smaller")
        elif hi <= 1.0:
            parts.append(f"Table {t}: ours is {num(1 / hi, 2)}–{num(1 / lo, 2)}× larger")
        else:
            parts.append(f"Table {t}: ours is between {num(1 / lo, 2)}× larger and "
                         f"{num(hi, 2)}× smaller")
    return "; ".join(parts) + " than the paper's, cell by cell."


def _worst_column_text(J: np.ndarray, grid) -> str:
    paper = grid.J
    rows = [i for i, r in enumerate(grid.row_values) if r >= 100.0]

    def worst_is_first(values: np.ndarray) -> list[bool]:
        return [bool(np.nanargmax(values[i]) == 0) for i in rows]

    paper_rows, our_rows = worst_is_first(paper), worst_is_first(J)
    kd0 = num(grid.column_values[0])
    where = ", ".join(num(grid.row_values[i]) for i, ok in zip(rows, our_rows) if ok) or "none"
    return (f"The k_d = {kd0} column is the worst for k_p ≥ 100 in "
            f"{sum(paper_rows)} of {len(rows)} rows of the paper's and in {sum(our_rows)} of "
            f"{len(rows)} of ours (k_p = {where}).")


def _largest_equal_group(J: np.ndarray) -> tuple[int, float, int]:
    """(size of the largest group of cells equal within 1e-9 relative, its value, cells)."""
    values = J[np.isfinite(J)].ravel()
    best_value, best_count = math.nan, 1
    for v in values:
        count = int(np.sum(np.abs(values - v) <= 1e-9 * max(abs(v), 1e-300)))
        if count > best_count:
            best_value, best_count = float(v), count
    return best_count, best_value, values.size


def _equal_cells_text(J: np.ndarray, grid) -> str:
    def said(count: int, value: float, size: int, whose: str) -> str:
        if count == 1:
            return f"all {size} of {whose} cells differ"
        return f"{count} of {whose} {size} cells are equal to 9 digits ({num(value)})"
    return (said(*_largest_equal_group(J), "our") + "; "
            + said(*_largest_equal_group(grid.J), "the paper's") + ".")


def _diagonal_text(J: np.ndarray, grid) -> str:
    idx = [(i, j) for i, r in enumerate(grid.row_values)
           for j, c in enumerate(grid.column_values) if r == c]
    paper = sorted({float(grid.J[i, j]) for i, j in idx})
    ours = [float(J[i, j]) for i, j in idx]
    ours_text = (f"ours is {num(ours[0])} in every cell" if np.ptp(ours) <= 1e-9 * abs(ours[0])
                 else f"ours ranges {num(min(ours))}–{num(max(ours))}")
    paper_text = (f"the paper's diagonal is {num(paper[0])} in every cell" if len(paper) == 1
                  else f"the paper's ranges {num(paper[0])}–{num(paper[-1])}")
    return f"No inflation means no assistance: {paper_text}, and {ours_text}."


def _inflation_text(J: np.ndarray, grid, entry: Mapping[str, Any]) -> str:
    idx = [(i, j) for i, r in enumerate(grid.row_values)
           for j, c in enumerate(grid.column_values) if r < c]
    diag = [(i, j) for i, r in enumerate(grid.row_values)
            for j, c in enumerate(grid.column_values) if r == c]
    paper_none, ours_none = float(grid.J[diag[0]]), float(np.mean([J[d] for d in diag]))
    paper_better = sum(grid.J[k] < paper_none for k in idx)
    ours_better = sum(J[k] < ours_none for k in idx)
    bi = min(idx, key=lambda k: grid.J[k])
    oi = min(idx, key=lambda k: J[k])
    track = np.array(entry["J_tracking"], float)
    return (f"{paper_better} of the paper's {len(idx)} inflations beat no inflation (best "
            f"{num(grid.J[bi])} at t_pc = {num(grid.row_values[bi[0]])}, t_pr = "
            f"{num(grid.column_values[bi[1]])}); {ours_better} of ours do (best {num(J[oi])} at "
            f"t_pc = {num(grid.row_values[oi[0]])}, t_pr = {num(grid.column_values[oi[1]])}). "
            f"Our tracking term falls from {num(float(np.mean([track[d] for d in diag])))} "
            f"without inflation to at best {num(min(track[k] for k in idx))} with one.")


def reasons_section(results: Mapping[str, Any]) -> str:
    paper = results["paper"]
    plateaus = paper["fatigue_plateaus"]
    kp_fes = paper["table3"]["gains"]["fes"]["kp"]
    u_max = PULSE_WIDTH_LIMITS_US[1]
    sets = usable(results)
    facts_any = results["sets"][sets[0]]["facts"] if sets else None
    fatigue_rows = [[f"`{s}`", *[num(results["sets"][s]["facts"][k], 3) for k in
                                 ("tau_fat", "tau_rec", "f_min", "lambda_f", "force_max",
                                  "moment_arm", "u_threshold", "u_saturation")]] for s in sets]
    per_set = []
    for s in sets:
        found = results["sets"][s]
        fes_t3, fes_opt = found["table3"]["fes"], found["optima"]["fes"]
        pam_opt, hyb_t3 = found["optima"]["pam"], found["table3"]["hybrid"]
        per_set.append(
            f"* `{s}`: after {fes_opt['cycles']} cycles the FES optimum's fatigue is "
            f"{num(fes_opt['fatigue_final'], 3)} ({plateau_text(fes_opt)}), against the paper's "
            f"plateau {num(plateaus['fes'], 3)}. The Table 3 FES J is "
            f"{num(fes_t3['J_first'])} in the first cycle and {num(fes_t3['J_last'])} in the last; "
            f"the FES optimum's mean fatigue term is "
            f"{num(fes_opt['J_terms']['mean']['J_fatigue'])} per cycle, the PAM optimum's "
            f"pressure term {num(pam_opt['J_terms']['mean']['J_pressure'])}. The Table 3 hybrid "
            f"tracks at {pct(hyb_t3['accuracy_mean'])} % (the paper: "
            f"{pct(paper['table3']['accuracy_hybrid_percent'])} %), the Table 3 PAM at "
            f"{pct(found['table3']['pam']['accuracy_mean'])} %; unassisted (Table 5 diagonal) at "
            f"{pct(_diagonal_accuracy(found))} %; the unassisted foot hangs at "
            f"{num(found['sizing']['theta_unassisted_deg'], 3)}°. The FES optimum's k_p is "
            f"{num(fes_opt['parameters']['kp'])} µs/deg.")
    fatigue_table = (table(["set", "τ_fat [s]", "τ_rec [s]", "f_min", "λ_f", "force_max [N]",
                            "moment arm [m]", "u_threshold [µs]", "u_saturation [µs]"],
                           fatigue_rows) if sets else "")
    _, _, unassisted = paper_grid(5).diagonal_cell()
    swing = facts_any["cycle_period"] - facts_any["t_swing"] if facts_any else math.nan
    needed_rms = math.sqrt(unassisted / swing) if facts_any else math.nan
    return f"""## Why our numbers differ

The numbers these reasons rest on, per set:

{chr(10).join(per_set)}

1. **Fatigue constants (parameters).** The muscle of each set:

{_indent(fatigue_table)}

   The paper takes its fatigue constants "estimated using data from [46]" and does not list
   them. As of this model, FES is on for at most the swing of each cycle, and only partly
   recruited, so fatigue approaches its periodic level over tens of cycles; the paper's
   plateaus, reached within {plateaus['cycles']} cycles, need a muscle that tires faster or
   deeper. This one difference decides the fatigue and accuracy-over-time claims below.
2. **Model choices** (docs/equations.md, each argued from physics there; none is the paper's
   unpublished implementation), which shape every J as of this model:
   * **Contact law.** In stance the ground holds the foot on the normative stance curve, so a
     stance inflation does nothing for tracking: hence our Table 5 and our PAM optimum.
   * **PAM braid friction.** Eq. (6) corrected to a Stribeck form and regularised.
   * **Valve flow.** The exhaust term of eq. (8) corrected, with the pressure bounds kept by a
     relief band.
   * **Passive ankle.** Riener & Edrich moments with gravity: the unassisted hanging angle
     fixes how far the foot falls without help.
   * **No volitional torque.**
3. **J normalisation is unknown, and fatigue dominates it.** The weights were "chosen to make
   the pressure and fatigue terms comparable" *in the paper's model*; in ours the fatigue term
   of useful stimulation over many cycles can outweigh the pressure term of a swing-only
   inflation, so a J-optimal controller need not be the most accurate one.
4. **The Table 3 gains saturate in our model.** With k_p = {num(kp_fes)} µs/deg an error of
   {num(u_max / kp_fes, 2)}° already demands the full {num(u_max)} µs, so the FES PID acts as a
   relay and, beyond saturation, the gains hardly matter. The paper's gains may be in other
   units (e.g. error in rad, or a normalised pulse width); we cannot tell.
5. **The tuning horizon decides which actuator wins** (as of this model): over a few cycles
   fatigue has hardly begun and FES tracks best; over many, its fatigue term grows. A horizon
   shorter than the study's is the wrong objective, which is why the optima above are tuned
   over the cycles they are scored on.
6. **Table 5's scale is out of any plant's reach.** Its no-inflation J, {num(unassisted)}, is the
   tracking term alone (no FES, no pressure): over a swing of {num(swing, 3)} s it needs an
   RMS error of {num(needed_rms, 3)}°, more than the ankle's whole swing range. The calibration
   therefore fits Table 5 relative to its own no-inflation J (docs/calibration.md); the size of
   our cells is a finding, not a residual to fit."""


def _diagonal_accuracy(found: Mapping[str, Any]) -> float:
    grid = paper_grid(5)
    acc = found["grids"]["table5"]["accuracy_mean"]
    values = [acc[i][j] for i, r in enumerate(grid.row_values)
              for j, c in enumerate(grid.column_values) if r == c]
    values = [v for v in values if not missing(v)]
    return float(np.mean(values)) if values else math.nan


def _indent(text: str, spaces: int = 3) -> str:
    return "\n".join(" " * spaces + line if line else line for line in text.splitlines())


def _paper_claim(key: str) -> str:
    paper = paper_results()
    hybrid = paper["table3"]["gains"]["hybrid"]
    plateaus, trend = paper["fatigue_plateaus"], paper["accuracy_trend"]
    return {
        "hybrid_J_lowest": f"holds (hybrid J = {num(paper['table3']['J_hybrid'])}; FES and PAM "
                           f"J not printed)",
        "both_actuators": f"holds (Table 3 hybrid: k_p = {num(hybrid['kp'])}, inflation "
                          f"{num(hybrid['t_pc'])}–{num(hybrid['t_pr'])} s)",
        "fes_plateau_higher": f"holds ({num(plateaus['fes'], 3)} > {num(plateaus['hybrid'], 3)})",
        "fes_accuracy_falls": f"holds (Fig. 8: FES {trend['fes']}; hybrid {trend['hybrid']})",
    }[key]


def _verdict(claim: Mapping[str, Any]) -> str:
    word = {True: "**holds**", False: "**does not hold**", None: "**cannot be confirmed**"}[
        claim["holds"]]
    return f"{word}: {claim['text']}"


def claims_section(results: Mapping[str, Any]) -> str:
    trend = results["paper"]["accuracy_trend"]
    cycles = results["meta"]["options"]["cycles"]
    rows, tally = [], []
    for key, template in CLAIMS:
        title = template.format(fall=trend["fes_fall_points_at_least"],
                                hold=trend["hybrid_change_points_within"])
        for _, at in SETTINGS:
            cells = []
            for s in SETS:
                found = results["sets"][s]
                if not found["calibrated"]:
                    cells.append(not_calibrated(found))
                    continue
                claim = next(c for c in found["claims"] if c["claim"] == key and c["at"] == at)
                cells.append(_verdict(claim))
            rows.append([title, f"{at} ({cycles} cycles)", _paper_claim(key), *cells])
    for s in usable(results):
        claims = results["sets"][s]["claims"]
        for _, at in SETTINGS:
            held = sum(c["holds"] is True for c in claims if c["at"] == at)
            tally.append(f"`{s}` at {at}: {held} of {len(CLAIMS)}")
    return f"""## Which of the paper's qualitative claims hold in our model

Each claim judged on the runs above (J under `mean`; the accuracy change fitted over the
cycles; a plateau only where one is reached), at the tuned optima and at the paper's own Table 3
settings (which its Figs. 8 and 9 use). Claims that hold: {'; '.join(tally) or 'no set ran'}.

{table(['claim (paper §4.3)', 'at', 'paper', *[f'`{s}`' for s in SETS]], rows)}

Where the hybrid's J advantage at its optimum comes from one actuator alone (the "both
actuators" claim does not hold there), it is not the paper's mechanism. A study with the
paper's (unpublished) fatigue constants, or a cohort of fatigue constants (`dropfoot cohort`),
would test the claims further."""


def experiment_section(results: Mapping[str, Any]) -> str:
    paper = results["paper"]
    t6, t7 = paper["table6"], paper["table7"]
    cycles = results["meta"]["options"]["cycles"]
    rows = []
    for k, c in enumerate(t6["columns"]):
        acc = [row[k] for row in t6["participants"]]
        pre, post = t7["columns"].index(f"{c}_pre"), t7["columns"].index(f"{c}_post")
        probes = ", ".join(f"{num(row[pre])} → {num(row[post])}" for row in t7["participants"])
        losses = ", ".join(f"{1 - row[post] / row[pre]:.0%}" for row in t7["participants"])
        rows.append([f"**paper, {LABELS[c]}** ({len(acc)} participants)",
                     f"{pct(t6['mean'][c])} mean ({pct(min(acc))} to {pct(max(acc))})", "",
                     probes, losses])
    notes = []
    for s in SETS:
        found = results["sets"][s]
        if not found["calibrated"]:
            rows.append([f"`{s}`", not_calibrated(found), "", "", ""])
            continue
        for c in EXPERIMENT_RUN:
            e = found["experiment"][c]
            rows.append([f"`{s}`, {LABELS[c]}",
                         f"{pct(e['accuracy_mean'])} / {pct(e['accuracy_first'])} / "
                         f"{pct(e['accuracy_last'])}", num(e["fatigue_final"], 3),
                         f"{num(e['dtheta_pre_deg'], 3)} → {num(e['dtheta_post_deg'], 3)}",
                         f"{1 - e['dtheta_post_deg'] / e['dtheta_pre_deg']:.0%}"])
        facts, hybrid = found["facts"], paper["table3"]["gains"]["hybrid"]
        inflated_ms = max(0.0, hybrid["t_pr"] - facts["t_swing"]) * 1e3
        notes.append(f"* `{s}`: a triggered cycle is the swing only (it starts at cycle_time = "
                     f"{num(facts['t_swing'], 3)} s), so the Table 3 hybrid's window "
                     f"[{num(hybrid['t_pc'])}, {num(hybrid['t_pr'])}) s inflates the PAM only in "
                     f"its first {num(inflated_ms, 3)} ms (peak "
                     f"{num(found['experiment']['hybrid']['peak_pressure_kPa'], 3)} kPa).")
    return f"""## Tables 6 and 7: the triggered experiment in simulation (§4.4–4.5)

{cycles} threshold-triggered cycles per controller with the Table 3 settings, with the
300 µs, 1 s probe before and after (`studies.experiments.run_session`): the triggered cycles on
the {results['meta']['options']['engine']} engine, the probes on the plant FMUs. The probe loss
is 1 − Δθ_post/Δθ_pre (negative: the response grew).

{table(['', 'accuracy mean / first / last [%]', 'fatigue after', 'Δθ pre → post [deg]',
        'probe loss'], rows)}

{chr(10).join(notes)}

{_probe_loss_text(results)} How much our simulated participant loses follows from the fatigue
constants (reason 1 above)."""


def _probe_loss_text(results: Mapping[str, Any]) -> str:
    """The FES probe losses, the paper's participants' against ours."""
    t7 = results["paper"]["table7"]
    pre, post = t7["columns"].index("fes_pre"), t7["columns"].index("fes_post")
    losses = [1 - row[post] / row[pre] for row in t7["participants"]]
    ours = [f"{1 - e['dtheta_post_deg'] / e['dtheta_pre_deg']:.0%} in `{s}`"
            for s in usable(results) for e in [results["sets"][s]["experiment"]["fes"]]]
    text = (f"With FES only, the paper's participants lose {min(losses):.0%} to "
            f"{max(losses):.0%} of the probe response")
    return text + (f"; ours loses {', '.join(ours)}." if ours else ".")
