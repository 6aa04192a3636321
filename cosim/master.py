"""A fixed-step FMI 2.0 co-simulation master over fmpy (it holds no physics).

Usage::

    with Master(system, base_step=1e-3, inputs={"ankle.torque_ext": 0.0}) as m:
        df = m.run(2.0)                  # pandas.DataFrame: time, <component>.<variable> ...
        write_csv(df, "run.csv")         # plain headers, units in run.units.json

    # a long run, streamed to the same file format without keeping the table in memory
    with Master(system, base_step=1e-3) as m, CsvWriter("run.csv", m.units()) as writer:
        m.run(600.0, sink=writer.append)

    # stepped by the caller: read outputs and set inputs between macro steps
    with Master(system, base_step=1e-3, inputs={"muscle.pulse_width": 0.0}) as m:
        with m.session() as s:
            while s.t < 2.0:
                theta = s.value("ankle.theta")
                s.set_input("muscle.pulse_width", 200.0 if theta < -0.2 else 0.0)
                s.step()

Schedule
    Macro steps of ``base_step``; component ``c`` has communication step ``H_c = multiples[c] *
    base_step`` (default multiple 1) and steps at every master time ``t = k * base_step`` with
    ``k`` a multiple of ``multiples[c]``, over ``[t, t + H_c]``. Unconnected inputs given by
    ``inputs=`` are evaluated at ``t`` (``float`` or ``callable(t)``) and held over that step.

Exchange
    Each component's outputs are read once after its step (``latest``) and *published* to the
    exchange table (``current``) when the master time reaches the end of that step, so the table
    at time ``t`` holds every component's outputs at its last communication point ``<= t``.

    * Jacobi: every due component takes its inputs from the table as it was at the start of the
      macro step; the components are independent within a macro step.
    * Gauss-Seidel: the due components step one after the other in ``order`` (default: the order
      of ``system.components``); each takes its inputs from the latest outputs, including those
      produced earlier in the same macro step (for a slower component: its newest step).

    Direct feedthrough (``ModelStructure/Outputs`` dependencies, FMI's default "every input"
    when undeclared) is resolved at each communication point before anything steps: the due
    components with outputs that depend directly on driven inputs are visited in topological
    order; each gets its inputs set, and its feedthrough outputs read and published at once. A
    sampled controller therefore acts on the plant's state at the sampling instant, with no
    extra step of delay, as in the monolithic reference. A cycle of direct dependencies (an
    algebraic loop) is refused by :meth:`Master.check`.

    Per FMU and step there is one batched ``fmi2SetReal`` (all driven inputs), one ``fmi2DoStep``
    and one batched ``fmi2GetReal`` after it (connected outputs and recorded variables); for an
    FMU with direct feedthrough that read is split in two: the feedthrough outputs right after
    the set, the others after the step. Under Gauss-Seidel an FMU with direct feedthrough and a
    multiple of 1 is set a second time, just before its step, when components stepped before it
    have produced newer values. Value reference lists are computed once, and the calls are bound
    once per run (:mod:`cosim.fmi_calls`): by default straight to the FMU library through ctypes
    with their argument arrays built once, or (``calls="fmpy"``, and whenever an
    ``fmi_call_logger`` is given) through fmpy's wrappers; the same calls with the same values.

Initialisation
    Each FMU: ``fmi2Instantiate``, ``fmi2SetupExperiment`` (start 0), enter initialisation
    mode, one ``fmi2SetReal`` of the bound parameters, exit initialisation mode. Then the outputs
    are read and propagated through the connections ``init_passes`` times (default 2: enough
    when no output depends on an input through more than one FMU with direct feedthrough).

Stepping
    :meth:`Master.session` instantiates and initialises the FMUs and returns a
    :class:`Session`, which makes one macro step per :meth:`Session.step` with the same calls
    in the same order as :meth:`Master.run` (bit for bit the same rows); between steps the
    caller reads the recorded variables at the current time and replaces the values of
    unconnected inputs (:class:`Session` says exactly when they act).

Recording
    Every ``record_interval`` (a multiple of ``base_step``), from the exchange table after the
    feedthrough pass at that time; the default records every output. The rows are kept and
    returned as one table, or, given a ``sink``, handed to it in chunks of ``chunk_rows`` rows
    and not kept (:meth:`Master.run`).

Non-finite values
    Before each ``fmi2SetReal`` the connected values (outputs of other FMUs) are checked (one
    sum over the batch, and one by one only if that sum is not finite): a NaN or infinity ends
    the run with :class:`~cosim.errors.NonFiniteError` naming the instance and output that
    produced it and the time, instead of a failure of the FMU it drives. Values of ``inputs=``
    are passed on as given, and recorded outputs that drive nothing are not checked.

Ctrl-C
    pythonfmu FMUs run their Python code in the master's interpreter, so a ``KeyboardInterrupt``
    raised there by the default SIGINT handler would surface as a failed FMI call (fmi2Error or
    fmi2Fatal). In the main thread, while Python's own handler (or another Python callable) is
    installed, :meth:`Master.run` holds SIGINT back: its handler only notes the signal, the
    master delivers it to the previous handler between macro steps (normally raising
    ``KeyboardInterrupt`` in the master's own code) after the instances are freed as usual, and
    a :class:`~cosim.errors.CosimError` that happens while a SIGINT is pending gives way to it.
    A second SIGINT while one is pending is delivered at once (an FMU may be stuck in a step).

Errors and resources
    The wiring is checked before anything is extracted or instantiated
    (:func:`cosim.wiring.check`, :class:`~cosim.errors.WiringError`). A failing FMI call
    (fmpy's ``FMICallException``: discard, error or fatal) ends the run with
    :class:`~cosim.errors.CosimError` naming the instance, the time, the function and the FMU's
    log. :meth:`Master.run` always frees every instance before returning or raising, after
    ``fmi2Terminate`` unless the instance returned fmi2Error or fmi2Fatal. An instance that
    returned fmi2Fatal is not freed: FMI 2.0 forbids any further call, and pythonfmu 0.7 would
    release its Python objects twice. The FMUs
    are extracted once per master into one temporary directory, removed by :meth:`Master.close`
    (or on leaving ``with``).
"""
from __future__ import annotations

