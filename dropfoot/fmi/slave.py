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

__all__ = ["SubsystemSlave", "STATE_PREFIX"]

STATE_PREFIX = "state."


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
        for sig in sub.inputs:
            setattr(self, sig.name, float(sig.start))
            self.register_variable(Real(sig.name, causality=Fmi2Causality.input,
                                        description=sig.description))
        for sig in sub.outputs:
            setattr(self, sig.name, float(sig.start))
            self.register_variable(Real(sig.name, causality=Fmi2Causality.output,
                                        description=sig.description))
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

    def _parameter_values(self) -> dict[str, float]:
        return {par.name: getattr(self, par.name) for par in self.subsystem.parameters}

    def _inputs(self) -> list[float]:
        return [getattr(self, sig.name) for sig in self.subsystem.inputs]

    def _publish_outputs(self) -> None:
        values = self.subsystem.output(self._x, self._inputs(), self._p, MATH)
        for sig, value in zip(self.subsystem.outputs, values):
            setattr(self, sig.name, float(value))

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
        self._publish_outputs()

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._p is None:
            self._fail(["do_step called before exit_initialization_mode"])
        sub, p, u = self.subsystem, self._p, self._inputs()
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
        self._publish_outputs()
        return True
