"""The RehaStim2 client: the unmodified ``pysciencemode`` library, in a process of its own.

Why a process: ``pysciencemode`` (1.1.5) waits for every acknowledgement in a loop with no
timeout that spins on ``serial.in_waiting`` without sleeping (``RehastimGeneric._get_last_ack``
and ``_read_packet``), and its keep-alive and reader threads are not daemons. In the control
loop's process a device that stops answering would freeze the loop, and burn a core, forever.
In a child process the loop only ever sends a message down a pipe and reads the replies that
are there, so no call here blocks for more than about a millisecond, and a hung child can be
killed.

The worst case: when the child dies or is killed, nothing keeps the link alive and the
RehaStim2 stops stimulating by its own watchdog, 1.2 s after the last valid packet (ScienceMode2
"WatchdogTimeout"). While a hung child is alive its library's watchdog thread still sends
packets, which keep the device stimulating at its last setting: so on :meth:`errors` the
supervisor must :meth:`~StimulatorProcess.kill` it (or :meth:`~StimulatorProcess.safe_stop` it,
which kills at its deadline).

Two things the child adds to the library, each because of a line of it:

* the acknowledgements are checked here: with ``show_log=False`` the library reads them and
  drops them (``init_channel``, ``start_stimulation`` ignore what ``_get_last_ack`` returns and
  its ack checks run only with ``show_log``), so an error or corrupt ack would pass unseen. The
  child wraps the instance's ``_get_last_ack`` to see each ack it returns (nothing else
  changes) and checks it with :func:`dropfoot.protocols.sciencemode.parse_frame`;
* a ``Watchdog`` packet after 0.4 s without one: the library's watchdog thread looks every
  0.8 s and sends only if nothing was sent for 0.8 s, so after the last command up to 1.6 s
  pass without a packet, more than the device's 1.2 s (a RehaStim2 idle after
  ``start_stimulation`` drops the link; measured with the emulator).

And one safety net: with no update for ``hold_timeout_s`` (the control loop stalled but alive),
the child sets the amplitude to 0 itself and reports it.

Units are the device's: pulse width [us], current [mA]. ``update`` clamps to the RehaStim2's
ranges (the supervisor clamps first; this is the last guard) and sends a pulse width under
20 us as amplitude 0 (pulse width 0, current 0), never as 20 us: the stimulator turns 1..19 us
into 20 us (the protocol's "[20, 500] us, if pw < 20 then pw = 20", quoted in
pysciencemode's docstrings; the library itself sends the value unchanged), so a controller
asking for 5 us, meaning almost nothing, would get 20 us at the full current.
"""
from __future__ import annotations

import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from typing import Any

from dropfoot.protocols.sciencemode import (
    CURRENT_MA,
    CURRENT_STEP_MA,
    PULSE_WIDTH_US,
    Command,
    FrameError,
    parse_frame,
)

__all__ = ["StimulatorProcess", "AckReport", "StimulatorIssue", "to_device_units",
           "MIN_PULSE_WIDTH_US", "MAX_PULSE_WIDTH_US", "MAX_CURRENT_MA", "CURRENT_STEP_MA"]

MIN_PULSE_WIDTH_US, MAX_PULSE_WIDTH_US = PULSE_WIDTH_US
MAX_CURRENT_MA = CURRENT_MA[1]
KEEPALIVE_S = 0.4        # a Watchdog packet after this long without a packet (device: 1.2 s)
MAX_IN_FLIGHT = 64       # unacknowledged updates beyond which update() stops sending
CHILD_NICE = 10          # the child's niceness (see _child_main)


def to_device_units(pulse_width_us: float, current_mA: float) -> tuple[int, int]:
    """The command the stimulator gets for a request: ``(pulse_width_us, current_mA)``, ints.

    The pulse width is rounded and clamped to 500 us, and below 20 us becomes amplitude 0:
    ``(0, 0)`` (see the module docstring). The current is clamped to [0, 126] mA and rounded
    down to the 2 mA step. A non-finite value gives ``(0, 0)``.
    """
    if not (math.isfinite(pulse_width_us) and math.isfinite(current_mA)):
        return 0, 0
    pw = min(int(round(pulse_width_us)), MAX_PULSE_WIDTH_US)
    if pw < MIN_PULSE_WIDTH_US:
        return 0, 0
    current = int(min(max(current_mA, 0.0), MAX_CURRENT_MA))
    return pw, current - current % CURRENT_STEP_MA


