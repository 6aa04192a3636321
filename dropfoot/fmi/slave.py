"""Generic FMI 2.0 co-simulation slaves: the FMU scripts under ``fmus/`` are thin subclasses.

:class:`TableSlave` holds what every FMU of the project shares. It

* registers every parameter of the FMU's table (start = the default from
  :mod:`dropfoot.model.parameters`), every input and output, and every internal state as a ``local``
  variable (``state.<name>``), so that get/set FMU state saves and restores all of it;
* evaluates outputs from the current state and inputs when they are read (direct feedthrough,
  declared in ``ModelStructure``), cached until an input or a state changes;
* refuses bad parameters in ``exit_initialization_mode``: every problem is logged at fmi2Error
  level naming the parameter and its allowed range, then the call fails (pythonfmu reports any
  Python exception as fmi2Fatal), so no NaN ever reaches an output;
* discards a step (fmi2Discard, with a logged reason) whose inputs are not finite, or that a
  KeyboardInterrupt of the host (Ctrl-C) cut short (logged as a warning: no model failure).

:class:`SubsystemSlave` integrates a continuous :class:`~dropfoot.model.subsystems.Subsystem` with
classical RK4 in equal substeps no longer than its ``max_substep`` parameter, inputs held over
the communication step. The substeps run in the FMU's generated integrator library when it has
one that loads (:mod:`dropfoot.fmi.rk4_library`; the same numbers), else in Python
(:func:`dropfoot.model.rk4.integrate`); which one is logged once at initialisation. The gait
environment and the controllers have slaves of their own in :mod:`dropfoot.fmi.gait_slave` and
:mod:`dropfoot.fmi.controller_slave`.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any, ClassVar, Sequence

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.enums import Fmi2Status

from dropfoot._version import __version__
from dropfoot.fmi.integrate import substeps
from dropfoot.fmi.rk4_library import GeneratedIntegrator, library_member, library_path
from dropfoot.model.backend import MATH
from dropfoot.model.parameters import check_ranges
from dropfoot.model.rk4 import integrate
from dropfoot.model.subsystems import Subsystem

__all__ = ["TableSlave", "SubsystemSlave", "STATE_PREFIX", "pin_script_namespace",
           "START_VALUES_FILE", "read_start_values"]

STATE_PREFIX = "state."

START_VALUES_FILE = "start_values.json"
"""``resources/start_values.json``: ``{"parameters": {name: value}}``, the start values an FMU
built from a parameter set (``dropfoot build --params``) carries in place of the table
defaults; its modelDescription declares the same values."""


def read_start_values(resources: str | Path | None, parameters: Sequence[Any]) -> dict[str, float]:
    """The start values of ``resources/start_values.json`` (empty when there is none).

    Raises
    ------
    ValueError
        A name that is not one of ``parameters``, or a value that is not a number: the FMU
        would otherwise run on values its modelDescription does not declare.
    """
    if resources is None:
        return {}
    path = Path(resources) / START_VALUES_FILE
    if not path.is_file():
        return {}
    given = json.loads(path.read_text(encoding="utf-8")).get("parameters", {})
    known = {p.name for p in parameters}
    unknown = sorted(set(given) - known)
    if unknown:
        raise ValueError(f"{path}: unknown parameter(s) {', '.join(unknown)}")
    return {name: float(value) for name, value in given.items()}

_SCRIPT_NAMESPACES: list[dict] = []


def pin_script_namespace(namespace: dict) -> None:
    """Hold one more reference to an FMU script's module namespace; call with ``globals()``.

    pythonfmu 0.7's binary finds the slave class by re-executing the script inside the module's
    ``__dict__`` at every ``fmi2Instantiate`` and then releases that borrowed dict with
    ``Py_DECREF``. A script with no functions of its own (ours: a subclass naming its subsystem)
    holds too few references to survive that, and the second instance segfaults. The call runs at
    import and again at every re-execution, adding exactly the reference that is released.
    """
    _SCRIPT_NAMESPACES.append(namespace)


class TableSlave(Fmi2Slave):
    """Base of every FMU of the project; see the module docstring.

    Subclasses provide :attr:`spec` (an object with ``description``, ``parameters``, ``inputs``,
    ``outputs`` and ``states``) and implement :meth:`_initial_state`, :meth:`_compute_outputs` and
    :meth:`_advance`.
    """

    spec: ClassVar[Any]
    author = "dropfoot developers"
    license = "MIT"
    version = __version__
    # The DefaultExperiment is written by dropfoot.fmi.build (one gait cycle, the FMU's step).

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        spec = self.spec
        self.description = spec.description
        # An FMU built from a parameter set starts from the set's values (the ones its
        # modelDescription declares), every other parameter from the table default.
        starts = read_start_values(kwargs.get("resources"), spec.parameters)
        for par in spec.parameters:
            setattr(self, par.name, starts.get(par.name, float(par.default)))
            # A dotted name (the MPC's model.muscle.tau_fat) is one attribute, not a path
            accessors = {} if "." not in par.name else {
                "getter": lambda n=par.name: getattr(self, n),
                "setter": lambda v, n=par.name: setattr(self, n, v)}
            self.register_variable(Real(par.name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed,
                                        description=f"{par.description}. Source: {par.source}",
                                        **accessors), nested=False)
        self._u = [float(sig.start) for sig in spec.inputs]
        for i, sig in enumerate(spec.inputs):
            self.register_variable(
                Real(sig.name, causality=Fmi2Causality.input, description=sig.description,
                     getter=lambda i=i: self._u[i], setter=lambda v, i=i: self._set_input(i, v)),
                nested=False)
        self._y = [float(sig.start) for sig in spec.outputs]
        self._y_stale = False
        for i, sig in enumerate(spec.outputs):
            self.register_variable(
                Real(sig.name, causality=Fmi2Causality.output, description=sig.description,
                     getter=lambda i=i: self._output(i), setter=lambda v: None),
                nested=False)
        self._x = [float(s.start) for s in spec.states]
        for i, sig in enumerate(spec.states):
            self.register_variable(
                Real(STATE_PREFIX + sig.name, causality=Fmi2Causality.local,
                     description=f"Internal state: {sig.description}",
                     getter=lambda i=i: self._x[i], setter=lambda v, i=i: self._set_state(i, v)),
                nested=False)
        self._p: SimpleNamespace | None = None

    # -- to implement --------------------------------------------------------------------------
    def _consistency(self, p: SimpleNamespace) -> list[str]:
        """Problems between parameters beyond their single ranges (none by default)."""
        return []

    def _initial_state(self, p: SimpleNamespace) -> list[float]:
        raise NotImplementedError

    def _compute_outputs(self) -> Sequence[float]:
        raise NotImplementedError

    def _advance(self, current_time: float, step_size: float) -> list[float] | str:
        """Return the state at the end of the step, or a message explaining a discard."""
        raise NotImplementedError

    # -- shared machinery ------------------------------------------------------------------------
    def _set_state(self, index: int, value: float) -> None:
        self._x[index] = float(value)
        self._y_stale = self._p is not None

    def _set_input(self, index: int, value: float) -> None:
        self._u[index] = float(value)
        self._y_stale = self._p is not None

    def _output(self, index: int) -> float:
        if self._y_stale:
            self._y = [float(v) for v in self._compute_outputs()]
            self._y_stale = False
        return self._y[index]

    def _fail(self, problems: list[str]) -> None:
        for msg in problems:
            self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)
        raise ValueError(f"{self.instance_name}: " + "; ".join(problems))

    def _discard(self, current_time: float, message: str) -> bool:
        self.log(f"{self.instance_name} at t = {current_time:g} s: {message}", Fmi2Status.error)
        return False

    def _interrupted(self, current_time: float) -> bool:
        """Refuse a step cut short by Ctrl-C, the state untouched.

        pythonfmu runs this code in the host's interpreter, so the host's KeyboardInterrupt can
        be raised here. It is no model failure: logged as a warning, not an error, and the step
        is discarded rather than failed (pythonfmu would report the exception as fmi2Fatal,
        after which the host may not even free the instance).
        """
        self.log(f"{self.instance_name} at t = {current_time:g} s: interrupted "
                 f"(KeyboardInterrupt in the host); step not taken", Fmi2Status.warning)
        return False

    def exit_initialization_mode(self):
        values = {par.name: getattr(self, par.name) for par in self.spec.parameters}
        problems = check_ranges(self.spec.parameters, values)
        params = SimpleNamespace(**values)
        if not problems:
            problems = self._consistency(params)
        if problems:
            self._fail(problems)
        self._p = params
        self._x = [float(v) for v in self._initial_state(params)]
        self._y_stale = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._p is None:
            self._fail(["do_step called before exit_initialization_mode"])
        for sig, value in zip(self.spec.inputs, self._u):
            if not math.isfinite(value):
                return self._discard(current_time, f"input '{sig.name}' = {value!r} is not finite")
        try:
            result = self._advance(current_time, step_size)
        except KeyboardInterrupt:
            return self._interrupted(current_time)
        if isinstance(result, str):
            return self._discard(current_time, result)
        self._x = result
        self._y_stale = True
        return True


class SubsystemSlave(TableSlave):
    """Base of the plant FMUs; subclasses set :attr:`subsystem`."""

    subsystem: ClassVar[Subsystem]
    _generated: GeneratedIntegrator | None = None
    """The bound generated integrator (set at initialisation), None on the pure-Python path."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "subsystem" in cls.__dict__:
            cls.spec = cls.subsystem

    @property
    def integrator(self) -> str:
        """``"generated"`` when the substeps run in the generated library, else ``"python"``."""
        return "python" if self._generated is None else "generated"

    def _consistency(self, p):
        return self.subsystem.consistency(p, MATH)

    def _initial_state(self, p):
        return self.subsystem.initial_state(p)

    def _compute_outputs(self):
        return self.subsystem.output(self._x, self._u, self._p, MATH)

    def exit_initialization_mode(self):
        super().exit_initialization_mode()
        self._generated = self._bind_generated()

    def _bind_generated(self) -> GeneratedIntegrator | None:
        """The FMU's generated integrator bound to this instance, or None; logged once."""
        sub, name = self.subsystem, self.instance_name
        path = library_path(self.resources, sub)
        if path is None or not path.is_file():
            self.log(f"{name}: RK4 substeps in Python (this FMU carries no generated integrator "
                     f"for this platform)")
            return None
        try:
            generated = GeneratedIntegrator(path, sub, self._p)
        except (OSError, ValueError) as error:
            self.log(f"{name}: generated integrator {library_member(sub)} not used ({error}); RK4 "
                     f"substeps in Python", Fmi2Status.warning)
            return None
        self.log(f"{name}: RK4 substeps in the generated integrator {library_member(sub)}")
        return generated

    def _input_ramp(self, step_size: float) -> tuple[list[float], list[float] | None]:
        """Inputs over the coming step as ``u(τ) = u0 + du·τ`` (τ from the step start).

        Returns ``(u0, du)``; ``du`` is None when every input is held (the default: the master's
        values, zero-order hold). Subclasses extrapolate some inputs by overriding this.
        """
        return list(self._u), None

    def _integrate(self, x: list[float], u0: list[float], du: list[float] | None, dt: float,
                   n: int) -> list[float]:
        """``n`` RK4 substeps of ``dt`` from ``x`` with the inputs ``u0 + du·τ``, the state
        projected onto its invariant set after each substep: in the generated library when it
        is bound, else in Python (the same numbers)."""
        if self._generated is not None:
            try:
                return self._generated(x, u0, du, dt, n)
            except RuntimeError as error:  # casadi's code has no error path; kept as a guard
                self.log(f"{self.instance_name}: {error}; RK4 substeps in Python from now on",
                         Fmi2Status.warning)
                self._generated = None
        return integrate(self.subsystem, x, u0, du, self._p, dt, n)

    def _advance(self, current_time, step_size):
        n = substeps(step_size, self._p.max_substep)
        u0, du = self._input_ramp(step_size)
        x = self._integrate(self._x, u0, du, step_size / n, n)
        if not all(math.isfinite(v) for v in x):
            return (f"state became non-finite {x}; reduce max_substep or the communication "
                    f"step")
        return x
