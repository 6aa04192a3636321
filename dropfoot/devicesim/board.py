"""The orthosis I/O board emulator: the board side of ``docs/board-protocol.md``.

Driven by explicit time, so it is testable without sleeping: :meth:`BoardEmulator.receive`
takes the host's bytes, :meth:`BoardEmulator.poll` returns the bytes the board sends at ``now``
and :meth:`BoardEmulator.serve` pumps a file descriptor (a pty master) with them in a thread.
Behind it a virtual patient (:class:`Patient`): the board reads its sensors and passes each
period's effective valve duties to it. IMU noise is the patient's; latency, jitter and the
link faults (:class:`BoardFaults`) are the board's.

The board-side contract, which the firmware must keep too:

- a sensor frame every ``sensor_period`` (0.01 s), a heartbeat every ``heartbeat_period``
  (0.1 s), a Hello when it starts and in reply to the host's;
- a valid command starts a valve period of ``period_us``: inflate open for d_i·T, then exhaust
  for d_e·T, then both closed until the next command (hold). Never both open: if
  d_i + d_e > 1 the exhaust wins (inflate = 1 − exhaust);
- no valid command for ``command_timeout`` (0.1 s, 4 periods) or none yet since it started:
  failsafe, inflate closed and exhaust open (flag bit 0), until a valid command arrives.
"""
from __future__ import annotations

import math
import os
import random
import select
import threading
import time
from collections import deque
from dataclasses import dataclass, fields
from typing import Callable, Iterable, Protocol

from dropfoot.devicesim.faults import parse_faults
from dropfoot.errors import SettingsError
from dropfoot.protocols.board import (
    FLAG_EXHAUST_OPEN,
    FLAG_FAILSAFE,
    FLAG_INFLATE_OPEN,
    CommandFrame,
    Frame,
    FrameReader,
    FrameWriter,
    Heartbeat,
    Hello,
    ReaderErrors,
    SensorFrame,
    frame_packet,
    packet,
)

__all__ = ["Patient", "BoardFaults", "BoardEmulator", "effective_duties", "valves_open"]

_EPS = 1e-9   # [s] so that a deadline (k·period, a timeout) is met at exactly its time


class _Sample(Protocol):
    shank_pitch: float
    foot_pitch: float
    shank_rate: float
    foot_rate: float
    pressure: float
    footswitch: bool


class Patient(Protocol):
    """What the board needs of the virtual patient (``dropfoot.devicesim.patient``)."""

    def set_valves(self, inflate_duty: float, exhaust_duty: float, *,
                   now: float | None = None) -> None: ...

    def sample(self, now: float) -> _Sample: ...


@dataclass(frozen=True)
class BoardFaults:
    """Link faults the emulator injects; times are seconds after the board starts, None = never.

    Attributes
    ----------
    silence_after : float or None
        Stop sending sensor frames (heartbeats go on: the sensor bus stalled, the MCU alive).
    garbage_after : float or None
        Send random bytes, as many as the frames they replace, instead of every frame.
    crc_errors_after : float or None
        Corrupt the CRC of every frame.
    seq_gap_after : float or None
        Skip one sequence number before every frame.
    close_after : float or None
        Close the file descriptor (:meth:`BoardEmulator.serve`); nothing is sent after it.
    latency : float
        Delay of every sensor frame [s], >= 0.
    jitter : float
        Extra delay of every sensor frame, uniform in [0, jitter] [s]; frames stay in order.
    seed : int
        Seed of the jitter and garbage generator.
    """

    silence_after: float | None = None
    garbage_after: float | None = None
    crc_errors_after: float | None = None
    seq_gap_after: float | None = None
    close_after: float | None = None
    latency: float = 0.0
    jitter: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "seed":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise SettingsError(f"board fault seed must be an integer, got {value!r}")
            elif value is not None or f.name in ("latency", "jitter"):
                if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                    raise SettingsError(f"board fault {f.name} must be a time >= 0 s, "
                                        f"got {value!r}")

    @classmethod
    def parse(cls, items: Iterable[str]) -> BoardFaults:
        """Faults from ``NAME=VALUE`` items (the command line's), e.g. ``silence_after=2``.

        Raises
        ------
        SettingsError
            For an unknown name (the message lists the known ones) or a bad value.
        """
        return parse_faults(cls, items, "board", integers=("seed",))


def effective_duties(inflate: float, exhaust: float) -> tuple[float, float]:
    """The duties the board applies: the exhaust's, and the inflate's cut to what is left.

    Parameters
    ----------
    inflate, exhaust : float
        Commanded duties in [0, 1].

    Returns
    -------
    tuple of float
        ``(min(inflate, 1 - exhaust), exhaust)``; their sum is at most 1.
    """
    return min(inflate, 1.0 - exhaust), exhaust


