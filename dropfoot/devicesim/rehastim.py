"""A Hasomed RehaStim2 emulator that the unmodified ``pysciencemode`` library talks to over a
pseudo-terminal, in front of the virtual patient.

The device is driven by explicit time so that it can be tested without sleeping:
:meth:`RehaStim2Emulator.receive` takes the bytes the host wrote, :meth:`~RehaStim2Emulator.poll`
returns the bytes the device sends at time ``now`` (seconds, monotonic), and
:meth:`~RehaStim2Emulator.serve` is the thin pump that moves bytes between a pty master and
those two in a thread.

What it does (ScienceMode2 description and protocol v1.24; ``docs/sciencemode.md``):

* sends ``Init`` (with a version byte) every 0.5 s until the host answers ``InitAck``;
* answers ``GetStimulationMode``, ``InitChannelListMode``, ``StartChannelListMode`` and
  ``StopChannelListMode`` with their ``...Ack`` after :attr:`StimulatorFaults.latency`
  (2 ms by default; the protocol's maximum is 100 ms), echoing the packet number; checks the
  parameter ranges and answers out-of-range ones with the parameter error (-2), commands in the
  wrong mode with -3, corrupt frames with the transfer error (-1), unknown commands with
  ``UnknownCommand``; ``Watchdog`` has no answer;
* applies the tibialis anterior channel's pulse width and current to the patient
  (``patient.set_stimulation``), as the stimulator delivers them: 1..19 us becomes 20 us, the
  current falls to the 2 mA step at or below the request and saturates at 126 mA;
* stops stimulating when no valid packet arrived for 1.2 s (the device's watchdog): modes are
  reset and it sends ``Init`` again, as the protocol's error table says.

Assumptions where the protocol text is silent: before ``InitAck`` (and after a watchdog reset)
commands are not answered; ``StopChannelListMode`` succeeds in every mode (its ack has no
wrong-mode code); the one-shot channel list mode (main interval coded 0) is not emulated and
is answered with a parameter error; motomed and single-pulse commands get ``UnknownCommand``.
"""
from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Iterable, Protocol

from dropfoot.devicesim.faults import parse_faults
from dropfoot.protocols.sciencemode import (
    CURRENT_MA,
    CURRENT_STEP_MA,
    PULSE_WIDTH_US,
    ChannelListInit,
    Command,
    FrameError,
    FrameParser,
    Packet,
    Result,
    ack_command,
    active_channels,
    build_frame,
    decode_init_channel_list,
    decode_start_channel_list,
    signed_byte,
)

__all__ = ["COUNTERS", "StimulatorFaults", "DeviceMode", "ChannelOutput", "RehaStimState",
           "RehaStim2Emulator", "StimulationTarget", "open_pty",
           "INIT_INTERVAL_S", "WATCHDOG_TIMEOUT_S", "PROTOCOL_VERSION"]

INIT_INTERVAL_S = 0.5      # InitRepetitionTime
WATCHDOG_TIMEOUT_S = 1.2   # WatchdogTimeout
PROTOCOL_VERSION = 0x01    # pysciencemode's RehastimGeneric.VERSION (it never checks it)
MIN_PULSE_WIDTH_US, MAX_PULSE_WIDTH_US = PULSE_WIDTH_US   # the device turns 1..19 us into 20
MAX_CURRENT_CODE_MA = 130  # the protocol's range for the current byte
MAX_CURRENT_MA = CURRENT_MA[1]   # the output stage: 0..126 mA in 2 mA steps
#: The counters of :meth:`RehaStim2Emulator.state` (all present, from 0).
COUNTERS = ("inits_sent", "connections", "packets_valid", "frames_rejected", "watchdogs",
            "replies", "replies_suppressed", "replies_corrupted", "error_acks", "starts",
            "stops", "watchdog_expiries", "unknown_commands", "ignored_not_connected",
            "init_acks_ignored", "init_acks_refused")
MIN_MAIN_INTERVAL_CODED = 14  # 8 ms: "in the current software version the minimum is 8 ms"
MAX_MAIN_INTERVAL_CODED = 2048