@dataclass(frozen=True)
class AckReport:
    """One acknowledgement the child received.

    Attributes
    ----------
    seq : int
        The update it answers (0: setup and stop commands).
    command : str
        The ack's command name (``StartChannelListModeAck``, ...), or what came instead.
    result : int
        Its result code (0 = success; -1..-8 as in ScienceMode2), or None for a corrupt ack.
    ok : bool
        The expected ack, intact, with result 0.
    latency_s : float
        From the library call to its return with the ack [s] (measured in the child).
    acked_at : float
        ``time.monotonic()`` when the ack was back (system-wide clock).
    round_trip_s : float or None
        From :meth:`StimulatorProcess.update` to the ack [s] (None for seq 0).
    written_at : float or None
        ``time.monotonic()`` when the call's command was written to the port (its last write
        before the ack), or None if it wrote nothing. The client runs niced, so this can
        trail :meth:`StimulatorProcess.update` by milliseconds on a busy machine.
    """

    seq: int
    command: str
    result: int | None
    ok: bool
    latency_s: float
    acked_at: float
    round_trip_s: float | None = None
    written_at: float | None = None


@dataclass(frozen=True)
class StimulatorIssue:
    """Something the supervisor must act on. ``kind`` is one of ``child_died``,
    ``start_timeout``, ``ack_timeout``, ``error_ack``, ``corrupt_ack``, ``unexpected_ack``,
    ``library_exception``, ``hold_timeout``, ``overflow``, ``stop_timeout``; ``t`` is
    ``time.monotonic()``."""

    kind: str
    message: str
    t: float


@dataclass(frozen=True)
class _ChildConfig:
    port: str
    channel: int
    stimulation_interval_ms: int
    hold_timeout_s: float | None


