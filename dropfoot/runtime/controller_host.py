"""The controller FMU in a process of its own, behind a per-call time budget.

The runtime must survive its controller: an FMU that raises, returns NaN, hangs, segfaults or
aborts. So the FMU is loaded in a child process (``multiprocessing``, spawn context: a fresh
interpreter, no inherited state), and the parent talks to it over a pipe, one request per
control tick:

* ``step(t, inputs)`` sends the four inputs; the child sets them, reads the four outputs (and
  the FMU's other Real outputs, for the run log: an MPC's estimate) and steps the FMU over
  ``[t, t + sample_period)``; the parent waits at most ``budget`` seconds
  (20 ms of the 25 ms period by default).
* No answer within the budget: fault ``overrun``, the child is killed (SIGKILL); the FMU
  cannot finish a call the loop has given up on.
* The child died (a segfault, an abort, an ``os._exit``): fault naming its exit code or
  signal.
* The FMU raised (an FMI call failed): fault with the FMU's message; the child is killed.
* A non-finite output: fault ``non-finite output``, with the raw outputs (for the log); the
  child lives on (the supervisor stops the run anyway).

After any fault but the last, :meth:`ControllerHost.step` returns the fault again at once.

Call semantics: those of our master (:class:`cosim.Master`) for a sampled controller with
direct feedthrough, at the controller's sample instants: at ``t_k`` the master sets the inputs
(``fmi2SetReal``), reads the feedthrough outputs (``fmi2GetReal``, the commands of sample
``k``, :meth:`cosim.Master._feedthrough_pass`), then steps it without setting the inputs again
(``fmi2DoStep(t_k, h)``, :meth:`cosim.Master._macro_step`; a sampled component keeps the
inputs of its sample). The host does the same calls in the same order, so a controller gives
the same commands here as in co-simulation (``tests/runtime/test_controller_host.py``). ``t``
is the controller's time, ``k * sample_period`` from the start of the run, not the wall clock;
the FMU's own time counts from the first call (``t - t_first``; the run's first ticks, while
the IMUs calibrate, call no controller). When ticks were missed (``t`` past the end of the last
step) the FMU is first stepped over the gap with the last inputs held, so its time stays
continuous as FMI requires.

The child ignores SIGINT (a Ctrl-C at the terminal reaches the whole process group: the parent
handles it and stops the child in order) and is killed by the kernel if the parent dies
(Linux ``PR_SET_PDEATHSIG``). The FMU is extracted by the parent into a temporary folder that
:meth:`ControllerHost.close` removes, whatever became of the child.
"""
from __future__ import annotations

import gc
import hashlib
import math
import multiprocessing
import os
import shutil
import signal
import tempfile
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from dropfoot.control.laws import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, HOST_TIMING_INPUTS
from dropfoot.errors import DropfootError
from dropfoot.model.parameters import SAMPLE_PERIOD

__all__ = ["ControllerHost", "ControllerResult", "ControllerHostError", "INPUTS", "OUTPUTS",
           "TIMING_INPUTS", "file_sha256"]

INPUTS = tuple(s.name for s in CONTROLLER_INPUTS)
"""The controller's inputs, in the order they are sent (the controller interface,
docs/interface.md)."""
OUTPUTS = tuple(s.name for s in CONTROLLER_OUTPUTS)
"""The controller's outputs, in the order they are read."""
TIMING_INPUTS = tuple(s.name for s in HOST_TIMING_INPUTS)
"""Inputs beyond the interface that the host sets when the FMU declares them: the age of the
measurement at the tick [s] and how long after its tick the last commands were sent [s]
(device time; a controller that models its loop's latency, the MPC, reads them)."""

_LOG_LINES = 20
"""FMU log lines the child keeps to explain a failure."""


class ControllerHostError(DropfootError, RuntimeError):
    """The controller FMU cannot be hosted: bad parameters, or its process did not start."""


