"""Benchmark: the hybrid closed loop co-simulated, against the monolithic reference (not a test).

Usage::

    .venv/bin/python bench/cosim_hybrid.py [--cycles 60] [--steps 0.5 1 2.5 5] [--profile]

For each macro step (ms) it runs the whole orthosis (gait, hybrid controller at 40 Hz, muscle,
PAM/valves, ankle) through the fmpy master for ``--cycles`` gait cycles and prints wall time,
real-time factor, the ratio to the monolithic reference's wall time on the same scenario, and the
largest ankle-angle difference from the reference. It then names the largest macro step within
0.5 deg of the reference. ``--profile`` adds where the time goes at 1 ms (cProfile, grouped).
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
from pathlib import Path

import numpy as np

from cosim import Master
from dropfoot.fmi.build import build_all
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.system.orthosis import controller_multiple, orthosis_system

RECORD = 5e-3
TOLERANCE_DEG = 0.5


def run_cosim(fmu_dir: Path, cycles: int, h: float):
    system = orthosis_system(fmu_dir, fmu_dir / "controller_hybrid.fmu")
    with Master(system, h, multiples={"controller": controller_multiple(0.025, h)},
                record_interval=RECORD, record=["ankle.theta"]) as master:
        start = time.perf_counter()
        df = master.run(cycles * 1.1)
        return df, time.perf_counter() - start


def profile_groups(fmu_dir: Path, cycles: int) -> None:
    profiler = cProfile.Profile()
    profiler.enable()
    run_cosim(fmu_dir, cycles, 1e-3)
    profiler.disable()
    stats = pstats.Stats(profiler)
    groups: dict[str, float] = defaultdict(float)
    for (filename, _, _), (_, _, tottime, _, _) in stats.stats.items():
        if "/dropfoot/equations/" in filename or "/dropfoot/subsystems" in filename:
            key = "model equations (dropfoot.model.equations, subsystems)"
        elif "/dropfoot/fmi/" in filename or "/dropfoot/" in filename:
            key = "FMU adapters and RK4 (dropfoot.fmi, controllers, gait)"
        elif "pythonfmu" in filename:
            key = "pythonfmu Python wrapper (get/set_real, ...)"
        elif "fmpy" in filename:
            key = "fmpy ctypes calls"
        elif "/cosim/" in filename:
            key = "master (cosim)"
        else:
            key = "other (builtins, numpy, C)"
        groups[key] += tottime
    total = sum(groups.values())
    print(f"\nwhere the time goes at 1 ms ({cycles} cycles, cProfile self time, "
          f"{total:.2f} s with profiling overhead):")
    for key, value in sorted(groups.items(), key=lambda kv: -kv[1]):
        print(f"  {100 * value / total:5.1f} %  {key}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--steps", type=float, nargs="+", default=[0.5, 1.0, 2.5, 5.0],
                        help="macro steps in ms (each must divide the 25 ms control period)")
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    simulated = args.cycles * 1.1
    start = time.perf_counter()
    ref = reference_closed_loop("hybrid", args.cycles, output_interval=RECORD)
    ref_wall = time.perf_counter() - start
    print(f"monolithic reference (scipy LSODA, rtol 1e-8): {ref_wall:.2f} s for {simulated:.1f} s "
          f"simulated, {simulated / ref_wall:.1f}x real time")
    print(f"{'macro step':>10} {'wall [s]':>9} {'x real time':>12} {'vs reference':>13} "
          f"{'max |dtheta| [deg]':>19}")
    best = None
    with tempfile.TemporaryDirectory() as tmp:
        fmu_dir = Path(tmp)
        build_all(fmu_dir)
        for h_ms in sorted(args.steps):
            df, wall = run_cosim(fmu_dir, args.cycles, h_ms * 1e-3)
            err = math.degrees(float(np.abs(df["ankle.theta"].to_numpy()
                                            - ref["ankle.theta"]).max()))
            print(f"{h_ms:8.2f} ms {wall:9.2f} {simulated / wall:12.1f} {ref_wall / wall:12.2f}x "
                  f"{err:19.3f}")
            if err <= TOLERANCE_DEG:
                best = (h_ms, simulated / wall)
        if best:
            print(f"largest macro step within {TOLERANCE_DEG} deg: {best[0]:g} ms, "
                  f"{best[1]:.1f}x real time")
        else:
            print(f"no macro step tried stays within {TOLERANCE_DEG} deg")
        if args.profile:
            profile_groups(fmu_dir, max(1, args.cycles // 10))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
