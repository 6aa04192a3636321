"""A faulty controller FMU for the runtime's tests: pulse_width is NaN from fault_time on
(behaving before: runtime_faulty_base.py)."""
import math

from runtime_faulty_base import RuntimeFaultyController


class RuntimeNanController(RuntimeFaultyController):
    """pulse_width is NaN from fault_time on."""

    def _outputs(self):
        outputs = super()._outputs()
        if self.late(self._now):
            outputs["pulse_width"] = math.nan
        return outputs