class StimulatorProcess:
    """pysciencemode's ``Rehastim2`` driven from a child process; every call returns at once.

    Calls take about 0.3 ms (a pipe write or a non-blocking read); :meth:`start` about 10 ms
    (it creates the process: call it before the loop), :meth:`join` blocks (teardown only).

    Worst case: when the child dies or is killed, the RehaStim2 stops stimulating by its own
    watchdog, 1.2 s after the last valid packet. A hung but living child may keep it
    stimulating (its library's watchdog thread still sends), so on :meth:`errors` kill it.

    Parameters
    ----------
    port : str
        Serial port of the RehaStim2 (or the emulator's pty slave path).
    channel : int
        Stimulation channel 1..8 (the tibialis anterior).
    current_mA : float
        Current used by :meth:`update` when none is given [mA].
    stimulation_interval_ms : int
        Main stimulation interval, 8..1025 ms (25 ms = 40 Hz, the loop's period).
    ack_timeout_s : float
        An update not acknowledged within this time is an ``ack_timeout`` issue. The
        protocol's longest response is 100 ms, and an update may wait behind the one in
        progress.
    start_timeout_s : float
        Connecting, initialising and starting must finish within this time (the device's
        ``Init`` comes every 0.5 s).
    stop_timeout_s : float
        :meth:`safe_stop` kills the child if the stop is not confirmed by then.
    hold_timeout_s : float or None
        With no update for this long while the amplitude is not 0, the child sets it to 0
        (None: never).
    """

    def __init__(self, port: str, channel: int = 1, current_mA: float = 0.0,
                 stimulation_interval_ms: int = 25, *, ack_timeout_s: float = 0.25,
                 start_timeout_s: float = 5.0, stop_timeout_s: float = 0.5,
                 hold_timeout_s: float | None = 0.5):
        if not 1 <= channel <= 8:
            raise ValueError(f"channel must be 1..8 (RehaStim2), got {channel}")
        if not 8 <= stimulation_interval_ms <= 1025:
            raise ValueError(f"stimulation_interval_ms must be in [8, 1025] ms (RehaStim2), "
                             f"got {stimulation_interval_ms}")
        if not 0.0 <= current_mA <= MAX_CURRENT_MA:
            raise ValueError(f"current_mA must be in [0, {MAX_CURRENT_MA}] mA, got {current_mA}")
        self._config = _ChildConfig(port, channel, int(stimulation_interval_ms), hold_timeout_s)
        self.current_mA = current_mA
        self._ack_timeout = ack_timeout_s
        self._start_timeout = start_timeout_s
        self._stop_timeout = stop_timeout_s
        self._process: Any = None
        self._commands: Connection | None = None
        self._reports: Connection | None = None
        self._started_at: float | None = None
        self._ready = False
        self._stop_deadline: float | None = None
        self._stop_confirmed = False
        self._killed = False
        self._seq = 0
        self._unacked: deque[tuple[int, float]] = deque()
        self._acks: list[AckReport] = []
        self._issues: list[StimulatorIssue] = []
        self._reported: set[tuple[str, int]] = set()

    # ---- lifecycle ----------------------------------------------------------------------

    def start(self) -> None:
        """Start the child: it connects, initialises the channel and starts stimulating at
        amplitude 0. Returns at once; :attr:`ready` says when it is done."""
        if self._process is not None:
            raise RuntimeError("StimulatorProcess.start() was already called")
        ctx = multiprocessing.get_context("spawn")
        commands_r, self._commands = ctx.Pipe(duplex=False)
        self._reports, reports_w = ctx.Pipe(duplex=False)
        self._process = ctx.Process(target=_child_main, args=(commands_r, reports_w,
                                                              self._config),
                                    name="rehastim2-client", daemon=True)
        self._process.start()
        commands_r.close()  # the child holds them now: EOF reaches each side when one dies
        reports_w.close()
        self._started_at = time.monotonic()

    def update(self, pulse_width_us: float, current_mA: float | None = None) -> int | None:
        """Send a new pulse width [us] (and current [mA]; default: ``current_mA``).

        Clamped by :func:`to_device_units`. Not sent before :attr:`ready`, after
        :meth:`safe_stop`, or with :data:`MAX_IN_FLIGHT` updates unanswered.

        Returns
        -------
        int or None
            The update's sequence number (see :class:`AckReport`), or None when not sent.
        """
        self._service()
        if not self._ready or self._stop_deadline is not None or not self.alive \
                or self._commands is None:
            return None
        if len(self._unacked) >= MAX_IN_FLIGHT:
            self._issue("overflow", f"{MAX_IN_FLIGHT} updates unacknowledged; not sending", 0)
            return None
        current = self.current_mA if current_mA is None else current_mA
        pw, mA = to_device_units(pulse_width_us, current)
        self._seq += 1
        now = time.monotonic()
        try:
            self._commands.send(("update", self._seq, pw, mA, now))
        except (BrokenPipeError, OSError) as exc:   # the child is gone: an issue, not a raise
            self._issue("child_died", f"the stimulator process is gone ({exc})", -1)
            return None
        self._unacked.append((self._seq, now))
        return self._seq

    def poll_acks(self) -> list[AckReport]:
        """The acknowledgements reported since the last call, oldest first."""
        self._service()
        acks, self._acks = self._acks, []
        return acks

    def errors(self) -> list[StimulatorIssue]:
        """Every issue so far (child death, missing or bad acks, ...), oldest first."""
        self._service()
        return list(self._issues)

    def safe_stop(self) -> None:
        """Amplitude 0 (``pause_stimulation``), then ``end_stimulation``, in the child.

        Returns at once; :attr:`stop_confirmed` says when both were sent. If that has not
        happened within ``stop_timeout_s``, the next call to any method kills the child (the
        device then stops by its own 1.2 s watchdog)."""
        if self._stop_deadline is not None:
            return
        self._stop_deadline = time.monotonic() + self._stop_timeout
        if self._commands is not None and self.alive:
            try:
                self._commands.send(("stop",))
            except (BrokenPipeError, OSError):
                pass
        self._service()

    def kill(self) -> None:
        """Kill the child now (SIGKILL); the device stops by its 1.2 s watchdog."""
        self._killed = True
        if self._process is not None and self._process.exitcode is None:
            self._process.kill()

    def join(self, timeout_s: float = 2.0) -> bool:
        """Block until the child has exited (for teardown, never in the loop); kill it at the
        deadline. Returns True for a confirmed stop and a clean exit."""
        if self._process is None:
            return False
        deadline = time.monotonic() + timeout_s
        while self._process.exitcode is None and time.monotonic() < deadline:
            self._service()
            time.sleep(0.005)
        if self._process.exitcode is None:
            self.kill()
        self._process.join(1.0)
        self._service()
        for conn in (self._commands, self._reports):
            if conn is not None:
                conn.close()
        self._commands = self._reports = None
        return self._stop_confirmed and self._process.exitcode == 0

    @property
    def ready(self) -> bool:
        """Connected, initialised and stimulating at amplitude 0: updates are accepted."""
        self._service()
        return self._ready

    @property
    def stop_confirmed(self) -> bool:
        """The child reported pause and end of stimulation acknowledged."""
        self._service()
        return self._stop_confirmed

    @property
    def alive(self) -> bool:
        """The child process is running."""
        return self._process is not None and self._process.exitcode is None

    @property
    def pid(self) -> int | None:
        """The child's process id."""
        return None if self._process is None else self._process.pid

    # ---- the parent's bookkeeping -------------------------------------------------------

    def _service(self) -> None:
        """Read the child's reports and check deadlines: a few microseconds when idle."""
        self._drain()
        now = time.monotonic()
        if self._process is None:
            return
        if self._process.exitcode is not None:
            self._drain()
            if not self._killed and self._stop_deadline is None:
                self._issue("child_died", f"child exited with code {self._process.exitcode}", 0)
        elif not self._ready and self._started_at is not None \
                and now - self._started_at > self._start_timeout:
            self._issue("start_timeout", f"not started within {self._start_timeout} s", 0)
        if self._unacked and now - self._unacked[0][1] > self._ack_timeout \
                and self._stop_deadline is None:
            seq = self._unacked[0][0]
            self._issue("ack_timeout", f"update {seq} not acknowledged within "
                                       f"{self._ack_timeout * 1e3:.0f} ms", seq)
        if self._stop_deadline is not None and not self._stop_confirmed \
                and now > self._stop_deadline and self.alive:
            self._issue("stop_timeout", f"stop not confirmed within {self._stop_timeout} s; "
                                        "killed", 0)
            self.kill()

    def _drain(self) -> None:
        conn = self._reports
        if conn is None:
            return
        try:
            while conn.poll(0):
                self._on_report(conn.recv())
        except (EOFError, OSError):
            pass

    def _on_report(self, message: tuple) -> None:
        kind = message[0]
        if kind == "ready":
            self._ready = True
        elif kind == "ack":
            report: AckReport = message[1]
            self._on_ack(report)
        elif kind == "issue":
            self._issues.append(message[1])
        elif kind == "stopped":
            self._stop_confirmed = bool(message[1])

    def _on_ack(self, report: AckReport) -> None:
        sent = next((t for s, t in self._unacked if s == report.seq), None)
        while self._unacked and self._unacked[0][0] <= report.seq:
            self._unacked.popleft()
        if sent is not None:
            report = replace(report, round_trip_s=report.acked_at - sent)
        self._acks.append(report)

    def _issue(self, kind: str, message: str, key: int) -> None:
        """Record an issue once per (kind, key)."""
        if (kind, key) not in self._reported:
            self._reported.add((kind, key))
            self._issues.append(StimulatorIssue(kind, message, time.monotonic()))


