"""A faulty controller FMU for the runtime's tests: do_step calls os.abort() from fault_time
on (behaving before: runtime_faulty_base.py)."""
import os

from runtime_faulty_base import RuntimeFaultyController


class RuntimeAbortingController(RuntimeFaultyController):
    """do_step calls os.abort() from fault_time on."""

    def misbehave(self, current_time):
        os.abort()
