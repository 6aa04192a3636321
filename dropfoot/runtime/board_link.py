"""The host side of the orthosis I/O board link (``docs/board-protocol.md``).

:class:`BoardLink` opens the serial port, keeps the latest sensor frame (with the host's
``time.monotonic()`` when it arrived) from a reader thread, and sends commands and heartbeats.
The control loop never waits on the board: :meth:`BoardLink.latest` returns at once, and a send
costs one write. Staleness is the caller's to judge from the receive time (a link that never
received anything reports ``-inf``, so its age is infinite).
"""
from __future__ import annotations

import math
import os
import select
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from typing import Protocol, Union

import serial

from dropfoot.protocols.board import (
    CommandFrame,
    Frame,
    FrameReader,
    FrameWriter,
    Heartbeat,
    Hello,
    SensorFrame,
)

__all__ = ["BoardLink", "LinkErrors", "SerialLike", "DEFAULT_BAUDRATE"]

# 33 bytes a sensor frame at 100 Hz plus heartbeats: about 3.4 kB/s, 7 % of 460800 baud, and
# 0.7 ms on the line per frame (2.9 ms at 115200).
DEFAULT_BAUDRATE = 460_800
_RECENT_FRAMES = 64
_READ_WAIT = 0.01   # the reader thread's longest wait [s]: bounds close()'s join


class SerialLike(Protocol):
    """What :class:`BoardLink` needs of a pyserial ``Serial`` (opened with ``timeout=0``)."""

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int | None: ...

    def close(self) -> None: ...


Port = Union[str, int, SerialLike]


class _PortClosed(OSError):
    """The other end closed the line (end of file)."""


@dataclass(frozen=True)
class LinkErrors:
    """A snapshot of the link's error counters.

    Attributes
    ----------
    crc_errors, framing_errors, seq_gaps, seq_repeats : int
        The reader's (:class:`dropfoot.protocols.board.ReaderErrors`).
    io_errors : int
        Failed reads and writes, the port closed by the other end included.
    io_error : str
        The last I/O error's message ("" if none).
    """

    crc_errors: int = 0
    framing_errors: int = 0
    seq_gaps: int = 0
    seq_repeats: int = 0
    io_errors: int = 0
    io_error: str = ""


