"""FMU adapter of the MPC (:mod:`dropfoot.control.mpc`): sampled, zero-order hold, with the
semantics of the other controller FMUs (:mod:`dropfoot.fmi.controller_slave`).

Samples are taken at ``t_k = k sample_period``. At a sample instant whose sample has not been
taken, reading an output runs the sample from the inputs currently set (direct feedthrough);
``fmi2DoStep`` takes every sample in ``[t, t + h)`` and holds the last one's outputs. A sample
computed at a read is kept with the inputs it used, so the step that follows commits it
instead of solving again; inputs changed after the read make the step solve again from the
controller's state before the read. The estimator, plan and counters are part of the FMU state
(get/set FMU state, serialisable), beside the ``state.*`` locals.
"""
from __future__ import annotations

import time
from typing import Any, ClassVar

from pythonfmu.enums import Fmi2Status

from dropfoot.control.mpc.spec import (
    LoopTiming,
    MpcSpec,
    mpc_consistency,
    split_model_parameters,
)
from dropfoot.fmi.slave import TableSlave
from dropfoot.model.timegrid import first_sample_from, sample_at

__all__ = ["MpcSlave", "model_overrides"]

_TIME, _LAST, _HELD = 0, 1, 2
_SNAPSHOT = "__mpc__"
"""Key of the controller's own state in the FMU state."""


def model_overrides(p: Any) -> tuple[dict[str, dict[str, float]], dict[str, float]]:
    """The prediction model's plant and gait overrides from the FMU's ``model.*``
    parameters (:func:`dropfoot.control.mpc.spec.split_model_parameters`)."""
    return split_model_parameters(vars(p))


class MpcSlave(TableSlave):
    """Base of ``controller_mpc.fmu``; the script sets :attr:`spec`."""

    spec: ClassVar[MpcSpec]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._start_time = 0.0
        self._mpc: Any = None
        self._pending: tuple[tuple, list[float], dict] | None = None
        """``(key, outputs, controller state before)`` of a sample computed at a read."""

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start_time = float(start_time or 0.0)

    def _consistency(self, p):
        return mpc_consistency(p)

    def _initial_state(self, p):
        held = [float(s.start) for s in self.spec.outputs]
        last = first_sample_from(self._start_time, p.sample_period) - 1
        return [self._start_time, float(last)] + held

    def exit_initialization_mode(self):
        super().exit_initialization_mode()
        from dropfoot.control.mpc.controller import MpcController  # casadi: only here

        plant, gait = model_overrides(self._p)
        self._mpc = MpcController(self._p, plant=plant, gait=gait)
        self._pending = None
        self.log(f"{self.instance_name}: MPC with {self._mpc.horizon.samples} shooting "
                 f"intervals of {self._mpc.horizon.substeps} RK4 steps (the estimator "
                 f"{self._mpc.estimator_horizon.substeps}), model functions on the "
                 f"{self._mpc.engine} engine, QP solver "
                 f"{self._mpc.rti.settings.qp_solver}")

    def _sample(self, k: int, rollback: bool = True) -> list[float]:
        """Outputs of sample ``k`` from the inputs set now (computed once per inputs).

        ``rollback``: keep the state before the sample, for new inputs set at the same instant
        (a master's feedthrough pass reads the outputs before it steps); a sample the step
        commits at once (``_advance``) needs none.
        """
        key = (k, tuple(self._u))
        if self._pending is not None:
            if self._pending[0] == key:
                return self._pending[1]
            self._mpc.restore(self._pending[2])  # new inputs: solve again from before
        started = time.perf_counter()   # the deadline covers the snapshot too
        before = self._mpc.snapshot() if rollback else None
        theta, theta_dot, cycle_time, pressure, sensor_age, last_send_delay = self._u
        out = self._mpc.sample(theta, theta_dot, cycle_time, pressure, start=started,
                               timing=LoopTiming(sensor_age, last_send_delay))
        values = [out.pulse_width, out.valve_inflate, out.valve_exhaust, out.theta_ref,
                  out.x_hat[2], out.x_hat[0], out.solve_time, float(out.overruns),
                  float(out.failures), float(out.estimator_restarts)]
        self._pending = (key, values, before)
        return values

    def _compute_outputs(self):
        x = self._x
        k = sample_at(x[_TIME], self._p.sample_period)
        if k is not None and k > x[_LAST]:
            return self._sample(k)
        return x[_HELD:]

    def _advance(self, current_time, step_size):
        x, period = list(self._x), self._p.sample_period
        first = max(first_sample_from(current_time, period), int(x[_LAST]) + 1)
        for k in range(first, first_sample_from(current_time + step_size, period)):
            x[_HELD:] = self._sample(k, rollback=False)
            self._pending = None  # taken: committed
            x[_LAST] = float(k)
            if x[_HELD + 7] > self._x[_HELD + 7]:
                self.log(f"{self.instance_name} at t = {k * period:g} s: the sample's work "
                         f"(model, QP) passed the deadline; the shifted previous plan applied",
                         Fmi2Status.warning)
        x[_TIME] = current_time + step_size
        return x

    # -- get/set FMU state: the controller's own state beside the variables ------------------
    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        if self._mpc is not None:
            state[_SNAPSHOT] = (self._pending[2] if self._pending is not None
                                else self._mpc.snapshot())
        return state

    def _set_fmu_state(self, state):
        state = dict(state)
        snapshot = state.pop(_SNAPSHOT, None)
        super()._set_fmu_state(state)
        if snapshot is not None and self._mpc is not None:
            self._mpc.restore(snapshot)
            self._pending = None