class StimulationTarget(Protocol):
    """What the emulator needs of the virtual patient."""

    def set_stimulation(self, pulse_width_us: float, current_mA: float,
                        active: bool, *, now: float | None = None) -> None: ...


@dataclass(frozen=True)
class StimulatorFaults:
    """Faults to inject; counts are of replies (acknowledgements), starting at 1.

    Attributes
    ----------
    no_ack_after : int or None
        After this many replies the device sends nothing more (its transmit line is dead); it
        still receives and executes commands, so the host's own watchdog packets keep it, and
        the stimulation, alive. 0 = mute from the start.
    garbage_after : int or None
        Replies after this many are sent with a corrupted checksum.
    error_ack_after : int or None
        Replies after this many carry :attr:`error_code` and the command is not executed.
    error_code : int
        The result code of those replies (default -8, busy error).
    latency : float
        Delay between receiving a command and sending its reply [s]; default 2 ms (the protocol
        allows up to 100 ms).
    """

    no_ack_after: int | None = None
    garbage_after: int | None = None
    error_ack_after: int | None = None
    error_code: int = int(Result.BUSY)
    latency: float = 0.002

    @classmethod
    def parse(cls, items: Iterable[str]) -> "StimulatorFaults":
        """Faults from ``NAME=VALUE`` items (the command line's), e.g. ``no_ack_after=100``.

        Raises
        ------
        SettingsError
            An unknown name (the message lists the known ones) or a bad value.
        """
        return parse_faults(cls, items, "stimulator",
                            integers=("no_ack_after", "garbage_after", "error_ack_after",
                                      "error_code"))

    def __post_init__(self) -> None:
        for name in ("no_ack_after", "garbage_after", "error_ack_after"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"StimulatorFaults.{name} must be >= 0 or None, got {value}")
        if not 0.0 <= self.latency <= 10.0:
            raise ValueError(f"StimulatorFaults.latency must be in [0, 10] s, got {self.latency}")
        if not -128 <= self.error_code <= -1:
            raise ValueError(f"StimulatorFaults.error_code must be in [-128, -1], "
                             f"got {self.error_code}")


class DeviceMode(IntEnum):
    """Stimulation modes, as ``GetStimulationModeAck`` reports them."""

    START = 0
    INITIALIZED = 1
    STARTED = 2


@dataclass(frozen=True)
class ChannelOutput:
    """A channel's delivered output: pulse width [us] and current [mA]."""

    pulse_width_us: int
    current_mA: int


@dataclass(frozen=True)
class RehaStimState:
    """A snapshot of the emulator, for tests and logs.

    Attributes
    ----------
    connected : bool
        ``InitAck`` received and the watchdog not expired since.
    mode : DeviceMode
        Stimulation mode.
    stimulating : bool
        ``mode`` is STARTED.
    channels : dict
        Channel number -> :class:`ChannelOutput` for the initialised channels.
    last_valid_packet : float or None
        Time of the last valid packet [s].
    counters : dict
        Event counts, every name of :data:`COUNTERS` (``inits_sent``, ``packets_valid``,
        ``frames_rejected``, ``replies``, ``error_acks``, ``watchdog_expiries``, ``starts``,
        ...), and the parser's errors as ``parser_<reason>``.
    """

    connected: bool
    mode: DeviceMode
    stimulating: bool
    channels: dict[int, ChannelOutput]
    last_valid_packet: float | None
    counters: dict[str, int]


@dataclass(frozen=True)
class _Outgoing:
    due: float
    frame: bytes


