"""Run an SSP archive in libcosim, the Open Simulation Platform's C++ master (``libcosimpy``).

:func:`run_libcosim` runs the archive in a **child process** (``python -m cosim.libcosim``) and
returns the recorded variables at every macro step as a DataFrame shaped like
:meth:`cosim.master.Master.run`'s (``time``, ``<component>.<variable>``). A child process,
because libcosim 0.11 ends its process on an FMU failure (an exception escaping a worker thread
aborts; with no workers, teardown after ``fmi2Fatal`` crashes in pythonfmu) and because
pythonfmu adds each FMU's ``resources`` folder to ``sys.path``. The child's ``TMPDIR`` is a
private folder, removed afterwards, since libcosim unpacks the FMUs there and a crash would
leave them behind.

libcosim's fixed-step algorithm (as seen in its source and by experiment, libcosim 0.11.2):

* every FMU steps with the base step (unless an ``osp:StepSizeHint`` says otherwise) and all
  due FMUs step from the same exchanged values (Jacobi);
* outputs are read after ``fmi2DoStep`` only: direct feedthrough is not resolved, so a value
  reaches the FMUs it drives one step later. :class:`cosim.master.Master` with
  ``feedthrough=False`` is the same algorithm (``tests/integration/test_libcosim.py``);
* units are not checked or converted; the step size is taken from the OSP annotation
  ``osp:FixedStepAlgorithm baseStepSize`` (without it libcosim 0.11.2 crashes);
* the slaves' indices are not the order of the ``.ssd``: variables are looked up by name.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import pandas as pd

__all__ = ["LibcosimError", "libcosim_available", "run_libcosim"]


class LibcosimError(RuntimeError):
    """libcosim could not load or run the archive; the message holds its last words."""


def libcosim_available() -> bool:
    """Whether ``libcosimpy`` can be imported in this environment."""
    import importlib.util

    return importlib.util.find_spec("libcosimpy") is not None


def run_libcosim(ssp: Path | str, stop_time: float, record: Sequence[str], *,
                 timeout: float = 600.0) -> pd.DataFrame:
    """Run ``ssp`` in libcosim until ``stop_time`` and return the recorded variables.

    Parameters
    ----------
    ssp
        An ``.ssp`` archive (or folder, or ``.ssd``) that libcosim loads as it is (see
        :func:`cosim.ssp_archive.write_ssp`), with the OSP base-step annotation.
    stop_time
        End time [s]; libcosim ignores the DefaultExperiment's stop time.
    record
        ``"<component>.<variable>"`` Real variables, read after every macro step.
    timeout
        Seconds before the child process is killed.

    Returns
    -------
    pandas.DataFrame
        ``time`` (the step ends, from the first) and one column per recorded variable.

    Raises
    ------
    LibcosimError
        The child failed: libcosimpy missing, the archive refused, a step failed, or a crash.
    """
    with tempfile.TemporaryDirectory(prefix="libcosim_") as tmp:
        out = Path(tmp) / "result.csv"
        env = {**os.environ, "TMPDIR": tmp}
        argv = [sys.executable, "-m", "cosim.libcosim", str(ssp), "--stop", repr(stop_time),
                "--out", str(out), *[arg for name in record for arg in ("--record", name)]]
        try:
            done = subprocess.run(argv, env=env, capture_output=True, text=True,
                                  timeout=timeout)
        except subprocess.TimeoutExpired:
            raise LibcosimError(f"libcosim did not finish {ssp} within {timeout:g} s") from None
        if done.returncode != 0:
            tail = "\n".join((done.stderr or done.stdout).strip().splitlines()[-8:])
            how = (f"exit code {done.returncode}" if done.returncode > 0
                   else f"killed by signal {-done.returncode}")
            raise LibcosimError(f"libcosim failed on {ssp} ({how}):\n{tail}")
        return pd.read_csv(out)


# ---------------------------------------------------------------------- child process
def _simulate(ssp: str, stop_time: float, record: Sequence[str]) -> pd.DataFrame:
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)  # the default logs every call at debug level
    try:
        execution = CosimExecution.from_ssp_file(ssp)
    except AssertionError:  # libcosimpy asserts on a NULL execution
        raise LibcosimError(f"cannot load {ssp}: {get_last_error_message()}") from None
    slaves = {s.name.decode(): s.index for s in execution.slave_infos()}
    lookup: dict[int, list[tuple[str, int]]] = {}
    for qualified in record:
        component, _, variable = qualified.partition(".")
        if component not in slaves:
            raise LibcosimError(f"no component '{component}' in {ssp}")
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(slaves[component])}
        if variable not in refs:
            raise LibcosimError(f"component '{component}' has no variable '{variable}'")
        lookup.setdefault(slaves[component], []).append((qualified, refs[variable]))
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    rows = []
    stop_ns = round(stop_time * 1e9)
    while execution.status().current_time < stop_ns:
        if not execution.step():  # the first call also initialises
            raise LibcosimError(f"step at t = {execution.status().current_time * 1e-9:g} s "
                                f"failed: {get_last_error_message()}")
        row = {"time": execution.status().current_time * 1e-9}
        for index, items in lookup.items():
            values = observer.last_real_values(index, [vr for _, vr in items])
            row.update({name: value for (name, _), value in zip(items, values)})
        rows.append(row)
    return pd.DataFrame(rows, columns=["time", *record])


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m cosim.libcosim SSP --stop T --out CSV --record c.v ...`` (the child)."""
    parser = argparse.ArgumentParser(prog="python -m cosim.libcosim")
    parser.add_argument("ssp")
    parser.add_argument("--stop", type=float, required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--record", action="append", default=[])
    args = parser.parse_args(argv)
    try:
        frame = _simulate(args.ssp, args.stop, args.record)
    except LibcosimError as exc:
        print(f"libcosim: {exc}", file=sys.stderr)
        return 1
    frame.to_csv(args.out, index=False, float_format="%.17g")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
