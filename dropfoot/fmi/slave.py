"""A generic FMI 2.0 co-simulation slave over a :class:`~dropfoot.subsystems.Subsystem`.

Each plant FMU script under ``fmus/`` is a three-line subclass naming its subsystem: the adapter
holds no physics. It

* registers every model parameter (start = the default from :mod:`dropfoot.parameters`), every
  input and output, and every internal state as a ``local`` variable (``state.<name>``), so that
  get/set FMU state saves and restores all of it;
* refuses bad parameters in ``exit_initialization_mode``: every problem is logged at fmi2Error
  level naming the parameter and its allowed range, then the call fails (pythonfmu reports any
  Python exception as fmi2Fatal), so no NaN ever reaches an output;
* integrates its states over each communication step with classical RK4 in equal substeps no
  longer than the ``max_substep`` parameter, inputs held constant over the step.
"""
from __future__ import annotations

import math
from types import SimpleNamespace
from typing import ClassVar

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from dropfoot._version import __version__
from dropfoot.backend import MATH
from dropfoot.fmi.integrate import rk4_step, substeps
from dropfoot.parameters import check_ranges
from dropfoot.subsystems import Subsystem

__all__ = ["SubsystemSlave", "STATE_PREFIX", "pin_script_namespace"]

STATE_PREFIX = "state."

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


class SubsystemSlave(Fmi2Slave):
    """Base class of the plant FMUs; subclasses set :attr:`subsystem` and a docstring."""

    subsystem: ClassVar[Subsystem]
    author = "dropfoot developers"
    license = "MIT"
    version = __version__
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=10.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        sub = self.subsystem
        self.description = sub.description
        for par in sub.parameters:
            setattr(self, par.name, float(par.default))
            self.register_variable(Real(par.name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed,
                                        description=f"{par.description}. Source: {par.source}"))
        self._u = [float(sig.start) for sig in sub.inputs]
        for i, sig in enumerate(sub.inputs):
            self.register_variable(
                Real(sig.name, causality=Fmi2Causality.input, description=sig.description,
                     getter=lambda i=i: self._u[i], setter=lambda v, i=i: self._set_input(i, v)),
                nested=False)
        # Outputs may depend directly on inputs (PAM strain on theta, ...): they are evaluated
        # from the current state and inputs when read, and cached until an input or state changes.
        self._y = [float(sig.start) for sig in sub.outputs]
        self._y_stale = False
        for i, sig in enumerate(sub.outputs):
            self.register_variable(
                Real(sig.name, causality=Fmi2Causality.output, description=sig.description,
                     getter=lambda i=i: self._output(i), setter=lambda v: None),
                nested=False)
        self._x = [float(s.start) for s in sub.states]
        for i, sig in enumerate(sub.states):
            self.register_variable(
                Real(STATE_PREFIX + sig.name, causality=Fmi2Causality.local,
                     description=f"Internal state: {sig.description}",
                     getter=lambda i=i: self._x[i], setter=lambda v, i=i: self._set_state(i, v)),
                nested=False)
        self._p: SimpleNamespace | None = None

    # -- helpers -------------------------------------------------------------------------------
    def _set_state(self, index: int, value: float) -> None:
        self._x[index] = float(value)
        self._y_stale = self._p is not None

    def _set_input(self, index: int, value: float) -> None:
        self._u[index] = float(value)
        self._y_stale = self._p is not None

    def _output(self, index: int) -> float:
        if self._y_stale:
            self._y = [float(v) for v in self.subsystem.output(self._x, self._u, self._p, MATH)]
            self._y_stale = False
        return self._y[index]

    def _parameter_values(self) -> dict[str, float]:
        return {par.name: getattr(self, par.name) for par in self.subsystem.parameters}

    def _fail(self, problems: list[str]) -> None:
        for msg in problems:
            self.log(f"{self.instance_name}: {msg}", Fmi2Status.error)
        raise ValueError(f"{self.instance_name}: " + "; ".join(problems))

    # -- FMI ----------------------------------------------------------------------------------
    def exit_initialization_mode(self):
        values = self._parameter_values()
        problems = check_ranges(self.subsystem.parameters, values)
        if not problems:
            params = SimpleNamespace(**values)
            problems = self.subsystem.consistency(params, MATH)
        if problems:
            self._fail(problems)
        self._p = params
        self._x = [float(v) for v in self.subsystem.initial_state(self._p)]
        self._y_stale = True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._p is None:
            self._fail(["do_step called before exit_initialization_mode"])
        sub, p, u = self.subsystem, self._p, list(self._u)
        bad_inputs = [f"input '{s.name}' = {v!r} is not finite" for s, v in zip(sub.inputs, u)
                      if not math.isfinite(v)]
        if bad_inputs:
            for msg in bad_inputs:
                self.log(f"{self.instance_name} at t = {current_time:g} s: {msg}", Fmi2Status.error)
            return False
        n = substeps(step_size, p.max_substep)
        dt = step_size / n

        def rhs(x):
            return sub.derivatives(x, u, p, MATH)

        x = self._x
        for _ in range(n):
            x = sub.project(rk4_step(rhs, x, dt), p)
        if not all(math.isfinite(v) for v in x):
            self.log(f"{self.instance_name} at t = {current_time:g} s: state became non-finite "
                     f"{x}; reduce max_substep or the communication step", Fmi2Status.error)
            return False
        self._x = x
        self._y_stale = True
        return True