@dataclass(frozen=True)
class ControllerResult:
    """One controller call."""

    outputs: dict[str, float] | None
    """The raw outputs by name (:data:`OUTPUTS`), None when the call failed."""
    fault: str | None
    """Why the call failed or its outputs cannot be used, None when all is well."""
    call_time_s: float
    """Wall time of the call as the parent saw it (send to answer) [s]."""
    reports: dict[str, float] = field(default_factory=dict)
    """The FMU's other Real outputs by name (an MPC's estimate and solve time), for the
    log only: nothing of them reaches a device."""


def file_sha256(path: Path | str) -> str:
    """Hex SHA-256 of a file (the FMU, for the run log)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(code).name
    except ValueError:
        return f"signal {code}"


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        return f"killed by {_signal_name(-code)} (exit code {code})"
    return f"exit code {code}"


class ControllerHost:
    """A controller FMU hosted in its own process (see the module docstring).

    Parameters
    ----------
    fmu_path
        The controller FMU; checked against the controller contract first
        (:func:`dropfoot.system.controller_interface.check_controller`).
    parameters
        Start values by FMU variable name (gait timing, gains...), set in initialisation mode.
    sample_period
        The control period [s]: each call steps the FMU this long. An FMU with a
        ``sample_period`` parameter must sample at this period.
    budget
        Longest wait for one call [s] before the call is an overrun.
    first_call_budget
        The first call's (default ``budget``): it may hold the FMU's own setup, e.g. an MPC
        that builds and compiles its functions there. The runtime makes that call while
        ARMED, when the commands are the safe ones whatever the controller says.
    start_timeout
        Longest wait for the child to load and initialise the FMU [s].
    inject
        Fault injection for hardware-in-the-loop tests (``dropfoot hil --fault``):
        ``(kind, t)`` makes the child misbehave from controller time ``t`` on as a faulty FMU
        would, in the same process: ``raise`` (an exception), ``nan`` (NaN outputs),
        ``sleep`` (past the budget), ``abort`` (``os.abort()``). The FMUs of
        ``tests/runtime/faulty_controllers`` do the same from inside an FMU.

    Raises
    ------
    cosim.errors.WiringError
        The FMU does not meet the controller contract.
    ControllerHostError
        An unknown or non-parameter name in ``parameters``, a value that is not a finite
        number, or a ``sample_period`` that disagrees.

    Attributes
    ----------
    guid, sha256
        The FMU's GUID and the SHA-256 of its file (for the run log).
    """

    def __init__(self, fmu_path: Path | str, parameters: Mapping[str, float] | None = None,
                 sample_period: float = SAMPLE_PERIOD, budget: float = 0.020,
                 start_timeout: float = 60.0,
                 inject: tuple[str, float] | None = None,
                 first_call_budget: float | None = None) -> None:
        from dropfoot.system.controller_interface import check_controller

        self.fmu_path = Path(fmu_path)
        if not sample_period > 0 or not budget > 0:
            raise ControllerHostError(f"sample_period = {sample_period!r} s and budget = "
                                      f"{budget!r} s: allowed > 0")
        self.interface = check_controller(self.fmu_path)
        self.guid = self.interface.guid
        self.sha256 = file_sha256(self.fmu_path)
        self.sample_period = float(sample_period)
        self.budget = float(budget)
        self.first_call_budget = float(budget if first_call_budget is None
                                       else first_call_budget)
        self.start_timeout = float(start_timeout)
        self.parameters = self._checked(dict(parameters or {}))
        declared = {v.name for v in self.interface.of_causality("input") if v.type == "Real"}
        self.timing_inputs = tuple(name for name in TIMING_INPUTS if name in declared)
        """The :data:`TIMING_INPUTS` the FMU declares, sent after the four inputs."""
        self.reports = tuple(v.name for v in self.interface.of_causality("output")
                             if v.name not in OUTPUTS and v.type == "Real")
        """The FMU's other Real outputs, read after the commands (:attr:`ControllerResult.
        reports`)."""
        if inject is not None and inject[0] not in INJECTABLE:
            raise ControllerHostError(f"inject = {inject[0]!r}; allowed "
                                      f"{', '.join(INJECTABLE)}")
        self.inject = inject
        self.fault: str | None = None
        """The fault that stopped the child (latched), None while it runs."""
        self._process: Any = None
        self._conn: Any = None
        self._tmp: str | None = None
        self._time: float | None = None
        self._calls = 0

    def _checked(self, parameters: dict[str, Any]) -> dict[str, float]:
        """The parameters as floats, every name a parameter of the FMU."""
        origin = f"controller FMU {self.fmu_path}"
        known = {v.name for v in self.interface.of_causality("parameter")}
        problems = []
        for name, value in parameters.items():
            if name not in known:
                what = self.interface.variables.get(name)
                kind = f"is an {what.causality}, not a parameter" if what else "is unknown"
                problems.append(f"'{name}' {kind} (parameters: {', '.join(sorted(known))})")
            elif isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not math.isfinite(value):
                problems.append(f"'{name}' = {value!r}: allowed a finite number")
        if "sample_period" in known:
            own = parameters.get("sample_period", self._start_value("sample_period"))
            if own is not None and abs(float(own) - self.sample_period) > 1e-12:
                problems.append(f"'sample_period' = {own!r} s but the runtime samples every "
                                f"{self.sample_period!r} s: build or set the controller for "
                                f"{self.sample_period!r} s")
        if problems:
            raise ControllerHostError(f"{origin}: " + "; ".join(problems))
        return {k: float(v) for k, v in parameters.items()}

    def _start_value(self, name: str) -> float | None:
        from fmpy import read_model_description

        md = read_model_description(str(self.fmu_path))
        start = next((v.start for v in md.modelVariables if v.name == name), None)
        return None if start is None else float(start)

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> None:
        """Extract the FMU, start the child and wait until it has initialised the FMU.

        Raises
        ------
        ControllerHostError
            The child failed to load or initialise the FMU (with the FMU's messages), died,
            or did not answer within ``start_timeout``.
        """
        from fmpy import extract

        if self._process is not None:
            raise ControllerHostError("controller host already started")
        self._tmp = tempfile.mkdtemp(prefix="dropfoot_controller_")
        unzip = extract(str(self.fmu_path), unzipdir=self._tmp)
        variables = self.interface.variables
        setup = {"unzip_dir": unzip, "guid": self.guid,
                 "model_identifier": self.interface.model_identifier,
                 "parameters": [(variables[k].value_reference, v)
                                for k, v in self.parameters.items()],
                 "inputs": [variables[k].value_reference for k in INPUTS + self.timing_inputs],
                 "outputs": [variables[k].value_reference for k in OUTPUTS + self.reports],
                 "sample_period": self.sample_period, "inject": self.inject}
        context = multiprocessing.get_context("spawn")
        parent, child = context.Pipe(duplex=True)
        self._process = context.Process(target=_child_main, args=(child, setup),
                                        name="dropfoot-controller", daemon=True)
        self._process.start()
        child.close()  # only the child holds its end: its death shows as EOF here
        self._conn = parent
        reply = self._receive(self.start_timeout)
        if reply is None or reply[0] != "ready":
            why = self.fault or (reply[1] if reply else "no answer")
            self._kill()
            raise ControllerHostError(f"controller FMU {self.fmu_path} did not start: {why}")
        self._time = 0.0

    def step(self, t: float, inputs: Mapping[str, float]) -> ControllerResult:
        """One controller call at controller time ``t`` [s] (see the module docstring).

        Parameters
        ----------
        t
            ``k * sample_period``: the sample instant, at or after the end of the last step.
        inputs
            ``theta`` [rad], ``theta_dot`` [rad/s], ``cycle_time`` [s], ``pressure`` [Pa]; and
            the :data:`TIMING_INPUTS` (0 where missing), sent if the FMU declares them.

        Returns
        -------
        ControllerResult
            Never raises for what the FMU does; a fault is reported in the result.
        """
        if self.fault is not None:
            return ControllerResult(None, f"controller stopped by an earlier fault: "
                                          f"{self.fault}", 0.0)
        if self._process is None or self._time is None:
            raise ControllerHostError("controller host not started")
        if t < self._time - 1e-6 * self.sample_period:
            raise ValueError(f"controller time {t!r} s is before the end of the last step "
                             f"({self._time!r} s)")
        values = [float(inputs[name]) for name in INPUTS] + [
            float(inputs.get(name, 0.0)) for name in self.timing_inputs]
        started = time.perf_counter()
        try:
            self._conn.send(("step", float(t), values))
        except (OSError, ValueError):
            return self._died(started)
        wait = self.first_call_budget if self._calls == 0 else self.budget
        self._calls += 1
        reply = self._receive(wait)
        elapsed = time.perf_counter() - started
        if reply is None:
            if self.fault is None:  # no answer in time (else: the child died)
                self.fault = f"overrun: no answer within {wait * 1e3:g} ms"
                self._kill()
            return ControllerResult(None, self.fault, elapsed)
        if reply[0] != "ok":
            self.fault = f"exception in the controller: {reply[1]}"
            self._kill()
            return ControllerResult(None, self.fault, elapsed)
        self._time = max(t, self._time) + self.sample_period
        values = [float(v) for v in reply[1]]
        outputs = dict(zip(OUTPUTS, values))
        reports = dict(zip(self.reports, values[len(OUTPUTS):]))
        bad = [f"{k} = {v!r}" for k, v in outputs.items() if not math.isfinite(v)]
        fault = f"non-finite output: {', '.join(bad)}" if bad else None
        return ControllerResult(outputs, fault, elapsed, reports)

    def close(self) -> None:
        """Stop the child (terminating and freeing the FMU when it is healthy) and remove the
        extracted FMU. Safe to call more than once."""
        if self._process is not None and self._process.is_alive():
            try:
                self._conn.send(("close",))
                self._process.join(timeout=2.0)
            except (OSError, ValueError):
                pass
        self._kill()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    @property
    def alive(self) -> bool:
        """True while the child runs and no fault stopped it."""
        return self.fault is None and self._process is not None and self._process.is_alive()

    @property
    def exitcode(self) -> int | None:
        """The child's exit code (negative: the signal that ended it); None while it runs."""
        return None if self._process is None else self._process.exitcode

    @property
    def pid(self) -> int | None:
        """The child's process id (None before :meth:`start`)."""
        return None if self._process is None else self._process.pid

    def __enter__(self) -> "ControllerHost":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the pipe ---------------------------------------------------------------------------
    def _receive(self, timeout: float) -> tuple | None:
        """The child's reply, or None (timeout, or the child died: then :attr:`fault`)."""
        try:
            if not self._conn.poll(timeout):
                return None
            return self._conn.recv()
        except (EOFError, OSError):
            self._died(None)
            return None

    def _died(self, started: float | None) -> ControllerResult:
        self._process.join(timeout=1.0)
        self.fault = f"controller process died: {_describe_exit(self._process.exitcode)}"
        self._kill()
        elapsed = 0.0 if started is None else time.perf_counter() - started
        return ControllerResult(None, self.fault, elapsed)

    def _kill(self) -> None:
        if self._process is not None and self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=5.0)
        if self._conn is not None:
            self._conn.close()
            self._conn = None


# -- the child process ---------------------------------------------------------------------------
def _die_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (no-op elsewhere)."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _child_main(conn: Any, setup: dict[str, Any]) -> None:
    """The child: load the FMU, answer ``step`` requests until ``close`` or EOF."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _die_with_parent()
    log: deque[str] = deque(maxlen=_LOG_LINES)
    try:
        slave, callbacks = _load(setup, log)  # callbacks: alive as long as the instance
    except Exception as exc:  # report, then leave: the parent raises ControllerHostError
        conn.send(("error", _explain(exc, log)))
        return
    # What the FMU has built so far lives as long as the run: out of the collector's sight,
    # a full collection walks only what the calls allocate (with the MPC loaded it walked
    # 27 000 objects, 6 ms on an idle core, inside a 20 ms budget)
    gc.collect()
    gc.freeze()
    conn.send(("ready", None))
    period, in_vrs, out_vrs = setup["sample_period"], setup["inputs"], setup["outputs"]
    inject = setup.get("inject")
    fmu_time = 0.0
    first_call: float | None = None
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if request[0] == "close":
            _release(slave)
            return
        _, t, values = request
        try:
            if inject is not None and t >= inject[1] - 1e-9:
                _misbehave(inject[0])
                if inject[0] == "nan":
                    conn.send(("ok", [math.nan] * len(out_vrs)))
                    continue
            # the FMU's time counts from the first call: the run's first ticks (the IMUs'
            # calibration) are no gap to step over (an MPC took 90-160 ms for those 40 samples)
            first_call = t if first_call is None else first_call
            at = t - first_call
            if at > fmu_time + 1e-6 * period:  # missed ticks: hold the last inputs over them
                slave.doStep(currentCommunicationPoint=fmu_time,
                             communicationStepSize=at - fmu_time)
            slave.setReal(in_vrs, values)
            outputs = slave.getReal(out_vrs)
            slave.doStep(currentCommunicationPoint=at, communicationStepSize=period)
            fmu_time = at + period
        except Exception as exc:
            # Leave the instance as it is: after fmi2Fatal FMI allows no further call, and
            # pythonfmu 0.7 would release its objects twice (see cosim.master). The parent
            # kills this process.
            conn.send(("error", _explain(exc, log)))
            return
        conn.send(("ok", list(outputs)))


INJECTABLE = ("raise", "nan", "sleep", "abort")
"""The faults :class:`ControllerHost` can inject (``inject``)."""


def _misbehave(kind: str) -> None:
    """An injected fault, as a faulty FMU would behave in this process."""
    if kind == "raise":
        raise RuntimeError("injected fault: the controller raised")
    if kind == "sleep":
        time.sleep(3600.0)
    if kind == "abort":
        os.abort()


def _load(setup: dict[str, Any], log: deque[str]) -> tuple[Any, Any]:
    """Instantiate and initialise the FMU: parameters set in initialisation mode, as the
    master does (:meth:`cosim.Master._initialize`)."""
    from fmpy.fmi2 import (
        FMU2Slave,
        defaultCallbacks,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    def logger(env: Any, instance: Any, status: int, category: Any, message: bytes) -> None:
        log.append(message.decode(errors="replace") if isinstance(message, bytes)
                   else str(message))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = defaultCallbacks.allocateMemory
    callbacks.freeMemory = defaultCallbacks.freeMemory
    slave = FMU2Slave(guid=setup["guid"], unzipDirectory=setup["unzip_dir"],
                      modelIdentifier=setup["model_identifier"], instanceName="controller")
    slave.instantiate(callbacks=callbacks, loggingOn=True)
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    if setup["parameters"]:
        vrs, values = zip(*setup["parameters"])
        slave.setReal(list(vrs), list(values))
    slave.exitInitializationMode()
    return slave, callbacks


def _release(slave: Any) -> None:
    try:
        slave.terminate()
        slave.freeInstance()
    except Exception:  # the process ends anyway
        pass


def _explain(exc: BaseException, log: deque[str]) -> str:
    """The exception and the FMU's last log lines (pythonfmu logs a Python traceback there)."""
    lines = [" ".join(line.split()) for line in log if line.strip()]
    text = f"{type(exc).__name__}: {exc}"
    return text + (f"; FMU log: {' | '.join(lines[-5:])}" if lines else "")
