"""Benchmark: the device runtime's timing in hardware-in-the-loop runs (issue 14; not a test).

Usage::

    .venv/bin/python bench/runtime.py [--controllers hybrid fes] [--cycles 45]
                                      [--clock-scale 1.0] [--out DIR]

Each controller runs ``dropfoot hil`` (device-sim and the runtime over pseudo-terminals, the
virtual patient in real time) for ``--cycles`` triggered cycles, one after the other in this
run, and the run logs give, per controller, over every tick of RUN:

* tick lateness (tick start after its deadline) p50 / p99 / max and the missed ticks;
* the controller call (the FMU in its own process, through the pipe) p50 / p99 / max;
* the tick's work (sensor frames in, controller, supervisor, commands out, log row);
* the sensor frame's age at the tick, and the stimulator's round trip (command to
  acknowledgement, through the pysciencemode process and the serial line);
* end-to-end latency from a sensor frame to the stimulator's update: the frame's age at the
  tick plus the tick's work up to the commands (an upper bound: the work includes the log
  row), plus half the stimulator's round trip (its one-way leg; the emulator's 2 ms answer
  delay included, so again an upper bound).

45 cycles are about 2000 ticks (a triggered cycle takes about 45 ticks, 1.1 s). A 10-minute
run (the issue's "no missed tick" aim) is ``--cycles 530 --controllers hybrid``. The load
average is printed: the numbers are wall-clock on whatever else the machine runs.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from dropfoot.runtime.runlog import LOG_FILE, read_events, read_ticks


def _stats(values: np.ndarray, scale: float = 1e3) -> str:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return "n/a"
    return (f"{np.percentile(v, 50) * scale:6.2f} / {np.percentile(v, 99) * scale:6.2f} / "
            f"{v.max() * scale:6.2f}")


def _run(controller: str, cycles: int, clock_scale: float, out: Path,
         limits: Path | None) -> Path:
    log = out / controller
    command = [sys.executable, "-m", "dropfoot", "hil", "--controller", controller,
               "--cycles", str(cycles), "--log", str(log), "--clock-scale", str(clock_scale)]
    command += ["--limits", str(limits)] if limits else []
    subprocess.run(command, stdout=subprocess.DEVNULL)   # a run stopped by a fault is reported
    return log


def _report(controller: str, log: Path) -> None:
    ticks = read_ticks(log / LOG_FILE)
    end = read_events(log / LOG_FILE).query("kind == 'end'")["detail"]
    reasons = end.iloc[-1]["reasons"] if len(end) else ["(no end recorded)"]
    run = ticks[ticks["state"] == "RUN"]
    e2e = (run["sensor_age"] + run["tick_work"] + run["stim_ack_latency"] / 2).to_numpy()
    print(f"\n{controller}: {len(ticks)} ticks ({len(run)} in RUN), "
          f"{int(ticks['missed_ticks'].iloc[-1])} missed; ended: {'; '.join(reasons)}")
    print("  [ms]                        p50 /    p99 /    max")
    print(f"  tick lateness          {_stats(run['lateness'].to_numpy())}")
    print(f"  controller call        {_stats(run['controller_call'].to_numpy())}")
    print(f"  tick work              {_stats(run['tick_work'].to_numpy())}")
    print(f"  sensor frame age       {_stats(run['sensor_age'].to_numpy())}")
    print(f"  stimulator round trip  {_stats(run['stim_ack_latency'].to_numpy())}")
    print(f"  frame -> stimulator    {_stats(e2e)}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--controllers", nargs="+", default=["hybrid", "fes"])
    p.add_argument("--cycles", type=int, default=45)
    p.add_argument("--clock-scale", type=float, default=1.0)
    p.add_argument("--limits", type=Path, default=None,
                   help="the limits file (default: the example's; its 50 ms staleness limit "
                        "stops a run at the first machine stall that long)")
    p.add_argument("--out", type=Path, default=None,
                   help="keep the run logs here (default: a temporary folder)")
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_runtime_"))
    one, five, _ = os.getloadavg()
    print(f"load average {one:.2f} (1 min) {five:.2f} (5 min), {os.cpu_count()} cores; "
          f"{args.cycles} cycles per controller; logs in {out}")
    for controller in args.controllers:
        _report(controller, _run(controller, args.cycles, args.clock_scale, out, args.limits))
    one, five, _ = os.getloadavg()
    print(f"\nload average at the end {one:.2f} (1 min) {five:.2f} (5 min)")


if __name__ == "__main__":
    main()