def valves_open(inflate: float, exhaust: float, period: float, phase: float) -> tuple[bool, bool]:
    """Which valves are open ``phase`` seconds into a period: inflate first, then exhaust.

    Parameters
    ----------
    inflate, exhaust : float
        Effective duties (:func:`effective_duties`), sum <= 1.
    period : float
        Valve period T [s].
    phase : float
        Time since the period started [s].

    Returns
    -------
    tuple of bool
        ``(inflate_open, exhaust_open)``: inflate over [0, d_i·T), exhaust over
        [d_i·T, (d_i + d_e)·T); never both.
    """
    switch = inflate * period
    return 0.0 <= phase < switch, switch <= phase < switch + exhaust * period


class BoardEmulator:
    """The I/O board, driven by explicit (monotonic) time in seconds.

    Parameters
    ----------
    patient : Patient
        The virtual patient: ``sample(now)`` for the sensors, ``set_valves`` for the duties.
    sensor_period : float
        Interval between sensor frames [s].
    command_timeout : float
        Failsafe after this long without a valid command [s].
    heartbeat_period : float
        Interval between heartbeats [s].
    faults : BoardFaults
        Faults to inject.
    wait_for_host : bool
        Stay silent (no frames, the patient's clock not started) until the host's first
        Hello. ``dropfoot device-sim`` sets it: the session, and the virtual patient's standing
        phase, begin when the runtime connects, as a clinician starts a session with the
        patient standing once the system is up.

    Attributes
    ----------
    commands : int
        Valid commands received.
    sensor_frames : int
        Sensor frames made (sent after their latency; the faults may still garble them).
    invalid_samples : int
        Patient samples that could not be sent (non-finite values).
    dropped_bytes : int
        Bytes :meth:`serve` could not write (the host not reading).
    """

    def __init__(self, patient: Patient, *, sensor_period: float = 0.01,
                 command_timeout: float = 0.1, heartbeat_period: float = 0.1,
                 faults: BoardFaults | None = None, wait_for_host: bool = False) -> None:
        for name, value in (("sensor_period", sensor_period),
                            ("command_timeout", command_timeout),
                            ("heartbeat_period", heartbeat_period)):
            if not (math.isfinite(value) and value > 0):
                raise SettingsError(f"board {name} must be > 0 s, got {value!r}")
        self.patient = patient
        self.sensor_period = sensor_period
        self.command_timeout = command_timeout
        self.heartbeat_period = heartbeat_period
        self.faults = faults or BoardFaults()
        self._host_seen = not wait_for_host
        self._rng = random.Random(self.faults.seed)
        self._reader = FrameReader()
        self._writer = FrameWriter()
        self._t0: float | None = None
        self._next_sensor = 0
        self._next_heartbeat = 0
        self._queue: deque[tuple[float, SensorFrame]] = deque()   # delayed sensor frames
        self._out = bytearray()
        self.failsafe = True   # until the first valid command
        self._duties = (0.0, 1.0)
        self._period = 0.0
        self._period_start = -math.inf
        self._last_command = -math.inf
        self.commands = 0
        self.sensor_frames = 0
        self.invalid_samples = 0
        self.dropped_bytes = 0

    # -- the pure interface ------------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> None:
        """Take bytes from the host at ``now``: commands start valve periods."""
        frames = self._reader.feed(data)
        if not self._host_seen:
            if not any(isinstance(frame, Hello) for frame in frames):
                return
            self._host_seen = True
        self._start(now)
        self._advance(now)
        for frame in frames:
            if isinstance(frame, CommandFrame):
                self._command(frame, now)
            elif isinstance(frame, Hello):
                self._emit(Hello(), now)

    def poll(self, now: float) -> bytes:
        """The bytes the board sends at ``now`` (possibly none)."""
        if not self._host_seen:
            return b""
        self._start(now)
        if self.closed(now):
            return b""
        self._advance(now)
        elapsed = now - self._started + _EPS
        if elapsed >= self._next_heartbeat * self.heartbeat_period:
            self._emit(Heartbeat(self._board_us(now)), now)
            self._next_heartbeat = math.floor(elapsed / self.heartbeat_period) + 1
        if elapsed >= self._next_sensor * self.sensor_period:   # one frame: a late poll skips
            self._sense(now)
            self._next_sensor = math.floor(elapsed / self.sensor_period) + 1
        while self._queue and self._queue[0][0] <= now:
            self._emit(self._queue.popleft()[1], now)   # numbered as it leaves, in order
        out, self._out = bytes(self._out), bytearray()
        return out

    def closed(self, now: float) -> bool:
        """True once the ``close_after`` fault has fired."""
        return self._fault_on(self.faults.close_after, now)

    def next_event(self, now: float) -> float:
        """The next time :meth:`poll` has something to do (for :meth:`serve`'s waits)."""
        if not self._host_seen:   # nothing until the host's bytes wake the serving thread
            return now + 0.05
        if self._t0 is None:
            return now
        times = [self._started + self._next_sensor * self.sensor_period,
                 self._started + self._next_heartbeat * self.heartbeat_period]
        if self._queue:
            times.append(self._queue[0][0])
        if not self.failsafe:
            times.append(self._last_command + self.command_timeout)
            if self._duties != (0.0, 0.0):
                times.append(self._period_start + self._period)
        return min(times)

    def errors(self) -> ReaderErrors:
        """The counters of the board's reader of host frames."""
        return self._reader.errors()

    def valves(self, now: float) -> tuple[bool, bool]:
        """``(inflate_open, exhaust_open)`` at ``now`` (the board's state advanced to it)."""
        self._advance(now)
        if self.failsafe:
            return False, True
        return valves_open(*self._duties, self._period, now - self._period_start)

    # -- the pump ----------------------------------------------------------------------------
    def serve(self, fd: int, stop: threading.Event,
              clock: Callable[[], float] = time.monotonic) -> None:
        """Exchange bytes over ``fd`` (a pty master) until ``stop`` is set.

        The caller owns ``fd``; only the ``close_after`` fault closes it. Writes never block:
        what the host's side cannot take is dropped (``dropped_bytes``), as a UART would lose it.
        """
        os.set_blocking(fd, False)
        while not stop.is_set():
            now = clock()
            if self.closed(now):
                os.close(fd)
                return
            wait = min(max(self.next_event(now) - now, 0.0), 0.01)
            readable, _, _ = select.select([fd], [], [], wait)
            if readable:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:   # EIO: the host's side is not open; try again shortly
                    stop.wait(0.01)
                    data = b""
                if data:
                    self.receive(data, clock())
            self._write(fd, self.poll(clock()))

    def _write(self, fd: int, data: bytes) -> None:
        try:
            written = os.write(fd, data) if data else 0
        except (BlockingIOError, OSError):
            written = 0
        self.dropped_bytes += len(data) - written

    # -- the board's state -------------------------------------------------------------------
    def _start(self, now: float) -> None:
        if self._t0 is not None:
            return
        self._t0 = now
        self._out += b"\x00"   # a delimiter first: the host drops whatever preceded it
        self.patient.set_valves(0.0, 1.0, now=now)   # failsafe until the first command
        self._emit(Hello(), now)

    @property
    def _started(self) -> float:
        assert self._t0 is not None
        return self._t0

    def _board_us(self, now: float) -> int:
        return round((now - self._started) * 1e6) % 2**32

    def _advance(self, now: float) -> None:
        """Bring the valve state to ``now``: the period's end (hold), the timeout (failsafe)."""
        if self.failsafe:
            return
        if now - self._last_command + _EPS >= self.command_timeout:
            self.failsafe = True
            self._duties = (0.0, 1.0)
            self.patient.set_valves(0.0, 1.0, now=now)
        elif now - self._period_start + _EPS >= self._period and self._duties != (0.0, 0.0):
            self._duties = (0.0, 0.0)
            self.patient.set_valves(0.0, 0.0, now=now)

    def _command(self, frame: CommandFrame, now: float) -> None:
        self.commands += 1
        self.failsafe = False
        self._last_command = self._period_start = now
        self._period = frame.period_us * 1e-6
        self._duties = effective_duties(frame.inflate_duty, frame.exhaust_duty)
        # ``now``: the patient advances to this instant first, so the duty acts from the
        # command's arrival, not from the next sensor sample (up to 10 ms later)
        self.patient.set_valves(*self._duties, now=now)

    def _sense(self, now: float) -> None:
        if self._fault_on(self.faults.silence_after, now):
            return
        inflate, exhaust = self.valves(now)
        flags = ((FLAG_FAILSAFE if self.failsafe else 0) | (FLAG_INFLATE_OPEN if inflate else 0)
                 | (FLAG_EXHAUST_OPEN if exhaust else 0))
        s = self.patient.sample(now)
        try:
            frame = SensorFrame(self._board_us(now), s.shank_pitch, s.foot_pitch, s.shank_rate,
                                s.foot_rate, s.pressure, bool(s.footswitch), flags)
        except ValueError:   # a non-finite reading: a real board would send nothing either
            self.invalid_samples += 1
            return
        self.sensor_frames += 1
        delay = self.faults.latency + self._rng.uniform(0.0, self.faults.jitter)
        release = max(now + delay, self._queue[-1][0] if self._queue else -math.inf)
        self._queue.append((release, frame))

    def _emit(self, frame: Frame, now: float) -> None:
        self._out += self._wire(frame, now)

    def _wire(self, frame: Frame, now: float) -> bytes:
        """The bytes of ``frame`` as the faults active at ``now`` make them."""
        if self._fault_on(self.faults.seq_gap_after, now):
            self._writer.seq = (self._writer.seq + 1) % 2**16
        data = packet(frame, self._writer.seq)
        self._writer.seq = (self._writer.seq + 1) % 2**16
        if self._fault_on(self.faults.crc_errors_after, now):
            data = data[:-1] + bytes([data[-1] ^ 0xA5])
        wire = frame_packet(data)
        if self._fault_on(self.faults.garbage_after, now):
            wire = self._rng.randbytes(len(wire))
        return wire

    def _fault_on(self, after: float | None, now: float) -> bool:
        return after is not None and self._t0 is not None and now - self._t0 >= after