# ---- the child process ---------------------------------------------------------------------

class _Inbox:
    """The child's view of the parent's commands: the latest update, a stop request, and
    when the parent was last heard of. Filled by a thread, so that the pipe never fills even
    while the library spins waiting for an ack."""

    def __init__(self, conn: Connection):
        self._conn = conn
        self._cond = threading.Condition()
        self.update: tuple[int, int, int, float] | None = None
        self.stop = False
        self.last_update = time.monotonic()

    def run(self) -> None:
        while True:
            try:
                message = self._conn.recv()
            except (EOFError, OSError):  # the parent is gone: stop
                message = ("stop",)
            with self._cond:
                if message[0] == "update":
                    self.update = message[1:]
                    self.last_update = time.monotonic()
                else:
                    self.stop = True
                self._cond.notify()
            if message[0] == "stop":
                return

    def wait(self, timeout: float) -> tuple[int, int, int, float] | None:
        """The pending update (taken), or None after ``timeout`` or on a stop request."""
        with self._cond:
            if self.update is None and not self.stop:
                self._cond.wait(timeout)
            if self.stop:
                return None
            update, self.update = self.update, None
            return update


class _AckTap:
    """Sees every packet the library's ``_get_last_ack`` returns (the library drops them)."""

    def __init__(self, stim: Any):
        self._inner = stim._get_last_ack
        self.packets: list[tuple[bytes, float]] = []
        stim._get_last_ack = self._tapped

    def _tapped(self, init: bool = False) -> Any:
        packet = self._inner(init=init)
        self.packets.append((bytes(packet), time.monotonic()))
        return packet

    def take(self) -> list[tuple[bytes, float]]:
        packets, self.packets = self.packets, []
        return packets


