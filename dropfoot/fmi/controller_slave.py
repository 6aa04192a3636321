"""FMU adapter of the controllers (:mod:`dropfoot.control.laws`): a sampled, zero-order-hold
controller.

Samples are taken at the instants ``t_k = k * sample_period`` (``k`` an integer; a time within
:data:`~dropfoot.model.timegrid.SAMPLE_TOLERANCE`, a fraction of the period, of ``t_k`` is that
instant, so 25 steps of 0.001 s summed still hit it). Sample ``k`` computes its commands
(:func:`~dropfoot.control.laws.controller_sample` over ``[t_k, t_k + sample_period)``) from the
inputs set at ``t_k`` and the PID state left by sample ``k - 1``, and advances the PID state by
one sample period.

What a master sees (``docs/cosimulation.md``):

* a master that resolves direct feedthrough (``cosim.Master``), at any step that divides the
  sample period: at ``t_k`` the commands of sample ``k`` from the inputs of ``t_k``, held until
  ``t_k+1``;
* a master that reads outputs only after ``fmi2DoStep`` (libcosim), at a step ``h`` smaller than
  the sample period: the commands of sample ``k`` from the inputs it set at ``t_k``, from
  ``t_k + h`` to ``t_k+1``; over ``[t_k, t_k + h)`` it sees the feedthrough value at ``t_k``
  computed from the inputs it set at ``t_k - h`` (one step old);
* a master that reads only after the step and steps at exactly the sample period sees, after
  the step to ``t_k+1``, sample ``k + 1`` computed from the inputs of ``t_k``: it should step the
  controller faster than it samples (the exported SSP steps every FMU at the base step).

How:

* **Outputs when read.** At a sample instant whose sample has not been taken yet, the commands
  are computed from the inputs currently set and the current PID state (direct feedthrough, as
  declared in ``ModelStructure``). At any other time the held commands of the last sample taken
  are returned (before the first sample: the output start values).
* **fmi2DoStep(t, h).** Takes, in order, every sample whose instant lies in ``[t, t + h)`` and
  has not been taken, each with the inputs currently set (inputs held over the step), and holds
  the commands of the last one.

Why: recomputing the commands after ``fmi2DoStep`` from the inputs of the step just ended and a
PID state already advanced over them (this adapter's first design) loses the derivative term,
counts the integral twice and publishes the command a sample late; libcosim then differed from
our master by 28 deg over two cycles (0.16 deg now, ``docs/other-tools.md``).

The PID state, the held commands, the FMU time and the index of the last sample taken are all
``state.*`` locals, so get/set FMU state (rollback) restores them.
"""
from __future__ import annotations

from typing import ClassVar

from dropfoot.control.laws import (
    ControllerSpec,
    controller_consistency,
    controller_sample,
)
from dropfoot.control.pid import PidState
from dropfoot.fmi.slave import TableSlave
from dropfoot.model.timegrid import first_sample_from, sample_at

__all__ = ["ControllerSlave"]

_INTEGRAL, _PREVIOUS, _HAS_PREVIOUS, _TIME, _LAST, _HELD = 0, 1, 2, 3, 4, 5
"""Indices into the state vector (``ControllerSpec.states``); the held commands are the last
four, in the order of the outputs."""


class ControllerSlave(TableSlave):
    """Base of the controller FMUs; subclasses set :attr:`spec` to a ControllerSpec."""

    spec: ClassVar[ControllerSpec]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._start_time = 0.0

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start_time = float(start_time or 0.0)

    def _consistency(self, p):
        return controller_consistency(p)

    def _initial_state(self, p):
        held = [float(s.start) for s in self.spec.outputs]
        last = first_sample_from(self._start_time, p.sample_period) - 1
        return [0.0, 0.0, 0.0, self._start_time, float(last)] + held

    @staticmethod
    def _pid_of(x) -> PidState:
        return PidState(x[_INTEGRAL], x[_PREVIOUS] if x[_HAS_PREVIOUS] else None)

    def _take_sample(self, pid: PidState) -> tuple[list[float], PidState]:
        """Commands of a sample from the inputs currently set, in the order of the outputs, and
        the PID state after it."""
        theta, _theta_dot, cycle_time, _pressure = self._u
        commands, pid = controller_sample(self.spec.law, self._p, pid, theta, cycle_time,
                                          self._p.sample_period)
        return [commands.pulse_width, commands.valve_inflate, commands.valve_exhaust,
                commands.theta_ref], pid

    def _compute_outputs(self):
        x = self._x
        k = sample_at(x[_TIME], self._p.sample_period)
        if k is not None and k > x[_LAST]:  # a sample instant, sample not taken: feedthrough
            return self._take_sample(self._pid_of(x))[0]
        return x[_HELD:]

    def _advance(self, current_time, step_size):
        x, period = list(self._x), self._p.sample_period
        first = max(first_sample_from(current_time, period), int(x[_LAST]) + 1)
        pid = self._pid_of(x)
        for k in range(first, first_sample_from(current_time + step_size, period)):
            x[_HELD:], pid = self._take_sample(pid)
            x[_LAST] = float(k)
        has_previous = pid.previous_error is not None
        x[_INTEGRAL] = pid.integral
        x[_PREVIOUS] = pid.previous_error if has_previous else 0.0
        x[_HAS_PREVIOUS] = 1.0 if has_previous else 0.0
        # The master's time, not a sum of steps (as the gait environment).
        x[_TIME] = current_time + step_size
        return x
