"""Benchmark: the hybrid closed loop co-simulated, against the monolithic reference (not a test).

Usage::

    .venv/bin/python bench/cosim_hybrid.py [--cycles 60] [--steps 0.5 1 2.5 5] [--profile]
        [--profile-cycles N] [--calls direct|fmpy] [--compare [--repeat 3]]

For each macro step (ms) it runs the whole orthosis (gait, hybrid controller at 40 Hz, muscle,
PAM/valves, ankle) through the fmpy master for ``--cycles`` gait cycles and prints wall time,
real-time factor, the ratio to the monolithic reference's wall time on the same scenario, the
largest ankle-angle difference from the reference, and the CPU time (steadier than wall time
on a machine shared with other jobs). It then names the largest macro step within 0.3 deg of the
reference (the bound of issue 10). ``--profile`` adds where the time goes at 1 ms (cProfile,
grouped).
``--calls`` picks the master's FMI call path (``cosim.fmi_calls``, default ``direct``).

``--compare`` then runs each macro step through both call paths, alternating, ``--repeat``
times each, and prints the best wall and CPU times and their ratio, and whether the two runs
recorded the same doubles. On a shared machine only such side-by-side ratios mean much.
"""
from __future__ import annotations

import argparse
import cProfile
import math
import pstats
import sys
import tempfile
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from cosim import Master
from cosim.fmi_calls import CALL_PATHS
from dropfoot.fmi.build import build_all
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.system.orthosis import controller_multiple, orthosis_system

RECORD = 5e-3
TOLERANCE_DEG = 0.3


@dataclass
class Timed:
    """One co-simulation run: the recorded table, its wall and CPU time [s]."""

    df: pd.DataFrame
    wall: float
    cpu: float


def run_cosim(fmu_dir: Path, cycles: int, h: float, calls: str = "direct") -> Timed:
    system = orthosis_system(fmu_dir, fmu_dir / "controller_hybrid.fmu")
    with Master(system, h, multiples={"controller": controller_multiple(0.025, h)},
                record_interval=RECORD, record=["ankle.theta"], calls=calls) as master:
        wall, cpu = time.perf_counter(), time.process_time()
        df = master.run(cycles * 1.1)
        return Timed(df, time.perf_counter() - wall, time.process_time() - cpu)


def _group(filename: str) -> str:
    """The part of the code a profiled function belongs to."""
    if "/dropfoot/model/" in filename:
        return "model equations (dropfoot.model)"
    if "/dropfoot/" in filename:
        return "FMU adapters and RK4 (dropfoot.fmi, dropfoot.control)"
    if "pythonfmu" in filename:
        return "pythonfmu Python wrapper (get/set_real, ...)"
    if "fmpy" in filename:
        return "fmpy's wrappers of the FMI calls"
    if "/cosim/" in filename:
        return "master (cosim, with its direct ctypes calls)"
    return "other (builtins, numpy, C)"


def _inside_fmus(filename: str, function: str) -> bool:
    """The Python entry points pythonfmu's binary calls for the loop's three FMI calls."""
    return ((filename.endswith("pythonfmu/fmi2slave.py") and function in ("get_real", "set_real"))
            or (filename.endswith("dropfoot/fmi/slave.py") and function == "do_step"))


def profile_groups(fmu_dir: Path, cycles: int, calls: str) -> None:
    profiler = cProfile.Profile()
    profiler.enable()
    run_cosim(fmu_dir, cycles, 1e-3, calls)
    profiler.disable()
    stats = pstats.Stats(profiler)
    groups: dict[str, float] = defaultdict(float)
    inside = 0.0
    for (filename, _, function), (_, _, tottime, cumtime, _) in stats.stats.items():
        groups[_group(filename)] += tottime
        if _inside_fmus(filename, function):
            inside += cumtime
    total = sum(groups.values())
    print(f"\nwhere the time goes at 1 ms, calls={calls} ({cycles} cycles, cProfile self time, "
          f"{total:.2f} s with profiling overhead):")
    for key, value in sorted(groups.items(), key=lambda kv: -kv[1]):
        print(f"  {100 * value / total:5.1f} %  {key}")
    print(f"  inside the FMUs' Python code (set_real, get_real, do_step): "
          f"{100 * inside / total:.1f} %; the rest is the master, the calls into the FMUs, "
          f"loading and recording")