class _FdPort:
    """An open file descriptor (a pty slave or a tty), put in raw mode if it is a terminal."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        try:   # a terminal in its default (cooked) mode would echo and edit the bytes
            tty.setraw(fd, termios.TCSANOW)
        except termios.error:
            pass

    def read(self, wait: float) -> bytes:
        readable, _, _ = select.select([self.fd], [], [], wait)
        if not readable:
            return b""
        data = os.read(self.fd, 4096)
        if not data:
            raise _PortClosed("board port closed (end of file)")
        return data

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view):]

    def close(self) -> None:
        os.close(self.fd)


class _SerialPort:
    """A pyserial ``Serial`` (or an object like it) opened with ``timeout=0``."""

    def __init__(self, serial: SerialLike) -> None:
        self.serial = serial

    def read(self, wait: float) -> bytes:
        fileno = getattr(self.serial, "fileno", None)
        if fileno is not None:
            select.select([fileno()], [], [], wait)
        data = self.serial.read(4096)
        if not data and fileno is None:
            time.sleep(min(wait, 0.002))   # no descriptor to wait on: poll
        return bytes(data)

    def write(self, data: bytes) -> None:
        self.serial.write(data)

    def close(self) -> None:
        self.serial.close()


class BoardLink:
    """The host's link to the I/O board.

    Parameters
    ----------
    port : str, int or serial-like
        A serial port name (opened with pyserial, ``timeout=0``), an open file descriptor
        (a terminal is put in raw mode), or an open pyserial-like object.
    baudrate : int
        Baud rate when ``port`` is a name.

    Notes
    -----
    The link closes in :meth:`close` only a port it opened itself (from a name). It sends a
    delimiter and a :class:`Hello` on opening; the board's Hello in reply sets
    :attr:`board_version`.
    """

    def __init__(self, port: Port, *, baudrate: int = DEFAULT_BAUDRATE) -> None:
        self._owns = isinstance(port, str)
        self._port = _open(port, baudrate)
        self._reader = FrameReader(synced=False)   # the board may be mid-frame
        self._writer = FrameWriter()
        self._lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._latest: tuple[SensorFrame | None, float] = (None, -math.inf)
        # every sensor frame since the last drain(), for a caller that needs each sample
        # (the gait trigger), not only the newest; bounded: a caller that never drains
        self._recent: deque[tuple[SensorFrame, float]] = deque(maxlen=_RECENT_FRAMES)
        self._heartbeat: tuple[Heartbeat | None, float] = (None, -math.inf)
        self._sensor_frames = 0
        self._io_errors = 0
        self._io_error = ""
        self.board_version: int | None = None
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="board-link-reader", daemon=True)
        self._thread.start()
        self._send(Hello(), lead=b"\x00")

    def __enter__(self) -> BoardLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the caller's side -------------------------------------------------------------------
    def latest(self) -> tuple[SensorFrame | None, float]:
        """The latest sensor frame and its host receive time (``time.monotonic()``, s).

        Returns ``(None, -inf)`` before the first one.
        """
        with self._lock:
            return self._latest

    def drain(self) -> list[tuple[SensorFrame, float]]:
        """Every sensor frame received since the last call, oldest first, each with its
        host receive time (at most the newest 64: 0.64 s at 100 Hz)."""
        with self._lock:
            frames = list(self._recent)
            self._recent.clear()
        return frames

    def latest_heartbeat(self) -> tuple[Heartbeat | None, float]:
        """The board's latest heartbeat and its host receive time, as :meth:`latest`."""
        with self._lock:
            return self._heartbeat

    @property
    def sensor_frames(self) -> int:
        """Sensor frames received so far."""
        with self._lock:
            return self._sensor_frames

    @property
    def alive(self) -> bool:
        """True while the reader thread runs (it stops at a read error or at :meth:`close`)."""
        return self._thread.is_alive()

    def send_command(self, inflate: float, exhaust: float, period_us: int = 25_000) -> bool:
        """Send this period's valve duties.

        Parameters
        ----------
        inflate, exhaust : float
            Duties in [0, 1] (the board gives the exhaust priority if their sum exceeds 1).
        period_us : int
            Valve period [us].

        Returns
        -------
        bool
            False if the write failed (counted in :meth:`errors`) or the link is closed.

        Raises
        ------
        ValueError
            For a duty or period out of range (a caller's bug: nothing is sent).
        """
        return self._send(CommandFrame(inflate, exhaust, period_us))

    def send_heartbeat(self) -> bool:
        """Send a heartbeat with the host's clock; False as :meth:`send_command`."""
        return self._send(Heartbeat(time.monotonic_ns() // 1000 % 2**32))

    def errors(self) -> LinkErrors:
        """The reader's counters and the I/O errors, now."""
        with self._lock:
            e = self._reader.errors()
            return LinkErrors(e.crc_errors, e.framing_errors, e.seq_gaps, e.seq_repeats,
                              self._io_errors, self._io_error)

    def close(self) -> None:
        """Stop the reader thread; close the port if the link opened it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join()
        if self._owns:
            with self._write_lock:
                self._port.close()

    # -- inside ------------------------------------------------------------------------------
    def _send(self, frame: Frame, lead: bytes = b"") -> bool:
        with self._write_lock:
            if self._closed:
                return False
            data = lead + self._writer.encode(frame)
            try:
                self._port.write(data)
            except OSError as exc:   # pyserial's SerialException is an OSError too
                self._io_failed(exc)
                return False
        return True

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._port.read(_READ_WAIT)
            except (OSError, ValueError) as exc:   # ValueError: a descriptor closed under us
                self._io_failed(exc)
                return
            if data:
                self._take(data, time.monotonic())

    def _take(self, data: bytes, now: float) -> None:
        with self._lock:
            for frame in self._reader.feed(data):
                if isinstance(frame, SensorFrame):
                    self._latest = (frame, now)
                    self._recent.append((frame, now))
                    self._sensor_frames += 1
                elif isinstance(frame, Heartbeat):
                    self._heartbeat = (frame, now)
                elif isinstance(frame, Hello):
                    self.board_version = frame.version

    def _io_failed(self, exc: Exception) -> None:
        with self._lock:
            self._io_errors += 1
            self._io_error = f"{type(exc).__name__}: {exc}"


def _open(port: Port, baudrate: int) -> _FdPort | _SerialPort:
    if isinstance(port, str):
        return _SerialPort(serial.Serial(port, baudrate=baudrate, timeout=0))
    if isinstance(port, int):
        return _FdPort(port)
    return _SerialPort(port)
