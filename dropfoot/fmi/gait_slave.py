"""FMU adapter of the gait environment (:mod:`dropfoot.model.gait_environment`)."""
from __future__ import annotations

from dropfoot.fmi.slave import TableSlave
from dropfoot.model.gait_environment import (
    GAIT_SPEC,
    gait_advance,
    gait_consistency,
    gait_initial_state,
    gait_outputs,
)

__all__ = ["GaitSlave"]


class GaitSlave(TableSlave):
    """Gait environment FMU: timing, reference, ground-contact inputs, measured angle."""

    spec = GAIT_SPEC

    def _consistency(self, p):
        return gait_consistency(p)

    def _initial_state(self, p):
        return gait_initial_state(p)

    def _compute_outputs(self):
        return gait_outputs(self._x, self._u[0], self._p)

    def _advance(self, current_time, step_size):
        return gait_advance(self._x, self._u[0], current_time, step_size, self._p)