import math
import os
import signal
import sys
import tempfile
import threading
import warnings
from collections import deque
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Callable, Iterable, Literal, Mapping, Sequence, Union, cast, overload

import pandas as pd

from cosim.errors import CosimError, NonFiniteError, WiringError, status_label
from cosim.fmi_calls import CALL_PATHS, UNBOUND, CallPath, StepCalls, bind_step_calls
from cosim.interface import Interface
from cosim.results import CsvWriter, read_csv, write_csv
from cosim.ssp import System, read_ssd
from cosim.wiring import check as check_wiring
from cosim.wiring import split_name, wiring_problems

__all__ = ["Master", "Session", "ALGORITHMS", "CHUNK_ROWS", "write_csv", "read_csv", "CsvWriter"]

ALGORITHMS = ("jacobi", "gauss-seidel")
CHUNK_ROWS = 2000
"""Default number of rows per chunk handed to the ``sink`` of :meth:`Master.run`."""
InputValue = Union[float, Callable[[float], float]]
CallLogger = Callable[[str, str], None]
Progress = Callable[[float], None]
Sink = Callable[[pd.DataFrame], object]
_GRID_TOL = 1e-9
_DISCARD = 2
_FATAL = 4


def _grid_count(value: float, step: float, what: str) -> int:
    """``value / step`` as an integer; ``ValueError`` if ``value`` is not on the grid."""
    n = round(value / step)
    if abs(n * step - value) > _GRID_TOL * max(1.0, abs(value)):
        raise ValueError(f"{what} = {value!r} is not a multiple of base_step = {step!r}")
    return int(n)


def _as_function(value: InputValue, name: str) -> Callable[[float], float]:
    if callable(value):
        return value
    if isinstance(value, Real) and not isinstance(value, bool):
        constant = float(value)
        return lambda t: constant
    raise ValueError(f"inputs['{name}'] must be a number or a callable(t) -> float, "
                     f"got {value!r}")


def _topological(nodes: Sequence["_Slot"],
                 after: Mapping[str, set[str]]) -> list["_Slot"] | None:
    """Kahn's order of ``nodes`` with ``after[n]`` the names that must precede ``n``; None on
    a cycle."""
    order: list[_Slot] = []
    done: set[str] = set()
    while len(order) < len(nodes):
        ready = [n for n in nodes if n.name not in done and after[n.name] <= done]
        if not ready:
            return None
        for n in ready:
            order.append(n)
            done.add(n.name)
    return order


class _DeferredSigint:
    """Context manager holding SIGINT back while FMU code may run (see the module docstring).

    Python runs signal handlers in the main thread at the next bytecode, which during a step is
    the FMU's Python code; a handler that only sets :attr:`pending` raises nothing there.
    """

    def __init__(self) -> None:
        self.pending = False
        self._previous: Callable[[int, FrameType | None], Any] | None = None

    def __enter__(self) -> "_DeferredSigint":
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            # SIG_IGN and SIG_DFL raise nothing inside FMU code: leave them alone
            if callable(previous):
                self._previous = previous
                signal.signal(signal.SIGINT, self._note)
        return self

    def _note(self, signum: int, frame: FrameType | None) -> None:
        if self.pending and self._previous is not None:
            self._previous(signum, frame)  # a second Ctrl-C: do not wait for a stuck step
        self.pending = True

    def deliver(self) -> None:
        """Hand a pending SIGINT to the previous handler (normally: raise KeyboardInterrupt)."""
        if self.pending and self._previous is not None:
            self.pending = False
            self._previous(signal.SIGINT, None)

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._previous is None:
            return
        signal.signal(signal.SIGINT, self._previous)
        # a SIGINT noted during the freeing, or the cause of an FMU's failure: it comes first
        if exc_type is None or issubclass(exc_type, CosimError):
            self.deliver()


class _Recorder:
    """The recorded rows: kept for one table, or handed to a sink in chunks and dropped."""

    def __init__(self, frame: Callable[[list[int], list[list[float]], int], pd.DataFrame],
                 sink: Sink | None, chunk_rows: int):
        self.frame = frame
        self.sink = sink
        self.chunk_rows = chunk_rows
        self.steps: list[int] = []
        self.rows: list[list[float]] = []
        self.start = 0  # index of the first kept row in the whole table

    def add(self, k: int, row: list[float]) -> None:
        self.steps.append(k)
        self.rows.append(row)
        if self.sink is not None and len(self.rows) >= self.chunk_rows:
            self.flush()

    def flush(self) -> None:
        if self.sink is not None and self.rows:
            self.sink(self.frame(self.steps, self.rows, self.start))
            self.start += len(self.rows)
            self.steps, self.rows = [], []

    def table(self) -> pd.DataFrame | None:
        return None if self.sink is not None else self.frame(self.steps, self.rows, 0)


