"""A faulty controller FMU for the runtime's tests: do_step sleeps `sleep` seconds from
fault_time on (behaving before: runtime_faulty_base.py)."""
import time

from runtime_faulty_base import RuntimeFaultyController


class RuntimeSleepyController(RuntimeFaultyController):
    """do_step sleeps `sleep` seconds from fault_time on."""

    EXTRA_PARAMETERS = ("sleep",)

    def __init__(self, **kwargs):
        self.sleep = 5.0   # before the base registers it
        super().__init__(**kwargs)

    def misbehave(self, current_time):
        time.sleep(self.sleep)