class _WriteTap:
    """Sees when the library writes to its port (the library does not say)."""

    def __init__(self, port: Any):
        self._inner = port.write
        self.last: float | None = None
        port.write = self._tapped

    def _tapped(self, data: bytes) -> Any:
        written = self._inner(data)
        self.last = time.monotonic()
        return written

    def take(self) -> float | None:
        last, self.last = self.last, None
        return last


class _Child:
    """The loop of the child process."""

    def __init__(self, reports: Connection, config: _ChildConfig):
        from pysciencemode import Channel, Device, Modes

        self._reports = reports
        self._config = config
        self._channel = Channel(mode=Modes.SINGLE, no_channel=config.channel, amplitude=0,
                                pulse_width=0, device_type=Device.Rehastim2)
        self._amplitude = (0, 0)
        self.stim: Any = None
        self._tap: _AckTap | None = None
        self._writes: _WriteTap | None = None

    def send(self, *message: Any) -> None:
        self._reports.send(message)

    def issue(self, kind: str, message: str) -> None:
        self.send("issue", StimulatorIssue(kind, message, time.monotonic()))

    def connect(self) -> None:
        from pysciencemode import Rehastim2

        self.stim = Rehastim2(self._config.port, show_log=False)
        self._tap = _AckTap(self.stim)
        self._writes = _WriteTap(self.stim.port)
        self._call(0, [Command.StopChannelListModeAck, Command.InitChannelListModeAck],
                   lambda: self.stim.init_channel(
                       stimulation_interval=self._config.stimulation_interval_ms,
                       list_channels=[self._channel]))

    def start(self) -> None:
        self._apply(0, 0, 0)
        self.send("ready")

    def run(self, inbox: _Inbox) -> None:
        hold = self._config.hold_timeout_s
        while True:
            update = inbox.wait(KEEPALIVE_S / 4)
            if inbox.stop:
                return
            if update is not None:
                seq, pw, mA, _sent = update
                self._apply(seq, pw, mA)
            elif hold is not None and self._amplitude != (0, 0) \
                    and time.monotonic() - inbox.last_update > hold:
                self.issue("hold_timeout", f"no update for {hold} s: amplitude set to 0")
                self._apply(0, 0, 0)
            if time.time() - self.stim.time_last_cmd > KEEPALIVE_S:
                self._keepalive()

    def stop(self) -> bool:
        """Amplitude 0, then end the stimulation; True when both acks were fine."""
        if self.stim is None:  # never connected: nothing was confirmed
            return False
        ok = True
        if self.stim.list_channels:
            ok = self._call(0, [Command.StartChannelListModeAck], self.stim.pause_stimulation)
        return self._call(0, [Command.StopChannelListModeAck], self.stim.end_stimulation) and ok

    def _apply(self, seq: int, pw: int, mA: int) -> None:
        self._channel.set_amplitude(mA)
        self._channel.set_pulse_width(pw)
        self._call(seq, [Command.StartChannelListModeAck],
                   lambda: self.stim.start_stimulation(upd_list_channels=[self._channel]))
        self._amplitude = (pw, mA)

    def _keepalive(self) -> None:
        from pysciencemode.utils import packet_construction

        self.stim.send_generic_packet("Watchdog",
                                      packet_construction(self.stim.packet_count, "Watchdog"))

    def _call(self, seq: int, expected: list[int], call: Any) -> bool:
        """Run a library call and report each ack it read; True when all were as expected."""
        assert self._tap is not None and self._writes is not None
        self._tap.take()
        self._writes.take()
        t0 = time.monotonic()
        call()
        ok = True
        packets = self._tap.take()
        written = self._writes.take()
        for i, (raw, t) in enumerate(packets):
            want = expected[i] if i < len(expected) else None
            ok = self._report_ack(seq, raw, want, t - t0, t, written) and ok
        return ok and len(packets) == len(expected)

    def _report_ack(self, seq: int, raw: bytes, expected: int | None, latency: float,
                    t: float, written: float | None) -> bool:
        try:
            packet = parse_frame(raw)
        except FrameError as error:
            self.issue("corrupt_ack", f"ack of update {seq} is corrupt ({error.reason}): "
                                      f"{raw.hex(' ')}")
            self.send("ack", AckReport(seq, "corrupt", None, False, latency, t,
                                       written_at=written))
            return False
        result = int.from_bytes(packet.data[:1], "big", signed=True) if packet.data else None
        ok = packet.command == expected and result == 0
        if packet.command != expected:
            self.issue("unexpected_ack", f"expected {_name(expected)} for update {seq}, got "
                                         f"{packet.name}")
        elif result != 0:
            self.issue("error_ack", f"{packet.name} for update {seq} has result {result}")
        self.send("ack", AckReport(seq, packet.name, result, ok, latency, t,
                                   written_at=written))
        return ok


