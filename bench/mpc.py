"""Benchmark: the MPC of eq. (19) (issue 13): solve times per horizon, and closed-loop cost
against the PID hybrid (not a test).

Usage::

    .venv/bin/python bench/mpc.py [--horizons 10 20 40] [--ticks 2000] [--cycles 10]
                                  [--qp-solver qrqp|osqp] [--skip-loop]

Solve times: each horizon runs ``--ticks`` real-time iterations (estimate excluded; the tick of
:meth:`RtiSolver.step`: shift, model and Jacobians, QP assembly, QP) in the monolithic closed
loop, and prints their median, 99th percentile and maximum, the QP iterations, overruns of a
15 ms deadline (measured, not enforced) and failed QPs. do-mpc is timed side by side when it is
installed (it is not a dependency of dropfoot; skipped with a message otherwise).

Closed loop: ``--cycles`` cycles of the default MPC and of the PID hybrid at its documented
optimum (``STUDY_OPTIMA``) on the default patient, the same plant and cost: per-cycle J,
accuracy (eq. 23) and fatigue, and the mean J of each.

All timings are wall-clock on whatever else the machine is running: run horizons side by side in
one process to compare them.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time

import numpy as np

from dropfoot.control.mpc.controller import MpcController
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import cycle_metrics, horizon_cost
from dropfoot.sim.mpc_loop import sampled_closed_loop

PERIOD = 0.025


def _summary(times_s: list[float]) -> str:
    ms = np.asarray(times_s) * 1e3
    return (f"median {np.median(ms):6.2f} ms  p99 {np.percentile(ms, 99):6.2f} ms  "
            f"max {ms.max():7.2f} ms")


def solve_times(horizons: list[int], ticks: int, qp_solver: str) -> None:
    """Solve-time statistics of each horizon over ``ticks`` ticks of the closed loop."""
    cycles = ticks * PERIOD / make_params(GAIT).cycle_period
    print(f"# solve times, {ticks} ticks each ({cycles:.1f} gait cycles), QP solver {qp_solver},"
          f" load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    for n in horizons:
        controller = MpcController({"horizon": n * PERIOD,
                                    "qp_solver": 0.0 if qp_solver == "qrqp" else 1.0})
        sampled_closed_loop(controller.sample, cycles)
        stats = controller.rti.stats
        late = sum(t > controller.ctrl.deadline for t in stats.solve_times)
        print(f"N = {n:3d} (t_m = {n * PERIOD:.3f} s, {controller.engine}): "
              f"{_summary(stats.solve_times)}  QP iterations median "
              f"{np.median(stats.iterations):.0f} max {max(stats.iterations)}  "
              f"past 15 ms {late}  failed QPs {stats.failures}/{stats.ticks}")
    if importlib.util.find_spec("do_mpc") is None:
        print("do-mpc: not installed, side-by-side comparison skipped "
              "(pip install do-mpc in a separate environment to run it)")
    else:  # pragma: no cover - optional
        print("do-mpc: installed, but the side-by-side driver is not written yet")


def closed_loop(cycles: int) -> None:
    """Per-cycle J, accuracy and fatigue of the MPC and of the optimised PID hybrid."""
    from dropfoot.studies.tuning import STUDY_OPTIMA

    gait = make_params(GAIT)
    start = time.perf_counter()
    controller = MpcController()
    result, _ = sampled_closed_loop(controller.sample, cycles)
    mpc = cycle_metrics(reference_table(result), gait)
    mpc_wall = time.perf_counter() - start
    pid = cycle_metrics(reference_table(reference_closed_loop(
        "hybrid", cycles, controller_params=STUDY_OPTIMA["hybrid"])), gait)
    print(f"# closed loop, {cycles} cycles, default patient (MPC wall time {mpc_wall:.1f} s)")
    print("cycle  J_mpc  acc_mpc  fatigue_mpc  |  J_pid  acc_pid  fatigue_pid")
    for (_, a), (_, b) in zip(mpc.iterrows(), pid.iterrows()):
        print(f"{int(a.cycle):5d} {a.J:7.2f} {a.accuracy:7.1f} {a.fatigue:10.4f}   | "
              f"{b.J:6.2f} {b.accuracy:7.1f} {b.fatigue:10.4f}")
    print(f"mean J: MPC {horizon_cost(mpc)['J']:.2f}, PID hybrid (STUDY_OPTIMA) "
          f"{horizon_cost(pid)['J']:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--cycles", type=int, default=10)
    parser.add_argument("--qp-solver", choices=("qrqp", "osqp"), default="qrqp")
    parser.add_argument("--skip-loop", action="store_true")
    args = parser.parse_args(argv)
    solve_times(args.horizons, args.ticks, args.qp_solver)
    if not args.skip_loop:
        closed_loop(args.cycles)
    return 0


if __name__ == "__main__":
    sys.exit(main())
