"""A faulty controller FMU for the runtime's tests: do_step raises RuntimeError from fault_time
on (behaving before: runtime_faulty_base.py)."""
from runtime_faulty_base import RuntimeFaultyController


class RuntimeRaisingController(RuntimeFaultyController):
    """do_step raises RuntimeError from fault_time on."""

    def misbehave(self, current_time):
        raise RuntimeError(f"controller bug at t = {current_time:g} s")