class RehaStim2Emulator:
    """The RehaStim2 side of ScienceMode2, driven by explicit time.

    Parameters
    ----------
    patient : StimulationTarget
        Receives ``set_stimulation(pulse_width_us, current_mA, active)`` whenever the tibialis
        anterior channel's output changes state or parameters.
    faults : StimulatorFaults, optional
        Faults to inject (none by default).
    ta_channel : int
        The channel (1..8) on the tibialis anterior; default 1.
    version : int
        The version byte sent in ``Init``.
    """

    def __init__(self, patient: StimulationTarget, faults: StimulatorFaults | None = None, *,
                 ta_channel: int = 1, version: int = PROTOCOL_VERSION):
        if not 1 <= ta_channel <= 8:
            raise ValueError(f"ta_channel must be a channel 1..8, got {ta_channel}")
        self._patient = patient
        self._faults = faults or StimulatorFaults()
        self._ta_channel = ta_channel
        self._version = version & 0xFF
        self._lock = threading.RLock()
        self._parser = FrameParser()
        self._outbox: list[_Outgoing] = []
        self._counters: Counter[str] = Counter(dict.fromkeys(COUNTERS, 0))
        self._connected = False
        self._next_init: float | None = None  # None: send at the first poll
        self._device_number = 0
        self._mode = DeviceMode.START
        self._init: ChannelListInit | None = None
        self._channels: dict[int, ChannelOutput] = {}
        self._last_valid: float | None = None
        self._replies = 0

    # ---- the explicit-time interface ---------------------------------------------------

    def receive(self, data: bytes, now: float) -> None:
        """Take bytes the host wrote, received at time ``now`` [s]."""
        with self._lock:
            self._advance(now)
            for packet in self._parser.feed(data):
                self._last_valid = now
                self._counters["packets_valid"] += 1
                self._handle(packet, now)
            for rejected in self._parser.pop_rejected():
                self._counters["frames_rejected"] += 1
                self._answer_rejected(rejected.number, rejected.command, now)

    def poll(self, now: float) -> bytes:
        """The bytes the device sends at time ``now`` [s] (its watchdog is checked first)."""
        with self._lock:
            self._advance(now)
            if not self._connected and (self._next_init is None or now >= self._next_init):
                self._send_init(now)
            due = [out for out in self._outbox if out.due <= now]
            self._outbox = [out for out in self._outbox if out.due > now]
            return b"".join(out.frame for out in due)

    def next_event(self, now: float) -> float:
        """Seconds from ``now`` until :meth:`poll` has something to do (0 = now)."""
        with self._lock:
            times = [out.due for out in self._outbox]
            if not self._connected:
                times.append(now if self._next_init is None else self._next_init)
            elif self._last_valid is not None:
                times.append(self._last_valid + WATCHDOG_TIMEOUT_S)
            return max(0.0, min(times) - now) if times else 1.0

    def state(self) -> RehaStimState:
        """A snapshot (see :class:`RehaStimState`)."""
        with self._lock:
            counters = dict(self._counters)
            counters.update({f"parser_{k}": v for k, v in self._parser.errors.items()})
            return RehaStimState(connected=self._connected, mode=self._mode,
                                 stimulating=self._mode is DeviceMode.STARTED,
                                 channels=dict(self._channels),
                                 last_valid_packet=self._last_valid, counters=counters)

    # ---- the pty pump -----------------------------------------------------------------

    def serve(self, fd: int, stop: threading.Event,
              clock: Callable[[], float] = time.monotonic) -> None:
        """Move bytes between ``fd`` (a pty master) and the emulator until ``stop`` is set.

        Run it in a thread. Keep the pty's slave end open while it runs: with no slave open,
        reads of the master fail (EIO), and the pump then only waits.
        """
        os.set_blocking(fd, False)
        pending = b""
        while not stop.is_set():
            timeout = min(self.next_event(clock()), 0.01)
            readable, _, _ = select.select([fd], [fd] if pending else [], [], timeout)
            if readable:
                data = _read_available(fd)
                if data is None:  # no slave open: nothing to talk to
                    time.sleep(0.01)
                elif data:
                    self.receive(data, clock())
            pending = (pending + self.poll(clock()))[-65536:]
            if pending:
                pending = _write_some(fd, pending)

    # ---- internals --------------------------------------------------------------------

    def _advance(self, now: float) -> None:
        """The watchdog: stop and reset when no valid packet came for 1.2 s."""
        if self._connected and self._last_valid is not None \
                and now - self._last_valid > WATCHDOG_TIMEOUT_S:
            self._counters["watchdog_expiries"] += 1
            self._stop_stimulation(now)
            self._mode = DeviceMode.START
            self._init = None
            self._channels = {}
            self._connected = False
            self._next_init = self._last_valid + WATCHDOG_TIMEOUT_S

    def _muted(self) -> bool:
        limit = self._faults.no_ack_after
        return limit is not None and self._replies >= limit

    def _send_init(self, now: float) -> None:
        self._next_init = now + INIT_INTERVAL_S
        if self._muted():
            return
        frame = build_frame(self._device_number, Command.Init, bytes((self._version,)))
        self._device_number = (self._device_number + 1) % 256
        self._outbox.append(_Outgoing(now, frame))
        self._counters["inits_sent"] += 1

    def _reply(self, now: float, number: int, command: int, data: bytes) -> None:
        """Queue a reply after the latency, through the no-ack and garbage faults."""
        muted = self._muted()
        self._replies += 1
        if muted:
            self._counters["replies_suppressed"] += 1
            return
        frame = build_frame(number, command, data)
        limit = self._faults.garbage_after
        if limit is not None and self._replies > limit:
            frame = frame[:2] + bytes((frame[2] ^ 0xFF,)) + frame[3:]  # wrong checksum
            self._counters["replies_corrupted"] += 1
        self._counters["replies"] += 1
        self._outbox.append(_Outgoing(now + self._faults.latency, frame))

    def _result(self, now: float, packet: Packet, result: int, extra: bytes = b"") -> None:
        ack = ack_command(packet.command)
        if ack is None:
            return
        if result != Result.OK:
            self._counters["error_acks"] += 1
        self._reply(now, packet.number, ack, bytes((signed_byte(result),)) + extra)

    def _error_fault_due(self) -> bool:
        limit = self._faults.error_ack_after
        return limit is not None and self._replies + 1 > limit

    def _handle(self, packet: Packet, now: float) -> None:
        command = packet.command
        if command == Command.InitAck:
            self._on_init_ack(packet, now)
            return
        if command == Command.Watchdog:
            self._counters["watchdogs"] += 1
            return
        if not self._connected:
            self._counters["ignored_not_connected"] += 1
            return
        handler = self._HANDLERS.get(command)
        if handler is None:
            self._counters["unknown_commands"] += 1
            self._reply(now, packet.number, Command.UnknownCommand, bytes((command,)))
            return
        if self._error_fault_due():
            self._result(now, packet, self._faults.error_code)
            return
        handler(self, packet, now)

    def _on_init_ack(self, packet: Packet, now: float) -> None:
        if self._connected:
            self._counters["init_acks_ignored"] += 1
        elif packet.data[:1] == b"\x00":
            self._connected = True
            self._last_valid = now
            self._counters["connections"] += 1
        else:
            self._counters["init_acks_refused"] += 1

    def _answer_rejected(self, number: int | None, command: int | None, now: float) -> None:
        """A corrupt frame of a known command gets its ack with the transfer error."""
        if not self._connected or number is None or command is None:
            return
        ack = ack_command(command)
        if ack is not None:
            self._counters["error_acks"] += 1
            self._reply(now, number, ack, bytes((signed_byte(Result.TRANSFER_ERROR),)))

    def _get_mode(self, packet: Packet, now: float) -> None:
        self._result(now, packet, Result.OK, bytes((int(self._mode),)))

    def _init_channel_list(self, packet: Packet, now: float) -> None:
        if self._mode is DeviceMode.STARTED:
            self._result(now, packet, Result.WRONG_MODE)
            return
        try:
            init = decode_init_channel_list(packet.data)
        except FrameError:
            self._result(now, packet, Result.PARAMETER_ERROR)
            return
        if not _init_in_range(init):
            self._result(now, packet, Result.PARAMETER_ERROR)
            return
        self._init = init
        self._channels = {ch: ChannelOutput(0, 0) for ch in active_channels(init.active_mask)}
        self._mode = DeviceMode.INITIALIZED
        self._result(now, packet, Result.OK)

    def _start_channel_list(self, packet: Packet, now: float) -> None:
        if self._mode is DeviceMode.START or self._init is None:
            self._result(now, packet, Result.WRONG_MODE)
            return
        channels = active_channels(self._init.active_mask)
        try:
            pulses = decode_start_channel_list(packet.data, len(channels))
        except FrameError:
            self._result(now, packet, Result.PARAMETER_ERROR)
            return
        if not all(p.mode <= 2 and p.pulse_width_us <= MAX_PULSE_WIDTH_US
                   and p.current_mA <= MAX_CURRENT_CODE_MA for p in pulses):
            self._result(now, packet, Result.PARAMETER_ERROR)
            return
        self._channels = {ch: _delivered(p.pulse_width_us, p.current_mA)
                          for ch, p in zip(channels, pulses)}
        self._mode = DeviceMode.STARTED
        self._counters["starts"] += 1
        self._apply_to_patient(now)
        self._result(now, packet, Result.OK)

    def _stop_channel_list(self, packet: Packet, now: float) -> None:
        self._stop_stimulation(now)
        self._mode = DeviceMode.START
        self._init = None
        self._channels = {}
        self._counters["stops"] += 1
        self._result(now, packet, Result.OK)

    # ``now``: the patient advances to this instant first, so a pulse acts from the command's
    # arrival, not from the patient's next sample by the board (up to 10 ms later)
    def _stop_stimulation(self, now: float) -> None:
        if self._mode is DeviceMode.STARTED:
            self._patient.set_stimulation(0.0, 0.0, False, now=now)

    def _apply_to_patient(self, now: float) -> None:
        out = self._channels.get(self._ta_channel)
        if out is None:
            self._patient.set_stimulation(0.0, 0.0, False, now=now)
        else:
            self._patient.set_stimulation(float(out.pulse_width_us), float(out.current_mA), True,
                                          now=now)

    _HANDLERS: dict[int, Callable[[RehaStim2Emulator, Packet, float], None]] = {
        Command.GetStimulationMode: _get_mode,
        Command.InitChannelListMode: _init_channel_list,
        Command.StartChannelListMode: _start_channel_list,
        Command.StopChannelListMode: _stop_channel_list,
    }