def _bits(df: pd.DataFrame) -> np.ndarray:
    """The table's doubles as integers: equal only if bit for bit equal."""
    return df.to_numpy(dtype=np.float64).view(np.uint64)


def compare_calls(fmu_dir: Path, cycles: int, steps_ms: list[float], repeat: int) -> None:
    """Both call paths at each macro step, alternating: best times, ratio, same results."""
    print(f"\nFMI call paths side by side ({cycles} cycles, best of {repeat}, alternating):")
    print(f"{'macro step':>10} {'fmpy wall':>10} {'direct wall':>12} {'ratio':>6} "
          f"{'fmpy CPU':>9} {'direct CPU':>11} {'ratio':>6}  identical")
    for h_ms in steps_ms:
        runs: dict[str, list[Timed]] = {"fmpy": [], "direct": []}
        for _ in range(repeat):
            for calls, timed in runs.items():
                timed.append(run_cosim(fmu_dir, cycles, h_ms * 1e-3, calls))
        wall = {calls: min(r.wall for r in timed) for calls, timed in runs.items()}
        cpu = {calls: min(r.cpu for r in timed) for calls, timed in runs.items()}
        first = _bits(runs["fmpy"][0].df)
        same = all(np.array_equal(_bits(r.df), first) for timed in runs.values() for r in timed)
        print(f"{h_ms:8.2f} ms {wall['fmpy']:10.2f} {wall['direct']:12.2f} "
              f"{wall['fmpy'] / wall['direct']:6.2f} {cpu['fmpy']:9.2f} {cpu['direct']:11.2f} "
              f"{cpu['fmpy'] / cpu['direct']:6.2f}  {'yes' if same else 'NO'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--steps", type=float, nargs="+", default=[0.5, 1.0, 2.5, 5.0],
                        help="macro steps in ms (each must divide the 25 ms control period)")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--profile-cycles", type=int, default=None,
                        help="cycles profiled (default: a tenth of --cycles, at least 1)")
    parser.add_argument("--calls", choices=CALL_PATHS, default="direct",
                        help="the master's FMI call path for the table and the profile")
    parser.add_argument("--compare", action="store_true",
                        help="time both FMI call paths side by side at each macro step")
    parser.add_argument("--repeat", type=int, default=3, help="runs per call path (--compare)")
    args = parser.parse_args()
    simulated = args.cycles * 1.1
    start, cpu = time.perf_counter(), time.process_time()
    ref = reference_closed_loop("hybrid", args.cycles, output_interval=RECORD)
    ref_wall, ref_cpu = time.perf_counter() - start, time.process_time() - cpu
    print(f"monolithic reference (scipy LSODA, rtol 1e-8): {ref_wall:.2f} s for {simulated:.1f} s "
          f"simulated, {simulated / ref_wall:.1f}x real time (CPU {ref_cpu:.2f} s)")
    print(f"{'macro step':>10} {'wall [s]':>9} {'x real time':>12} {'vs reference':>13} "
          f"{'max |dtheta| [deg]':>19} {'CPU [s]':>8}")
    best = None
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = Path(tmp)
        build_all(fmu_dir)
        for h_ms in sorted(args.steps):
            run = run_cosim(fmu_dir, args.cycles, h_ms * 1e-3, args.calls)
            wall = run.wall
            err = math.degrees(float(np.abs(run.df["ankle.theta"].to_numpy()
                                            - ref["ankle.theta"]).max()))
            print(f"{h_ms:8.2f} ms {wall:9.2f} {simulated / wall:12.1f} {ref_wall / wall:12.2f}x "
                  f"{err:19.3f} {run.cpu:8.2f}")
            if err <= TOLERANCE_DEG:
                best = (h_ms, simulated / wall)
        if best:
            print(f"largest macro step within {TOLERANCE_DEG} deg: {best[0]:g} ms, "
                  f"{best[1]:.1f}x real time")
        else:
            print(f"no macro step tried stays within {TOLERANCE_DEG} deg")
        if args.profile:
            profiled = args.profile_cycles or max(1, args.cycles // 10)
            profile_groups(fmu_dir, profiled, args.calls)
        if args.compare:
            compare_calls(fmu_dir, args.cycles, sorted(args.steps), args.repeat)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
