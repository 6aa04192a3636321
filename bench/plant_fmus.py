"""Benchmark: cost of stepping each plant FMU, and of the monolithic reference (not a test).

Usage::

    .venv/bin/python bench/plant_fmus.py [--seconds 5] [--step 0.001]
        [--integrators generated python]

Prints, per FMU, the wall time to simulate ``--seconds`` of the exercise scenario used by the
tests at communication step ``--step``, the real-time factor (simulated / wall time) and the
microseconds per ``fmi2DoStep`` (fmpy's set, step and get included), once per kind of FMU in
``--integrators``: ``generated`` (the plant FMUs as built, their RK4 substeps in the generated C
library) and ``python`` (built without it: the pure-Python substeps); then the same for the
reference subsystem solved by scipy.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fmu_harness import Driven, scenario  # noqa: E402

from dropfoot.fmi.build import build_all  # noqa: E402
from dropfoot.model.subsystems import SUBSYSTEMS  # noqa: E402
from dropfoot.sim.reference import simulate_subsystem  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated time per run [s]")
    parser.add_argument("--step", type=float, default=1e-3, help="communication step [s]")
    parser.add_argument("--integrators", nargs="+", choices=("generated", "python"),
                        default=["generated", "python"],
                        help="plant FMUs with their generated integrators, without, or both")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folders = {kind: Path(tmp, kind) for kind in args.integrators}
        for kind, folder in folders.items():
            build_all(folder, generated_integrators=kind == "generated")
        print(f"{'subsystem':<10} {'engine':<14} {'wall [s]':>9} {'x real time':>12} "
              f"{'us/step':>9}")
        for name, sub in SUBSYSTEMS.items():
            t, u = scenario(name, args.seconds, args.step)
            inputs = [s.name for s in sub.inputs]
            outputs = [s.name for s in sub.outputs]
            for kind, folder in folders.items():
                fmu = Driven(folder / f"{name}.fmu").initialize()
                start = time.perf_counter()
                fmu.run(u, inputs, outputs, args.step)
                wall = time.perf_counter() - start
                fmu.close()
                print(f"{name:<10} {'fmu, ' + kind:<14} {wall:9.3f} "
                      f"{args.seconds / wall:12.1f} {wall / len(u) * 1e6:9.1f}")
            start = time.perf_counter()
            simulate_subsystem(sub, t, u, rtol=1e-8, atol=1e-8)
            wall = time.perf_counter() - start
            print(f"{name:<10} {'reference':<14} {wall:9.3f} {args.seconds / wall:12.1f} "
                  f"{wall / len(u) * 1e6:9.1f}")


if __name__ == "__main__":
    main()
