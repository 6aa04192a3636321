"""FMU adapter of the controllers (:mod:`dropfoot.controllers`): a sampled, zero-order-hold
controller whose outputs are right under any FMI master and any communication step that divides
``sample_period``.

Samples are taken at the instants ``t_k = k * sample_period`` (``k`` an integer; a time within
:data:`SAMPLE_TOLERANCE` of ``t_k`` is that instant, so ``t = 25 * 0.001`` summed step by step
still hits it). Sample ``k`` computes its commands (:func:`~dropfoot.controllers.controller_sample`
over ``[t_k, t_k + sample_period)``) from the inputs set at ``t_k`` and the PID state left by
sample ``k - 1``, and advances the PID state by one sample period.

* **Outputs when read.** At a sample instant whose sample has not been taken yet, the commands
  are computed from the inputs currently set and the current PID state (direct feedthrough, as
  declared in ``ModelStructure``): a master that resolves feedthrough (``cosim.Master``) sets the
  inputs of ``t_k``, reads the commands of sample ``k`` and only then steps. At any other time
  the held commands of the last sample taken are returned (before the first sample: the output
  start values).
* **fmi2DoStep(t, h).** Takes, in order, every sample whose instant lies in ``[t, t + h)`` and
  has not been taken, each with the inputs currently set (inputs held over the step), and holds
  the commands of the last one.

Why: a master without feedthrough resolution (libcosim, OMSimulator's fixed-step master) reads
outputs only after ``fmi2DoStep``. Recomputing the commands then, from the inputs of the step
that has just ended and a PID state already advanced over them, loses the derivative term,
counts the integral twice and publishes the command a whole sample late. Held commands are what
a sampled controller really outputs: stepped at any ``h`` dividing the sample period, sample
``k`` is taken in the step that starts at ``t_k``, from the inputs of ``t_k``, with exactly the
arithmetic of 25 ms steps; for ``h`` below the sample period, read after that step its commands
are those a feedthrough-resolving master reads before it, and they hold until ``t_k+1``. (A
master without feedthrough that steps at exactly the sample period reads, after the step to
``t_k+1``, the feedthrough value of sample ``k + 1`` from the inputs it set at ``t_k``: such a
master should step the controller faster than it samples.)

The PID state, the held commands, the FMU time and the index of the last sample taken are all
``state.*`` locals, so get/set FMU state (rollback) restores them.
"""
from __future__ import annotations

import math
from typing import ClassVar

from dropfoot.control import PidState
from dropfoot.controllers import ControllerSpec, controller_consistency, controller_sample
from dropfoot.fmi.slave import TableSlave

__all__ = ["ControllerSlave", "SAMPLE_TOLERANCE", "sample_at", "first_sample_from"]

SAMPLE_TOLERANCE = 1e-9
"""A time within this of ``k * sample_period`` [s] is that sample instant (round-off of masters
that sum their steps; the gait environment reports cycle times to the same nanosecond)."""

_INTEGRAL, _PREVIOUS, _HAS_PREVIOUS, _TIME, _LAST, _HELD = 0, 1, 2, 3, 4, 5
"""Indices into the state vector (``ControllerSpec.states``); the held commands are the last
four, in the order of the outputs."""


def sample_at(time: float, period: float) -> int | None:
    """Index ``k`` of the sample instant ``time`` is (within :data:`SAMPLE_TOLERANCE`), or None."""
    k = round(time / period)
    return k if abs(time - k * period) <= SAMPLE_TOLERANCE else None


def first_sample_from(time: float, period: float) -> int:
    """Index of the first sample instant at or after ``time`` (an instant within
    :data:`SAMPLE_TOLERANCE` before ``time`` counts as at it).

    The samples of a step ``[t, t + h)`` are ``range(first_sample_from(t), first_sample_from(t +
    h))``: an instant at the step's end belongs to the next step.
    """
    return math.ceil((time - SAMPLE_TOLERANCE) / period)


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

    def _take_sample(self, pid: PidState):
        """Commands of a sample from the inputs currently set, and the PID state after it."""
        theta, _theta_dot, cycle_time, _pressure = self._u
        return controller_sample(self.spec.law, self._p, pid, theta, cycle_time,
                                 self._p.sample_period)

    def _compute_outputs(self):
        x = self._x
        k = sample_at(x[_TIME], self._p.sample_period)
        if k is not None and k > x[_LAST]:  # a sample instant, sample not taken: feedthrough
            commands, _ = self._take_sample(self._pid_of(x))
            return [commands.pulse_width, commands.valve_inflate, commands.valve_exhaust,
                    commands.theta_ref]
        return x[_HELD:]

    def _advance(self, current_time, step_size):
        x, period = list(self._x), self._p.sample_period
        first = max(first_sample_from(current_time, period), int(x[_LAST]) + 1)
        pid = self._pid_of(x)
        for k in range(first, first_sample_from(current_time + step_size, period)):
            commands, pid = self._take_sample(pid)
            x[_LAST] = float(k)
            x[_HELD:] = [commands.pulse_width, commands.valve_inflate, commands.valve_exhaust,
                         commands.theta_ref]
        has_previous = pid.previous_error is not None
        x[_INTEGRAL] = pid.integral
        x[_PREVIOUS] = pid.previous_error if has_previous else 0.0
        x[_HAS_PREVIOUS] = 1.0 if has_previous else 0.0
        # The master's time, not a sum of steps (as the gait environment).
        x[_TIME] = current_time + step_size
        return x
