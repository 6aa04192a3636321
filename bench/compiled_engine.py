"""Benchmark: the compiled closed-loop engine against the scipy reference (not a test).

Usage::

    .venv/bin/python bench/compiled_engine.py [--cycles 60] [--controller hybrid]
                                              [--substep 6.25e-4] [--fallback]
    .venv/bin/python bench/compiled_engine.py --accuracy [--cycles 2]

Runs the same scenario on both engines in one process and prints the wall time and real-time
factor of each, their ratio, the largest ankle-angle difference and the mean J of each (eq. 20,
``cycle_metrics``). The compiled engine is timed twice: the first run includes generating (and,
on a cold cache, compiling) the step; the second is the steady state an optimiser sees.
``--fallback`` times the casadi-evaluator path instead of the compiled C. ``--accuracy`` prints
the table of docs/engines.md instead: largest Δθ and relative J difference against the reference
for each controller, several substeps and a gait whose events fall off the grids.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from dropfoot.model import codegen
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.compiled import DEFAULT_SUBSTEP, run_compiled
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import cycle_metrics
from dropfoot.system.scenario import Scenario


def _timed(run):
    start = time.perf_counter()
    result = run()
    return result, time.perf_counter() - start


def _difference(scenario: Scenario, substep: float) -> tuple[float, float]:
    """Largest |Δθ| [deg] and relative mean-J difference of the compiled engine."""
    got = run_compiled(scenario, substep=substep)
    ref = reference_closed_loop(scenario.controller, scenario.cycles,
                                plant=scenario.plant() or None,
                                gait=scenario.component("gait") or None,
                                controller_params=scenario.component("controller"))

    def mean_j(result):
        return float(cycle_metrics(reference_table(result), scenario.gait)["J"].mean())

    d_theta = float(np.degrees(np.max(np.abs(got["ankle.theta"] - ref["ankle.theta"]))))
    return d_theta, abs(mean_j(got) - mean_j(ref)) / abs(mean_j(ref))


def accuracy_table(cycles: int) -> int:
    """Print the accuracy rows of docs/engines.md (markdown)."""
    off_grid = {"gait": {"t_swing": 0.6613, "cycle_period": 1.1037}}
    rows = [("hybrid", {}, 1e-3), ("hybrid", {}, DEFAULT_SUBSTEP), ("hybrid", {}, 5e-4),
            ("hybrid", {}, 2.5e-4), ("fes", {}, DEFAULT_SUBSTEP), ("pam", {}, DEFAULT_SUBSTEP),
            ("none", {}, DEFAULT_SUBSTEP), ("hybrid", off_grid, DEFAULT_SUBSTEP)]
    print(f"{cycles} cycles against the reference (LSODA, rtol = atol = 1e-8)")
    print("| scenario | substep | max \\|Δθ\\| [°] | J relative difference |")
    print("|---|---|---|---|")
    for controller, overrides, substep in rows:
        d_theta, d_j = _difference(Scenario(controller, overrides, cycles), substep)
        label = controller + (", events off the grids" if overrides else "")
        default = " (default)" if substep == DEFAULT_SUBSTEP else ""
        print(f"| {label} | {substep * 1e3:g} ms{default} | {d_theta:.2g} | {d_j:.2g} |")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--controller", default="hybrid")
    parser.add_argument("--substep", type=float, default=DEFAULT_SUBSTEP)
    parser.add_argument("--fallback", action="store_true",
                        help="casadi evaluator instead of compiled C")
    parser.add_argument("--accuracy", action="store_true",
                        help="the accuracy table of docs/engines.md (use --cycles 2)")
    args = parser.parse_args(argv)
    if args.accuracy:
        return accuracy_table(args.cycles)
    if args.fallback:
        codegen.find_compiler = lambda: None  # type: ignore[assignment]
    scenario = Scenario(args.controller, cycles=args.cycles)
    simulated = scenario.duration

    first, t_first = _timed(lambda: run_compiled(scenario, substep=args.substep))
    compiled, t_compiled = _timed(lambda: run_compiled(scenario, substep=args.substep))
    reference, t_reference = _timed(lambda: reference_closed_loop(args.controller, args.cycles))

    def mean_j(result):
        return float(cycle_metrics(reference_table(result), scenario.gait)["J"].mean())

    j_ref, j_cmp = mean_j(reference), mean_j(compiled)
    d_theta = float(np.degrees(np.max(np.abs(compiled["ankle.theta"]
                                             - reference["ankle.theta"]))))
    engine = "casadi evaluator (fallback)" if args.fallback else "compiled C"
    print(f"{args.controller}, {args.cycles} cycles ({simulated:.1f} s simulated), "
          f"substep {args.substep * 1e3:g} ms, {engine}")
    print(f"{'engine':<28}{'wall [s]':>10}{'x real time':>14}")
    print(f"{'reference (LSODA 1e-8)':<28}{t_reference:>10.3f}{simulated / t_reference:>14.1f}")
    print(f"{'compiled, first run':<28}{t_first:>10.3f}{simulated / t_first:>14.1f}")
    print(f"{'compiled':<28}{t_compiled:>10.3f}{simulated / t_compiled:>14.1f}")
    print(f"speed-up (steady state): {t_reference / t_compiled:.1f}x")
    print(f"max |dtheta| = {d_theta:.2e} deg; mean J: reference {j_ref:.8g}, compiled "
          f"{j_cmp:.8g} (relative difference {abs(j_cmp - j_ref) / abs(j_ref):.2e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
