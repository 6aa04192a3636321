"""FMU adapter of the controllers (:mod:`dropfoot.controllers`).

Outputs are the commands for the sample that starts now, computed from the inputs just set
(direct feedthrough), over a sample of ``sample_period``; ``fmi2DoStep`` advances the PID state
over the actual step, which a master runs at the controller's rate.
"""
from __future__ import annotations

from typing import ClassVar

from dropfoot.control import PidState
from dropfoot.controllers import ControllerSpec, controller_consistency, controller_sample
from dropfoot.fmi.slave import TableSlave

__all__ = ["ControllerSlave"]


class ControllerSlave(TableSlave):
    """Base of the controller FMUs; subclasses set :attr:`spec` to a ControllerSpec."""

    spec: ClassVar[ControllerSpec]

    def _consistency(self, p):
        return controller_consistency(p)

    def _initial_state(self, p):
        return [0.0, 0.0, 0.0]

    def _pid(self) -> PidState:
        integral, previous, has_previous = self._x
        return PidState(integral, previous if has_previous else None)

    def _sample(self, period: float):
        theta, _theta_dot, cycle_time, _pressure = self._u
        return controller_sample(self.spec.law, self._p, self._pid(), theta, cycle_time, period)

    def _compute_outputs(self):
        commands, _ = self._sample(self._p.sample_period)
        return [commands.pulse_width, commands.valve_inflate, commands.valve_exhaust,
                commands.theta_ref]

    def _advance(self, current_time, step_size):
        _, pid = self._sample(step_size)
        has_previous = pid.previous_error is not None
        return [pid.integral, pid.previous_error if has_previous else 0.0,
                1.0 if has_previous else 0.0]
