"""The runtime loop with fake devices: what it does when a tick raises, when the stimulator
faults, and how it turns board frames into the controller's cycle time. Real devices, the
real patient and real time are the HIL tests' (tests/integration/test_hil.py)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from dropfoot.identification.rig import Trial
from dropfoot.protocols.board import SensorFrame
from dropfoot.runtime.board_link import LinkErrors
from dropfoot.runtime.limits import PatientLimits
from dropfoot.runtime.loop import Devices, RuntimeLoop, RuntimeSettings, _Clock, _Signals
from dropfoot.runtime.runlog import RunLog, read_events, read_ticks
from dropfoot.runtime.sequence import SequencePlayer
from dropfoot.runtime.stimulator import AckReport, StimulatorIssue

LIMITS = PatientLimits(current_mA=20.0, per_cycle_max_s=5.0, continuous_max_s=4.5)


class FakeBoard:
    """Sends a still foot at 100 Hz (board time from its creation); records commands."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()
        self.commands: list[tuple[float, float]] = []
        self._sent = 0

    def _frame(self, k: int) -> SensorFrame:
        return SensorFrame(t_us=k * 10_000, shank_pitch=0.1, foot_pitch=-0.2, shank_rate=0.0,
                           foot_rate=0.0, pressure=0.0)

    def drain(self):
        due = int((time.monotonic() - self.t0) / 0.01)
        frames = [(self._frame(k), self.t0 + k * 0.01) for k in range(self._sent, due)]
        self._sent = max(self._sent, due)
        return frames

    def latest(self):
        k = max(self._sent - 1, 0)
        return self._frame(k), self.t0 + k * 0.01

    def errors(self) -> LinkErrors:
        return LinkErrors()

    def send_command(self, inflate: float, exhaust: float, period_us: int = 25_000) -> bool:
        self.commands.append((inflate, exhaust))
        return True


class FakeStimulator:
    ready = True
    pid = None

    def __init__(self) -> None:
        self.updates: list[float] = []
        self.issues: list[StimulatorIssue] = []
        self.calls: list[str] = []

    def update(self, pulse_width_us: float, current_mA: float | None = None) -> int:
        self.updates.append(pulse_width_us)
        return len(self.updates)

    def errors(self):
        return list(self.issues)

    def poll_acks(self):
        return []

    def safe_stop(self) -> None:
        self.calls.append("safe_stop")

    def kill(self) -> None:
        self.calls.append("kill")


class AckingStimulator(FakeStimulator):
    """Acknowledges each update at once, its bytes written ``write_after`` s after it was
    sent (None: the client reports no write time)."""

    def __init__(self, write_after: float | None) -> None:
        super().__init__()
        self.write_after = write_after
        self._acks: list[AckReport] = []

    def update(self, pulse_width_us: float, current_mA: float | None = None) -> int:
        seq = super().update(pulse_width_us, current_mA)
        now = time.monotonic()
        written = None if self.write_after is None else now + self.write_after
        self._acks.append(AckReport(seq, "StartChannelListModeAck", 0, True, 0.004,
                                    now + 0.006, written_at=written))
        return seq

    def poll_acks(self):
        acks, self._acks = self._acks, []
        return acks


def _loop(tmp_path, stimulator=None, log=None):
    trial = Trial("probe", 0, np.concatenate([np.zeros(4), np.full(8, 200.0), np.zeros(4)]))
    player = SequencePlayer([trial], settle_s=0.025)
    settings = RuntimeSettings(controller=None, limits=LIMITS, cycles=1, calibration_s=0.05)
    devices = Devices(FakeBoard(), stimulator or FakeStimulator())
    return RuntimeLoop(settings, devices, player, log or RunLog.create(tmp_path)), devices


def test_a_protocol_runs_to_its_end_through_the_supervisor(tmp_path):
    loop, devices = _loop(tmp_path)
    outcome = loop.run(_Clock(1.0), _Signals())
    assert outcome.completed
    assert max(devices.stimulator.updates) == 200.0 and devices.stimulator.calls == ["safe_stop"]
    ticks = read_ticks(tmp_path / "run.sqlite")
    assert (ticks.loc[ticks["cmd_pulse_width"] > 0, "state"] == "RUN").all()
    assert ticks["cmd_current"].max() == LIMITS.current_mA


def test_a_tick_that_raises_stops_safely_before_the_exception_goes_on(tmp_path):
    class BrokenLog(RunLog):
        rows = 0

        def append_tick(self, row):
            BrokenLog.rows += 1
            if BrokenLog.rows == 12:
                raise OSError("disk full")
            super().append_tick(row)

    db = RunLog.create(tmp_path)
    log = BrokenLog(db.path, db._db)
    loop, devices = _loop(tmp_path, log=log)
    with pytest.raises(OSError, match="disk full"):
        loop.run(_Clock(1.0), _Signals())
    assert loop.supervisor.state.value == "SAFE_STOP"
    assert "runtime error: OSError: disk full" in loop.supervisor.reasons[0]
    assert devices.board.commands[-1] == (0.0, 1.0)   # vented
    assert devices.stimulator.calls == ["safe_stop"]
    assert "exception" in set(read_events(tmp_path / "run.sqlite")["kind"])


def test_a_stimulator_fault_kills_the_stimulator_at_once(tmp_path):
    stimulator = FakeStimulator()
    loop, devices = _loop(tmp_path, stimulator=stimulator)
    stimulator.issues.append(StimulatorIssue("ack_timeout", "update 3 not acknowledged", 0.0))
    outcome = loop.run(_Clock(1.0), _Signals())
    assert not outcome.completed and outcome.reasons[0].startswith("stimulator: ack_timeout")
    assert stimulator.calls == ["kill"]
    assert devices.board.commands[-1] == (0.0, 1.0)


def test_board_timestamps_set_the_frame_times_not_their_arrival(tmp_path):
    """Frames sampled 10 ms apart and delivered in a burst keep their 10 ms spacing: the
    board's clock, mapped onto the host's by the smallest delay seen."""
    loop, _ = _loop(tmp_path)
    arrivals = [0.001, 0.013, 0.024, 0.050, 0.051, 0.052]   # sampled every 10 ms from 0
    times = [loop._frame_time(k * 10_000, t) for k, t in enumerate(arrivals)]
    np.testing.assert_allclose(np.diff(times), 0.01, atol=1e-12)
    assert times[0] == pytest.approx(0.001)   # the smallest delay (1 ms) is the offset
    # the board's clock wraps at 2**32 us without a jump
    assert loop._frame_time(2**32 - 5_000, 43.0) < loop._frame_time(5_000, 43.01)


@pytest.mark.parametrize("write_after", [0.003, None])
def test_the_controller_is_told_when_the_pulse_reached_the_stimulators_port(tmp_path,
                                                                            write_after):
    """The stimulator's client reports when it wrote each update, here 3 ms after the loop
    sent it: the next tick's ``last_send_delay`` counts from the tick's start to that write
    (so at least 3 ms). Without the report it is the loop's own send (well under 3 ms here)."""
    loop, _ = _loop(tmp_path, stimulator=AckingStimulator(write_after))
    loop.run(_Clock(1.0), _Signals())
    ticks = read_ticks(tmp_path / "run.sqlite")
    after_update = ticks[ticks["cmd_pulse_width"].shift(1) > 0]
    told = after_update["in_last_send_delay"].dropna()
    assert len(told) >= 7
    if write_after is None:
        assert told.max() < 0.003
    else:
        assert told.min() >= 0.003 and told.max() < 0.003 + 0.010