def _init_in_range(init: ChannelListInit) -> bool:
    """InitChannelListMode's ranges (protocol 4.3)."""
    return (init.low_frequency_factor <= 7 and init.active_mask != 0
            and init.low_frequency_mask & ~init.active_mask == 0
            and MIN_MAIN_INTERVAL_CODED <= init.main_interval_coded <= MAX_MAIN_INTERVAL_CODED
            and init.channel_execution in (0, 1))


def _delivered(pulse_width_us: int, current_mA: int) -> ChannelOutput:
    """What the stimulator delivers for a requested pulse (see the module docstring)."""
    pw = 0 if pulse_width_us == 0 else max(pulse_width_us, MIN_PULSE_WIDTH_US)
    current = min(current_mA - current_mA % CURRENT_STEP_MA, MAX_CURRENT_MA)
    return ChannelOutput(pw, current)


def _read_available(fd: int) -> bytes | None:
    """Read what is there; None when no slave end is open (EIO)."""
    try:
        return os.read(fd, 4096)
    except BlockingIOError:
        return b""
    except OSError as error:
        if error.errno == errno.EIO:
            return None
        raise


def _write_some(fd: int, pending: bytes) -> bytes:
    """Write as much as the pty takes; return the rest (dropped when no slave is open)."""
    try:
        return pending[os.write(fd, pending):]
    except BlockingIOError:
        return pending
    except OSError as error:
        if error.errno == errno.EIO:
            return b""
        raise


def open_pty() -> tuple[int, int, str]:
    """A pseudo-terminal for a serial emulator: ``(master_fd, slave_fd, slave_path)``.

    The slave is put in raw mode at once: until the host's serial library configures it, a new
    pty echoes and edits lines, and would echo the device's bytes back to it. pyserial opens
    the slave path at 460800 baud 8E1 without complaint (a pty ignores both).
    """
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, slave, os.ttyname(slave)