@dataclass
class _Slot:
    """One component at run time: its schedule, value references, values and FMU instance."""

    name: str
    interface: Interface
    multiple: int
    step: float
    param_vrs: list[int]
    param_values: list[float]
    out_vrs: list[int] = field(default_factory=list)
    out_index: dict[str, int] = field(default_factory=dict)
    out_names: list[str] = field(default_factory=list)
    in_vrs: list[int] = field(default_factory=list)
    in_names: list[str] = field(default_factory=list)
    links: list[tuple["_Slot", int]] = field(default_factory=list)
    ft_index: list[int] = field(default_factory=list)
    ft_vrs: list[int] = field(default_factory=list)
    state_index: list[int] = field(default_factory=list)
    state_vrs: list[int] = field(default_factory=list)
    externals: list[Callable[[float], float]] = field(default_factory=list)
    latest: list[float] = field(default_factory=list)
    current: list[float] = field(default_factory=list)
    log: deque = field(default_factory=deque)
    # fmpy.fmi2.FMU2Slave once loaded, None before and after; fmpy ships no type information
    # (no py.typed), so mypy would see FMU2Slave as Any anyway.
    slave: Any = None
    calls: StepCalls = UNBOUND  # the step loop's FMI calls, bound once instantiated
    callbacks: object = None
    instantiated: bool = False
    ready: bool = False
    failed: bool = False
    fatal: bool = False

    def output_slot(self, variable: str) -> int:
        """Index of ``variable`` in the batched read, adding it on first use."""
        if variable not in self.out_index:
            self.out_index[variable] = len(self.out_vrs)
            self.out_vrs.append(self.interface.variables[variable].value_reference)
            self.out_names.append(variable)
        return self.out_index[variable]

    def input_values(self, t: float, latest: bool) -> list[float]:
        """Values for the batched ``fmi2SetReal``: connected inputs, then external ones."""
        if latest:
            values = [src.latest[i] for src, i in self.links]
        else:
            values = [src.current[i] for src, i in self.links]
        if self.externals:  # most components have none: skip building an empty generator
            values.extend([float(f(t)) for f in self.externals])
        return values


