"""What the device tests share: a stimulation target that records its calls, and a bounded
wait for a condition (a bound against hanging, never a timing assertion)."""
from __future__ import annotations

import threading
import time
from typing import Callable


class FakePatient:
    """Records ``set_stimulation`` calls (thread-safe, as the virtual patient)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.calls: list[tuple[float, float, bool]] = []

    def set_stimulation(self, pulse_width_us: float, current_mA: float, active: bool, *,
                        now: float | None = None) -> None:
        with self._lock:
            self.calls.append((pulse_width_us, current_mA, active))

    @property
    def last(self) -> tuple[float, float, bool] | None:
        with self._lock:
            return self.calls[-1] if self.calls else None


def wait_for(predicate: Callable[[], object], timeout: float = 10.0,
             poll: float = 0.005) -> bool:
    """Poll ``predicate`` until it holds or ``timeout`` [s] passes; whether it holds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll)
    return bool(predicate())