def _name(command: int | None) -> str:
    return "nothing" if command is None else Command(command).name


def _child_main(commands: Connection, reports: Connection, config: _ChildConfig) -> None:
    """Entry point of the child process (spawned: it imports this module afresh)."""
    sys.stdout = open(os.devnull, "w")  # the library prints "thread started" unconditionally
    # The library spins while it waits for an ack: niced, it never takes a core from the loop.
    os.nice(CHILD_NICE)
    inbox = _Inbox(commands)
    # Ctrl-C reaches the whole process group: the parent decides what happens.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # SIGTERM (multiprocessing's exit handler terminates daemon children): stop cleanly, but
    # leave within 0.5 s even when the library hangs, as that handler then joins.
    signal.signal(signal.SIGTERM, lambda _signum, _frame: _terminate(inbox))
    threading.Thread(target=inbox.run, name="commands", daemon=True).start()
    child = _Child(reports, config)
    code = 0
    try:
        child.connect()
        if not inbox.stop:
            child.start()
            child.run(inbox)
        child.send("stopped", child.stop())
    except Exception as error:  # the library raises bare RuntimeError/ValueError/IndexError
        code = 1
        child.issue("library_exception", f"{type(error).__name__}: {error}")
        _bounded_stop(child)
    finally:
        reports.close()
        # The library's watchdog and reader threads are not daemons: leave without them.
        os._exit(code)


def _terminate(inbox: _Inbox) -> None:
    inbox.stop = True  # no lock in a signal handler; the loop looks every 0.1 s
    timer = threading.Timer(0.5, os._exit, (3,))
    timer.daemon = True
    timer.start()


def _bounded_stop(child: _Child) -> None:
    """After a library exception: try the stop sequence, but give it 0.3 s at most."""
    timer = threading.Timer(0.3, os._exit, (2,))
    timer.daemon = True
    timer.start()
    try:
        child.send("stopped", child.stop())
    except Exception:  # noqa: BLE001 - the library is in an unknown state; the device's
        pass           # watchdog is the fallback
    timer.cancel()