class Master:
    """Fixed-step Jacobi / Gauss-Seidel co-simulation of a :class:`~cosim.ssp.System`.

    Parameters
    ----------
    system
        The system, or the path of an ``.ssd`` to read it from.
    base_step
        Macro step [s].
    multiples
        ``{component: m}``: the component's communication step is ``m * base_step`` (default 1).
    algorithm
        ``"jacobi"`` or ``"gauss-seidel"``.
    order
        Gauss-Seidel order, every component once; default the order of ``system.components``.
    record
        Variables to record, ``"<component>.<variable>"``; default every output.
    record_interval
        Spacing of the recorded rows [s], a multiple of ``base_step``; default ``base_step``.
    inputs
        Values of unconnected inputs, ``{"<component>.<input>": float | callable(t) -> float}``,
        applied before each step of that component.
    init_passes
        Output-to-input propagations at initialisation (see module docstring).
    log_capacity
        Log lines kept per FMU instance (the newest; older ones are dropped).
    fmi_call_logger
        ``callable(instance, message)`` receiving every FMI call fmpy makes (for debugging); the
        step loop's calls then go through fmpy (``calls="fmpy"``), which logs them.
    feedthrough
        Resolve direct feedthrough at each communication point (default). ``False`` reads every
        output only after ``fmi2DoStep``, as libcosim's fixed-step algorithm does (tested,
        ``tests/integration/test_libcosim.py``): an output that depends directly on an input
        then reaches the components it drives one communication step later. It exists to
        compare with those masters step for step.
    calls
        How the step loop makes its FMI calls (:mod:`cosim.fmi_calls`): ``"direct"``, the
        FMU library's functions through ctypes with argument arrays built once (the default,
        the faster), or ``"fmpy"``, fmpy's wrappers (the default with an ``fmi_call_logger``).
        The same calls with the same values: the results are bit for bit the same.

    Attributes
    ----------
    interfaces
        ``{component: Interface}`` read from the model descriptions by :meth:`check`.
    record
        The recorded variables (columns of :meth:`run` after ``time``).
    logs
        ``{component: [log line, ...]}`` of the last run, kept after the instances are freed.

    Raises
    ------
    WiringError
        From :meth:`check`, before anything is instantiated.
    ValueError
        For a bad step, algorithm, interval or input value.
    """

    def __init__(self, system: System | str | Path, base_step: float,
                 multiples: Mapping[str, int] | None = None,
                 algorithm: Literal["jacobi", "gauss-seidel"] = "jacobi",
                 order: Sequence[str] | None = None, record: Sequence[str] | None = None,
                 record_interval: float | None = None,
                 inputs: Mapping[str, InputValue] | None = None, *, init_passes: int = 2,
                 log_capacity: int = 1000, fmi_call_logger: CallLogger | None = None,
                 feedthrough: bool = True, calls: CallPath | None = None):
        self.system = system if isinstance(system, System) else read_ssd(system)
        self.base_step = self._positive(base_step, "base_step")
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
        self.algorithm = algorithm
        self.multiples = dict(multiples or {})
        self.order = list(order) if order is not None else None
        self.record_interval = self._positive(
            base_step if record_interval is None else record_interval, "record_interval")
        self._record_every = _grid_count(self.record_interval, self.base_step, "record_interval")
        if self._record_every < 1:
            raise ValueError("record_interval must be at least base_step")
        self.inputs = {k: _as_function(v, k) for k, v in (inputs or {}).items()}
        self.init_passes = int(init_passes)
        self.log_capacity = int(log_capacity)
        self.fmi_call_logger = fmi_call_logger
        self.feedthrough = bool(feedthrough)
        self._call_path(calls, fmi_call_logger)  # refuse a bad choice now, not at run time
        self.calls = calls
        self._requested_record = list(record) if record is not None else None
        self.interfaces: dict[str, Interface] = {}
        self._record_map: list[tuple[_Slot, int]] = []
        self.check()
        self.record = (self._requested_record if self._requested_record is not None
                       else self._all_outputs())
        self._ft_order: list[_Slot] = []
        self._slots()  # refuses an algebraic loop before anything is instantiated
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._unzipped: dict[Path, str] = {}
        self.logs: dict[str, list[str]] = {}
        self._session: Session | None = None

    # -- set-up ---------------------------------------------------------------------------------
    @staticmethod
    def _positive(value: float, name: str) -> float:
        value = float(value)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive finite number of seconds, got {value!r}")
        return value

    @staticmethod
    def _call_path(calls: CallPath | None, logger: CallLogger | None) -> CallPath:
        """The step loop's call path: ``calls``, or by default direct unless calls are logged."""
        if calls is None:
            return "direct" if logger is None else "fmpy"
        if calls not in CALL_PATHS:
            raise ValueError(f"calls must be one of {CALL_PATHS}, got {calls!r}")
        if calls == "direct" and logger is not None:
            raise ValueError('an fmi_call_logger sees only the calls fmpy makes: use calls="fmpy"')
        return calls

    def check(self) -> None:
        """Verify the wiring against the FMUs' model descriptions (nothing is instantiated).

        Raises
        ------
        WiringError
            Listing every problem, one per line (see :mod:`cosim.wiring`).
        """
        self.interfaces = check_wiring(self.system, inputs=self.inputs,
                                       record=self._requested_record or (),
                                       multiples=self.multiples, order=self.order)

    def _all_outputs(self) -> list[str]:
        return [f"{name}.{v.name}" for name in self.system.components
                for v in self.interfaces[name].of_causality("output")]

    @property
    def sequence(self) -> list[str]:
        """Components in stepping order (the Gauss-Seidel order)."""
        return list(self.order) if self.order is not None else list(self.system.components)

    def units(self) -> dict[str, str | None]:
        """``{column: unit}`` of the table :meth:`run` returns (``time`` is in s)."""
        units: dict[str, str | None] = {"time": "s"}
        for qualified in self.record:
            component, variable = split_name(qualified)
            units[qualified] = self.interfaces[component].variables[variable].unit
        return units

    def _slots(self, inputs: Mapping[str, Callable[[float], float]] | None = None
               ) -> list[_Slot]:
        """Fresh run-time slots in stepping order, every value reference list computed once;
        also sets the ``(slot, index)`` of each recorded variable and the feedthrough order.
        ``inputs`` replaces the master's ``inputs`` (a session's)."""
        inputs = self.inputs if inputs is None else inputs
        slots = {}
        for name in self.sequence:
            comp, iface = self.system.components[name], self.interfaces[name]
            m = self.multiples.get(name, 1)
            slots[name] = _Slot(
                name, iface, m, m * self.base_step,
                [iface.variables[p].value_reference for p in comp.parameters],
                [float(v) for v in comp.parameters.values()],
                log=deque(maxlen=self.log_capacity))
        for conn in self.system.connections:
            src, dst = slots[conn.start_component], slots[conn.end_component]
            dst.in_vrs.append(dst.interface.variables[conn.end_connector].value_reference)
            dst.in_names.append(conn.end_connector)
            dst.links.append((src, src.output_slot(conn.start_connector)))
        for qualified, func in inputs.items():
            component, variable = split_name(qualified)
            self._add_external(slots[component], variable, func)
        self._record_map = []
        for qualified in self.record:
            component, variable = split_name(qualified)
            self._record_map.append((slots[component], slots[component].output_slot(variable)))
        for slot in slots.values():
            self._classify(slot)
        self._ft_order = self._feedthrough_order(list(slots.values()))
        return list(slots.values())

    @staticmethod
    def _add_external(slot: _Slot, variable: str, func: Callable[[float], float]) -> None:
        """Drive input ``variable`` of ``slot`` from ``func(t)`` (after its connected inputs)."""
        slot.in_vrs.append(slot.interface.variables[variable].value_reference)
        slot.in_names.append(variable)
        slot.externals.append(func)

    def _classify(self, slot: _Slot) -> None:
        """Split the outputs read from ``slot`` into feedthrough (depending directly on a driven
        input) and the others."""
        slot.ft_index, slot.ft_vrs, slot.state_index, slot.state_vrs = [], [], [], []
        driven = set(slot.in_names)
        for variable, index in slot.out_index.items():
            direct = driven.intersection(slot.interface.direct_inputs(variable))
            if self.feedthrough and direct:
                slot.ft_index.append(index)
                slot.ft_vrs.append(slot.out_vrs[index])
            else:
                slot.state_index.append(index)
                slot.state_vrs.append(slot.out_vrs[index])

    def _feedthrough_order(self, slots: Sequence[_Slot]) -> list[_Slot]:
        """Components with direct feedthrough in the order of the feedthrough pass.

        Each comes after every component whose feedthrough outputs it reads, so that, e.g., the
        actuators are set after the controller has computed its sample. If that graph has a
        cycle, the order falls back to the dependencies that actually pass through
        feedthrough outputs (an input that feeds no feedthrough output can wait), and inputs
        that change after a component was visited are set again before it steps.

        Raises
        ------
        WiringError
            On an algebraic loop (a cycle of direct dependencies), naming its components.
        """
        ft = [s for s in slots if s.ft_index]
        every: dict[str, set[str]] = {s.name: set() for s in ft}
        direct: dict[str, set[str]] = {s.name: set() for s in ft}
        for dst in ft:
            relevant = {n for v, i in dst.out_index.items() if i in dst.ft_index
                        for n in dst.interface.direct_inputs(v)}
            for name, (src, index) in zip(dst.in_names, dst.links):
                if index in src.ft_index and src.name in every and src is not dst:
                    every[dst.name].add(src.name)
                    if name in relevant:
                        direct[dst.name].add(src.name)
        order = _topological(ft, every)
        if order is None:
            order = _topological(ft, direct)
        if order is None:
            done: set[str] = set()
            while True:  # report the components left in cycles
                ready = {n for n, deps in direct.items() if n not in done and deps <= done}
                if not ready:
                    break
                done |= ready
            loop = sorted(n for n in direct if n not in done)
            raise WiringError([f"algebraic loop: direct feedthrough cycles through "
                               f"{', '.join(loop)}; break it with an FMU whose outputs do not "
                               f"depend directly on its inputs"])
        return order

    # -- FMU life cycle ---------------------------------------------------------------------------
    def _unzip_dir(self, fmu: Path) -> str:
        from fmpy import extract

        fmu = fmu.resolve()
        if fmu not in self._unzipped:
            if self._tmp is None:
                self._tmp = tempfile.TemporaryDirectory(prefix="cosim_")
            target = Path(self._tmp.name) / f"{len(self._unzipped)}_{fmu.stem}"
            self._unzipped[fmu] = str(extract(str(fmu), unzipdir=str(target)))
        return self._unzipped[fmu]

    def _error(self, slot: _Slot, t: float, function: str, exc: Exception) -> CosimError:
        status = getattr(exc, "status", None)
        slot.failed = status != _DISCARD  # after a discarded step fmi2Terminate is still allowed
        slot.fatal = status is not None and status >= _FATAL
        detail = "" if status is not None else f"{type(exc).__name__}: {exc}"
        return CosimError(slot.name, t, getattr(exc, "function", None) or function, status,
                          list(slot.log), detail)

    def _call(self, slot: _Slot, t: float, function: str, method: Callable, *args, **kwargs):
        """Call an FMI function of ``slot``; any failure becomes a :class:`CosimError`."""
        try:
            return method(*args, **kwargs)
        except Exception as exc:  # FMICallException, or fmpy's plain Exception on load
            raise self._error(slot, t, function, exc) from exc

    def _make_callbacks(self, slot: _Slot):
        from fmpy.fmi2 import (
            defaultCallbacks,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env, instance, status, category, message):
            text = message.decode("utf-8", errors="replace") if message else ""
            slot.log.append(f"[{status_label(status)}] {text}")

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        callbacks.allocateMemory = defaultCallbacks.allocateMemory
        callbacks.freeMemory = defaultCallbacks.freeMemory
        return callbacks

    def _load(self, slot: _Slot) -> None:
        from fmpy.fmi2 import FMU2Slave

        iface = slot.interface
        call_logger = None
        if self.fmi_call_logger is not None:
            def call_logger(message: str, name: str = slot.name) -> None:
                # looked up at call time, as before; set (not None) when this def is made
                cast(CallLogger, self.fmi_call_logger)(name, message)
        unzip = self._call(slot, 0.0, "extract", self._unzip_dir, iface.path)
        slot.slave = self._call(slot, 0.0, "load", FMU2Slave, guid=iface.guid,
                                unzipDirectory=unzip, modelIdentifier=iface.model_identifier,
                                instanceName=slot.name, fmiCallLogger=call_logger)
        slot.callbacks = self._make_callbacks(slot)
        self._call(slot, 0.0, "fmi2Instantiate", slot.slave.instantiate,
                   False, slot.callbacks, True)
        slot.instantiated = True
        slot.calls = self._call(slot, 0.0, "bind", bind_step_calls, slot.slave,
                                self._call_path(self.calls, self.fmi_call_logger), slot.step,
                                slot.in_vrs, slot.out_vrs, slot.ft_vrs, slot.state_vrs)

    def _initialize(self, slot: _Slot) -> None:
        s = slot.slave
        self._call(slot, 0.0, "fmi2SetupExperiment", s.setupExperiment, None, 0.0)
        self._call(slot, 0.0, "fmi2EnterInitializationMode", s.enterInitializationMode)
        if slot.param_vrs:
            self._call(slot, 0.0, "fmi2SetReal", s.setReal, slot.param_vrs, slot.param_values)
        self._call(slot, 0.0, "fmi2ExitInitializationMode", s.exitInitializationMode)
        slot.ready = True

    @staticmethod
    def _release(slot: _Slot) -> None:
        s = slot.slave
        if not slot.instantiated:
            s.freeLibrary()
            return
        if slot.fatal:
            # FMI 2.0 allows no further call after fmi2Fatal. pythonfmu 0.7 also releases its
            # Python objects when it reports a Python exception as fatal and releases them again
            # in fmi2FreeInstance: freeing would corrupt the host's heap (seen as a later crash
            # in the garbage collector). The instance is left allocated instead.
            return
        if slot.ready and not slot.failed:
            try:
                s.terminate()
            except Exception as exc:
                warnings.warn(f"cosim: fmi2Terminate of '{slot.name}' failed: {exc}",
                              RuntimeWarning, stacklevel=3)
        s.freeInstance()

    def _free(self, slots: Sequence[_Slot]) -> None:
        """Terminate healthy instances and free all of them; never raises."""
        for slot in reversed(slots):
            if slot.slave is None:
                continue
            try:
                self._release(slot)
            except Exception as exc:  # cleanup must not mask the run's own error
                warnings.warn(f"cosim: freeing FMU instance '{slot.name}' failed: {exc}",
                              RuntimeWarning, stacklevel=2)
            finally:
                slot.slave = None
                slot.calls = UNBOUND
                self.logs[slot.name] = list(slot.log)

    # -- exchange and stepping --------------------------------------------------------------------
    # The loop's FMI calls go through slot.calls (bound once per run, cosim.fmi_calls); each
    # method converts a failure with its own try, which costs nothing when nothing fails.
    def _read(self, slot: _Slot, t: float) -> None:
        if slot.out_vrs:
            try:
                slot.latest = slot.calls.get_outputs()
            except Exception as exc:
                raise self._error(slot, t, "fmi2GetReal", exc) from exc

    def _write(self, slot: _Slot, t: float, values: list[float]) -> None:
        if slot.in_vrs:
            if slot.links:
                self._check_finite(slot, t, values)
            try:
                slot.calls.set_inputs(values)
            except Exception as exc:
                raise self._error(slot, t, "fmi2SetReal", exc) from exc

    @staticmethod
    def _check_finite(slot: _Slot, t: float, values: list[float]) -> None:
        """Refuse a non-finite connected value before it is set: the FMU it drives would only
        discard its step, and the error would blame that FMU instead of the producer."""
        linked = values[:len(slot.links)] if slot.externals else values  # externals come last
        # One C-level sum instead of a test per value: a NaN or an infinity makes the sum
        # non-finite (a finite sum can overflow too: then the values are looked at one by one).
        if math.isfinite(sum(linked)):
            return
        for i, value in enumerate(linked):
            if not math.isfinite(value):
                src, index = slot.links[i]
                raise NonFiniteError(src.name, src.out_names[index], float(value), t,
                                     f"{slot.name}.{slot.in_names[i]}", list(src.log))

    def _initial_exchange(self, slots: Sequence[_Slot]) -> None:
        for slot in slots:
            self._read(slot, 0.0)
        for _ in range(self.init_passes):
            for slot in slots:
                self._write(slot, 0.0, slot.input_values(0.0, latest=True))
            for slot in slots:
                self._read(slot, 0.0)
        for slot in slots:
            slot.current = slot.latest

    def _advance(self, slot: _Slot, t: float, values: list[float] | None) -> None:
        """Step ``slot`` (setting ``values`` first unless None) and read its outputs.

        Feedthrough outputs keep the values of the feedthrough pass: read now they would mix the
        new state with the inputs of the step that just ended, and for a sampled controller
        (Gauss-Seidel reads the newest values) they would leak the next sample early. They are
        refreshed at the component's next communication point.
        """
        if values is not None:
            self._write(slot, t, values)
        try:
            slot.calls.do_step(t)
        except Exception as exc:
            raise self._error(slot, t, "fmi2DoStep", exc) from exc
        if not slot.ft_index:
            self._read(slot, t)
        elif slot.state_vrs:  # only the outputs that do not depend directly on inputs
            try:
                values = slot.calls.get_state()
            except Exception as exc:
                raise self._error(slot, t, "fmi2GetReal", exc) from exc
            slot.latest = list(slot.latest)
            for index, value in zip(slot.state_index, values):
                slot.latest[index] = value

    def _feedthrough_pass(self, k: int) -> dict[str, list[float]]:
        """Set the inputs of the due feedthrough components in order and publish their
        feedthrough outputs at once; return ``{component: input values set}``."""
        t = k * self.base_step
        latest = self.algorithm == "gauss-seidel"
        done: dict[str, list[float]] = {}
        for slot in self._ft_order:
            if k % slot.multiple:
                continue
            values = slot.input_values(t, latest)
            self._write(slot, t, values)
            try:
                outputs = slot.calls.get_feedthrough()
            except Exception as exc:
                raise self._error(slot, t, "fmi2GetReal", exc) from exc
            slot.latest, slot.current = list(slot.latest), list(slot.current)
            for index, value in zip(slot.ft_index, outputs):
                slot.latest[index] = slot.current[index] = value
            done[slot.name] = values
        return done

    def _macro_step(self, slots: Sequence[_Slot], k: int,
                    already_set: Mapping[str, list[float]]) -> None:
        """Step every due component.

        A component set in the feedthrough pass is set again only if its inputs changed since
        (Jacobi: a source visited after it; Gauss-Seidel: newer outputs of components stepped
        before it). A sampled component (multiple > 1) keeps the inputs of its sample: its
        published commands were computed from them, and its state must advance on the same.
        """
        t = k * self.base_step
        latest = self.algorithm == "gauss-seidel"
        for slot in slots:
            if k % slot.multiple:
                continue
            before = already_set.get(slot.name)
            if before is not None and slot.multiple > 1:
                self._advance(slot, t, None)
                continue
            values = slot.input_values(t, latest)
            self._advance(slot, t, None if values == before else values)
        for slot in slots:
            if (k + 1) % slot.multiple == 0:
                slot.current = slot.latest

    def _row(self) -> list[float]:
        return [slot.current[i] for slot, i in self._record_map]

    @overload
    def run(self, t_end: float, progress: Progress | None = None, *, sink: None = None,
            chunk_rows: int = CHUNK_ROWS) -> pd.DataFrame: ...

    @overload
    def run(self, t_end: float, progress: Progress | None = None, *, sink: Sink,
            chunk_rows: int = CHUNK_ROWS) -> None: ...

    def run(self, t_end: float, progress: Progress | None = None, *, sink: Sink | None = None,
            chunk_rows: int = CHUNK_ROWS) -> pd.DataFrame | None:
        """Instantiate, initialise and co-simulate from 0 to ``t_end``, then free the FMUs.

        Parameters
        ----------
        t_end
            End time [s], a multiple of ``base_step``.
        progress
            Called with the simulation time after every recorded row (for a progress bar).
        sink
            ``callable(chunk)``, e.g. :meth:`cosim.results.CsvWriter.append`: receives the
            recorded rows as DataFrames of at most ``chunk_rows`` rows, in order, each with the
            columns and ``attrs["units"]`` of the table returned without a sink and the row
            numbers of that table as index (``pandas.concat`` of the chunks is that table, value
            for value). The last chunk is handed over before the instances are freed; the rows
            of an unfinished chunk are dropped when the run fails or is interrupted. Without a
            sink every row is kept in memory.
        chunk_rows
            Rows per chunk handed to ``sink`` (>= 1).

        Returns
        -------
        pandas.DataFrame or None
            Without a sink: ``time`` and one column per recorded variable, a row every
            ``record_interval``; ``attrs["units"]`` is :meth:`units`. With a sink: None.

        Raises
        ------
        CosimError
            When an FMI call fails (:class:`~cosim.errors.NonFiniteError` when an FMU output
            to be passed on is not finite); every instance is freed first.
        KeyboardInterrupt
            On Ctrl-C (see the module docstring), after every instance is freed as usual.
        """
        n_steps = _grid_count(float(t_end), self.base_step, "t_end")
        if n_steps < 0:
            raise ValueError(f"t_end must be >= 0, got {t_end!r}")
        if int(chunk_rows) < 1:
            raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows!r}")
        self._refuse_if_session_open("run")
        slots = self._slots()
        recorder = _Recorder(self._frame, sink, int(chunk_rows))
        with _DeferredSigint() as sigint:
            try:
                self._start(slots, sigint)
                self._simulate(slots, n_steps, recorder, progress, sigint)
                recorder.flush()
            finally:
                self._free(slots)
        return recorder.table()

    def _start(self, slots: Sequence[_Slot], sigint: _DeferredSigint) -> None:
        """Instantiate and initialise ``slots`` (a pending SIGINT is delivered after each) and
        propagate the initial outputs."""
        for slot in slots:
            self._load(slot)
            self._initialize(slot)
            sigint.deliver()
        self._initial_exchange(slots)

    def _refuse_if_session_open(self, what: str) -> None:
        # a run or a second session would rebuild the slots, feedthrough order and record map
        # the open session steps with
        if self._session is not None and not self._session.closed:
            raise RuntimeError(f"cannot {what}: a session of this master is open (leave its "
                               f"'with' block or call Session.close() first)")

    def session(self, inputs: Mapping[str, InputValue] | None = None) -> "Session":
        """Instantiate and initialise the FMUs for stepping one macro step at a time.

        The session is at t = 0 on return; :meth:`Session.step` advances it, and the values
        of the recorded variables can be read and the external inputs changed between steps
        (see :class:`Session`). Stepped to ``t_end`` with the same inputs it produces the rows
        :meth:`run` records, bit for bit. One session per master at a time; :meth:`run` is
        refused while it is open.

        Parameters
        ----------
        inputs
            Unconnected inputs for this session, added to (or replacing the values of) the
            master's ``inputs``: ``{"<component>.<input>": float | callable(t) -> float}``.

        Returns
        -------
        Session
            A context manager: leaving ``with`` (or :meth:`Session.close`) frees the instances.

        Raises
        ------
        WiringError
            An input that does not exist, is not an input or is driven by a connection.
        CosimError
            When instantiation or initialisation fails (every instance is freed first).
        RuntimeError
            When another session of this master is open.
        """
        self._refuse_if_session_open("open a session")
        merged = dict(self.inputs)
        merged.update({k: _as_function(v, k) for k, v in (inputs or {}).items()})
        self._check_inputs(merged)
        self._session = Session(self, merged)
        return self._session

    def _check_inputs(self, inputs: Iterable[str]) -> None:
        """Refuse external inputs that are unknown, not inputs, or already driven."""
        problems = wiring_problems(self.system, self.interfaces, inputs=list(inputs),
                                   multiples=self.multiples, order=self.order)
        if problems:
            raise WiringError(problems)

    def _simulate(self, slots: Sequence[_Slot], n_steps: int, recorder: _Recorder,
                  progress: Progress | None, sigint: _DeferredSigint) -> None:
        """The macro steps 0 .. ``n_steps`` of initialised ``slots``, recording into
        ``recorder``; a pending SIGINT is delivered before each."""
        for k in range(n_steps + 1):
            sigint.deliver()
            already_set = self._feedthrough_pass(k)
            if k % self._record_every == 0:
                recorder.add(k, self._row())
                if progress is not None:
                    progress(k * self.base_step)
            if k < n_steps:
                self._macro_step(slots, k, already_set)

    def _frame(self, steps: list[int], rows: list[list[float]], start: int = 0) -> pd.DataFrame:
        """Table of ``rows`` recorded at macro steps ``steps``; row index from ``start``."""
        df = pd.DataFrame(rows, columns=self.record)
        if start:
            df.index = pd.RangeIndex(start, start + len(rows))
        df.insert(0, "time", [k * self.base_step for k in steps])
        df.attrs["units"] = self.units()
        return df

    # -- resources --------------------------------------------------------------------------------
    def close(self) -> None:
        """Remove the extracted FMUs (the instances are already freed after each run; an open
        session is closed first).

        pythonfmu FMUs append their ``resources`` folder to the host's ``sys.path`` when
        loaded; those entries point into the removed folder and are dropped too.
        """
        if self._session is not None:
            self._session.close()
        if self._tmp is not None:
            roots = {self._tmp.name, str(Path(self._tmp.name).resolve())}
            sys.path[:] = [p for p in sys.path
                           if not any(str(p) == r or str(p).startswith(r + os.sep) for r in roots)]
            self._tmp.cleanup()
            self._tmp = None
        self._unzipped.clear()

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Session:
    """A co-simulation stepped by its caller, one macro step at a time (:meth:`Master.session`).

    Time
        After ``k`` steps the session is at ``t = k * base_step`` (:attr:`t`, the same float
        :meth:`Master.run` computes). :meth:`step` runs the macro step ``[t, t + base_step]``
        exactly as :meth:`Master.run` does: the feedthrough pass at ``t``, then every due
        component steps (Jacobi or Gauss-Seidel, multi-rate) with its inputs held over its step.
    Values
        :meth:`value` and :meth:`values` are the recorded variables (``Master(record=...)``,
        default every output) at ``t``, from the exchange table after the feedthrough pass at
        ``t``: the row :meth:`Master.run` records at ``t``. The pass is made when first needed
        (a read or a step) and made again, from the table as it was before it, when an input
        changed since, so the values always agree with the inputs set now.
    Inputs
        :meth:`set_input` replaces the value of an unconnected input (a number, or a
        ``callable(t)`` as in ``inputs=``). It is evaluated at ``t`` and held over the next
        step, as ``inputs=`` values are: setting ``u`` at ``t = k h`` before each step is
        :meth:`Master.run` with an input ``f`` that has ``f(k h) = u`` (bit for bit,
        ``tests/cosim/test_cosim_session.py``). An input the master does not drive yet is
        checked (it must exist and be unconnected), then driven from the next step on, its
        outputs' direct feedthrough taken into account; before that the FMU used its start
        value.
    Ctrl-C and errors
        In the main thread SIGINT is held back during each call and delivered between macro
        steps (see the module docstring). An error (:class:`~cosim.errors.CosimError`) or an
        interrupt inside a call frees every instance, as :meth:`Master.run` does, and closes
        the session before the exception reaches the caller.

    A session is not thread-safe: a caller that steps it from several threads holds a lock.
    """

    def __init__(self, master: Master, inputs: Mapping[str, Callable[[float], float]]):
        self._master = master
        self._inputs = dict(inputs)
        self._slots = master._slots(self._inputs)
        self._by_name = {slot.name: slot for slot in self._slots}
        self._externals = {name: self._external_slot(name) for name in self._inputs}
        self._recorded = dict(zip(master.record, master._record_map))
        self._k = 0
        self._passed: dict[str, list[float]] | None = None  # the feedthrough pass at k, if made
        self._before_pass: list[tuple[list[float], list[float]]] = []
        self.closed = False
        self._guarded(lambda sigint: master._start(self._slots, sigint))

    def _external_slot(self, name: str) -> tuple[_Slot, int]:
        """The slot an external input belongs to and its index in ``slot.externals`` (which
        come after the connected inputs)."""
        component, variable = split_name(name)
        slot = self._by_name[component]
        return slot, slot.in_names.index(variable) - len(slot.links)

    # -- state ----------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulation time [s]: ``steps * base_step``."""
        return self._k * self._master.base_step

    @property
    def steps(self) -> int:
        """Macro steps made so far."""
        return self._k

    @property
    def inputs(self) -> tuple[str, ...]:
        """The unconnected inputs the session drives, ``"<component>.<input>"``."""
        return tuple(self._inputs)

    @property
    def record(self) -> list[str]:
        """The variables :meth:`value` reads (the master's ``record``)."""
        return list(self._master.record)

    # -- stepping -------------------------------------------------------------------------------
    def step(self, n: int = 1) -> float:
        """Make ``n`` macro steps (default one); return the new :attr:`t`.

        Raises
        ------
        CosimError
            When an FMI call fails; the session is closed first.
        KeyboardInterrupt
            On Ctrl-C, delivered between macro steps; the session is closed first.
        """
        if isinstance(n, bool) or int(n) != n or n < 0:
            raise ValueError(f"n must be a whole number of steps >= 0, got {n!r}")
        self._require_open()
        if n:
            self._guarded(lambda sigint: self._run_steps(int(n), sigint))
        return self.t

    def advance_to(self, t: float) -> int:
        """Step to the last grid time ``k * base_step <= t`` (never backwards); return the
        number of steps made (0 when ``t`` is not ahead of the next grid time)."""
        h = self._master.base_step
        ratio = float(t) / h
        if not math.isfinite(ratio):
            raise ValueError(f"t must be a finite time [s], got {t!r}")
        target = math.floor(ratio + _GRID_TOL * max(1.0, abs(ratio)))
        n = max(0, target - self._k)
        self.step(n)
        return n

    def _run_steps(self, n: int, sigint: _DeferredSigint) -> None:
        master = self._master
        for _ in range(n):
            sigint.deliver()
            master._macro_step(self._slots, self._k, self._pass())
            self._k += 1
            self._passed, self._before_pass = None, []

    def _pass(self) -> dict[str, list[float]]:
        """The feedthrough pass at the current step, made once per step and set of inputs."""
        if self._passed is None:
            if self._before_pass:  # again after an input changed: from the table before it
                for slot, (latest, current) in zip(self._slots, self._before_pass):
                    slot.latest, slot.current = latest, current
            else:  # the exchange replaces these lists and never changes them in place
                self._before_pass = [(slot.latest, slot.current) for slot in self._slots]
            self._passed = self._master._feedthrough_pass(self._k)
        return self._passed

    # -- values and inputs ----------------------------------------------------------------------
    def value(self, name: str) -> float:
        """The recorded variable ``name`` (``"<component>.<variable>"``) at :attr:`t`."""
        if name not in self._recorded:
            raise ValueError(f"'{name}' is not recorded by this master (record: "
                             f"{', '.join(self._master.record)})")
        self._ensure_pass()
        slot, index = self._recorded[name]
        return slot.current[index]

    def values(self) -> dict[str, float]:
        """``{variable: value}`` of every recorded variable at :attr:`t`, in ``record`` order
        (the row :meth:`Master.run` records at :attr:`t`, without ``time``)."""
        self._ensure_pass()
        return {name: slot.current[index] for name, (slot, index) in self._recorded.items()}

    def set_input(self, name: str, value: InputValue) -> None:
        """Drive the unconnected input ``name`` from ``value`` (a number, or ``callable(t)``)
        from the current time on (see the class docstring).

        Raises
        ------
        WiringError
            ``name`` is not an input of a component, or a connection drives it.
        ValueError
            ``value`` is neither a number nor a callable.
        """
        self._require_open()
        func = _as_function(value, name)
        if name in self._externals:
            slot, index = self._externals[name]
            slot.externals[index] = func
        else:
            self._master._check_inputs([*self._inputs, name])
            self._drive(name, func)
        self._inputs[name] = func
        if self._passed is not None:
            self._passed = None  # the values at t must follow the new input: pass again

    def _drive(self, name: str, func: Callable[[float], float]) -> None:
        """Add an external input to a running component: its batched calls are bound again
        and the feedthrough order recomputed (an algebraic loop is refused, nothing changed)."""
        master = self._master
        component, variable = split_name(name)
        slot = self._by_name[component]
        master._add_external(slot, variable, func)
        master._classify(slot)
        try:
            order = master._feedthrough_order(self._slots)
        except WiringError:
            del slot.in_vrs[-1], slot.in_names[-1], slot.externals[-1]
            master._classify(slot)
            raise
        master._ft_order = order
        slot.calls = master._call(slot, self.t, "bind", bind_step_calls, slot.slave,
                                  master._call_path(master.calls, master.fmi_call_logger),
                                  slot.step, slot.in_vrs, slot.out_vrs, slot.ft_vrs,
                                  slot.state_vrs)
        self._externals[name] = self._external_slot(name)

    # -- resources ------------------------------------------------------------------------------
    def _ensure_pass(self) -> None:
        self._require_open()
        if self._passed is None:
            self._guarded(lambda sigint: self._pass())

    def _require_open(self) -> None:
        if self.closed:
            raise RuntimeError("the session is closed (its FMU instances are freed)")

    def _guarded(self, action: Callable[[_DeferredSigint], object]) -> None:
        """Run ``action`` with SIGINT held back; on any failure or interrupt, close the
        session (free the instances) before the exception reaches the caller."""
        try:
            with _DeferredSigint() as sigint:
                try:
                    action(sigint)
                except BaseException:
                    self.close()  # under the deferral, as Master.run frees
                    raise
        except BaseException:
            self.close()  # a SIGINT delivered on leaving the deferral
            raise

    def close(self) -> None:
        """Terminate and free every instance (idempotent); the master's ``logs`` keep their
        log lines."""
        if not self.closed:
            self.closed = True
            self._master._free(self._slots)

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
