"""Benchmark: the compiled closed-loop engine against the scipy reference (not a test).

Usage::

    .venv/bin/python bench/compiled_engine.py [--cycles 60] [--controller hybrid]
                                              [--substep 5e-4] [--fallback]

Runs the same scenario on both engines in one process and prints the wall time and real-time
factor of each, their ratio, the largest ankle-angle difference and the mean J of each (eq. 20,
``cycle_metrics``). The compiled engine is timed twice: the first run includes generating (and,
on a cold cache, compiling) the step; the second is the steady state an optimiser sees.
``--fallback`` times the casadi-evaluator path instead of the compiled C.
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--controller", default="hybrid")
    parser.add_argument("--substep", type=float, default=DEFAULT_SUBSTEP)
    parser.add_argument("--fallback", action="store_true",
                        help="casadi evaluator instead of compiled C")
    args = parser.parse_args(argv)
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
