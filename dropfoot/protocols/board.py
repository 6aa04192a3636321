"""The orthosis I/O board's binary protocol, both ends (``docs/board-protocol.md``).

A frame on the wire is a COBS-encoded packet followed by one ``0x00`` delimiter; a packet is
``type:u8 | seq:u16 LE | body | crc:u16 LE`` with CRC-16/CCITT-FALSE over type, seq and body.
Each direction numbers its frames with one counter, wrapping mod 2**16.

The frame types are frozen dataclasses that check their own ranges, so a frame object is always
sendable and a decoded one always valid. Floats are stored as the float32 the wire carries and
duties as their 1e-4 fixed-point steps, so ``decode(encode(f)) == f`` exactly.

Only the standard library, ``cobs`` and ``crccheck``: the firmware's side is this file's tables.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, fields
from typing import ClassVar, Union

from cobs import cobs
from crccheck.crc import Crc16CcittFalse

__all__ = ["PROTOCOL_VERSION", "SEQ_MODULO", "MAX_ENCODED", "DUTY_SCALE", "PERIOD_US_RANGE",
           "FLAG_FAILSAFE", "FLAG_INFLATE_OPEN", "FLAG_EXHAUST_OPEN",
           "SensorFrame", "CommandFrame", "Heartbeat", "Hello", "Frame",
           "packet", "frame_packet", "encode", "FrameWriter", "FrameReader", "ReaderErrors"]

PROTOCOL_VERSION = 1
SEQ_MODULO = 2**16
DUTY_SCALE = 10_000          # duty 1.0 on the wire
PERIOD_US_RANGE = (1_000, 100_000)   # a valve period longer than the 0.1 s timeout can't be held
FLAG_FAILSAFE = 0x01
FLAG_INFLATE_OPEN = 0x02
FLAG_EXHAUST_OPEN = 0x04
_FLAGS_ALL = FLAG_FAILSAFE | FLAG_INFLATE_OPEN | FLAG_EXHAUST_OPEN
_U32 = 2**32
_FLOAT32 = struct.Struct("<f")
_HEADER = struct.Struct("<BH")
_CRC = struct.Struct("<H")


def _check_int(owner: str, name: str, value: object, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise ValueError(f"{owner}.{name} must be an integer in [{low}, {high}], got {value!r}")


def _float32(owner: str, name: str, value: float) -> float:
    """``value`` rounded to float32, or ValueError if it is not a finite float32."""
    try:
        if math.isfinite(value):
            return _FLOAT32.unpack(_FLOAT32.pack(value))[0]
    except (OverflowError, TypeError, struct.error):
        pass
    raise ValueError(f"{owner}.{name} must be a finite float32, got {value!r}")


@dataclass(frozen=True)
class SensorFrame:
    """Board → host, every sensor period (>= 100 Hz).

    Parameters
    ----------
    t_us : int
        Board time of the sample [us], u32, wraps every 2**32 us (71.6 min).
    shank_pitch, foot_pitch : float
        IMU pitch angles [rad].
    shank_rate, foot_rate : float
        IMU pitch rates [rad/s].
    pressure : float
        PAM gauge pressure [Pa].
    footswitch : bool
        Heel contact.
    flags : int
        Bit 0 failsafe active, bit 1 inflate valve open, bit 2 exhaust valve open, at ``t_us``;
        the other bits are reserved (zero).
    """

    t_us: int
    shank_pitch: float
    foot_pitch: float
    shank_rate: float
    foot_rate: float
    pressure: float
    footswitch: bool = False
    flags: int = 0

    TYPE: ClassVar[int] = 0x01
    _BODY: ClassVar[struct.Struct] = struct.Struct("<I5fBB")
    _FLOATS: ClassVar[tuple[str, ...]] = ("shank_pitch", "foot_pitch", "shank_rate", "foot_rate",
                                          "pressure")

    def __post_init__(self) -> None:
        _check_int("SensorFrame", "t_us", self.t_us, 0, _U32 - 1)
        for name in self._FLOATS:
            object.__setattr__(self, name, _float32("SensorFrame", name, getattr(self, name)))
        if self.footswitch not in (True, False):
            raise ValueError(f"SensorFrame.footswitch must be a bool, got {self.footswitch!r}")
        object.__setattr__(self, "footswitch", bool(self.footswitch))
        _check_int("SensorFrame", "flags", self.flags, 0, _FLAGS_ALL)

    @property
    def failsafe(self) -> bool:
        return bool(self.flags & FLAG_FAILSAFE)

    @property
    def inflate_open(self) -> bool:
        return bool(self.flags & FLAG_INFLATE_OPEN)

    @property
    def exhaust_open(self) -> bool:
        return bool(self.flags & FLAG_EXHAUST_OPEN)

    def _body(self) -> bytes:
        return self._BODY.pack(self.t_us, *(getattr(self, n) for n in self._FLOATS),
                               int(self.footswitch), self.flags)

    @classmethod
    def _from_body(cls, body: bytes) -> SensorFrame:
        t_us, shank, foot, shank_rate, foot_rate, pressure, footswitch, flags = (
            cls._BODY.unpack(body))
        if footswitch > 1:
            raise ValueError(f"SensorFrame.footswitch must be 0 or 1, got {footswitch}")
        return cls(t_us, shank, foot, shank_rate, foot_rate, pressure, bool(footswitch), flags)


@dataclass(frozen=True)
class CommandFrame:
    """Host → board, once per valve period: this period's valve duties.

    Parameters
    ----------
    inflate_duty, exhaust_duty : float
        Valve duties in [0, 1], carried as u16 steps of 1e-4 (stored here rounded to them).
        Their sum may exceed 1: the board then gives the exhaust its duty and the inflate valve
        what is left.
    period_us : int
        Valve period [us], in ``PERIOD_US_RANGE``.
    """

    inflate_duty: float
    exhaust_duty: float
    period_us: int = 25_000

    TYPE: ClassVar[int] = 0x02
    _BODY: ClassVar[struct.Struct] = struct.Struct("<HHI")

    def __post_init__(self) -> None:
        for name in ("inflate_duty", "exhaust_duty"):
            value = getattr(self, name)
            try:
                duty = float(value)
            except (TypeError, ValueError):
                duty = math.nan
            if not 0.0 <= duty <= 1.0:   # also refuses NaN
                raise ValueError(f"CommandFrame.{name} must be in [0, 1], got {value!r}")
            object.__setattr__(self, name, round(duty * DUTY_SCALE) / DUTY_SCALE)
        _check_int("CommandFrame", "period_us", self.period_us, *PERIOD_US_RANGE)

    def _body(self) -> bytes:
        return self._BODY.pack(round(self.inflate_duty * DUTY_SCALE),
                               round(self.exhaust_duty * DUTY_SCALE), self.period_us)

    @classmethod
    def _from_body(cls, body: bytes) -> CommandFrame:
        inflate, exhaust, period_us = cls._BODY.unpack(body)
        return cls(inflate / DUTY_SCALE, exhaust / DUTY_SCALE, period_us)


@dataclass(frozen=True)
class Heartbeat:
    """Both ways, every 0.1 s: the sender's clock [us], u32, wrapping."""

    t_us: int

    TYPE: ClassVar[int] = 0x03
    _BODY: ClassVar[struct.Struct] = struct.Struct("<I")

    def __post_init__(self) -> None:
        _check_int("Heartbeat", "t_us", self.t_us, 0, _U32 - 1)

    def _body(self) -> bytes:
        return self._BODY.pack(self.t_us)

    @classmethod
    def _from_body(cls, body: bytes) -> Heartbeat:
        return cls(*cls._BODY.unpack(body))


@dataclass(frozen=True)
class Hello:
    """Both ways: the sender's protocol version. The board sends one when it starts and in reply
    to the host's (which the host sends when it opens the port). A Hello restarts the receiver's
    sequence check: no gap is counted at it (a rebooted board starts again at 0)."""

    version: int = PROTOCOL_VERSION

    TYPE: ClassVar[int] = 0x04
    _BODY: ClassVar[struct.Struct] = struct.Struct("<B")

    def __post_init__(self) -> None:
        _check_int("Hello", "version", self.version, 0, 255)

    def _body(self) -> bytes:
        return self._BODY.pack(self.version)

    @classmethod
    def _from_body(cls, body: bytes) -> Hello:
        return cls(*cls._BODY.unpack(body))


Frame = Union[SensorFrame, CommandFrame, Heartbeat, Hello]
_TYPES: dict[int, type[SensorFrame] | type[CommandFrame] | type[Heartbeat] | type[Hello]] = {
    t.TYPE: t for t in (SensorFrame, CommandFrame, Heartbeat, Hello)}
_OVERHEAD = _HEADER.size + _CRC.size
# The longest packet COBS-encoded (one code byte per 254 data bytes, at least one) and a margin:
# a longer run without a delimiter is garbage and is dropped rather than buffered.
MAX_ENCODED = 2 * (max(t._BODY.size for t in _TYPES.values()) + _OVERHEAD + 2)


def packet(frame: Frame, seq: int) -> bytes:
    """The packet ``type | seq | body | crc`` of ``frame`` (before COBS).

    Parameters
    ----------
    frame : Frame
        A frame object (already range-checked by its constructor).
    seq : int
        Sequence number in [0, 65535].
    """
    _check_int("packet", "seq", seq, 0, SEQ_MODULO - 1)
    head = _HEADER.pack(frame.TYPE, seq) + frame._body()
    return head + _CRC.pack(Crc16CcittFalse.calc(head))


def frame_packet(data: bytes) -> bytes:
    """The wire bytes of a packet: its COBS encoding and the ``0x00`` delimiter."""
    return cobs.encode(data) + b"\x00"


def encode(frame: Frame, seq: int) -> bytes:
    """The wire bytes of ``frame`` with sequence number ``seq`` (see :func:`packet`)."""
    return frame_packet(packet(frame, seq))


class FrameWriter:
    """One direction's sender: numbers the frames it encodes, wrapping mod 2**16."""

    def __init__(self, seq: int = 0) -> None:
        self.seq = seq

    def encode(self, frame: Frame) -> bytes:
        """The wire bytes of ``frame`` with the next sequence number."""
        data = encode(frame, self.seq)
        self.seq = (self.seq + 1) % SEQ_MODULO
        return data


@dataclass(frozen=True)
class ReaderErrors:
    """A snapshot of a :class:`FrameReader`'s counters.

    Attributes
    ----------
    crc_errors : int
        Packets whose CRC did not match.
    framing_errors : int
        Bad COBS, packets too short or too long (and oversized garbage), unknown types, a body
        of the wrong length for its type, values out of range (NaN, inf, duty > 1, ...).
    seq_gaps : int
        Frames missing between accepted ones, from their sequence numbers.
    seq_repeats : int
        Accepted frames whose sequence number was not ahead of the previous one.
    """

    crc_errors: int = 0
    framing_errors: int = 0
    seq_gaps: int = 0
    seq_repeats: int = 0

    @property
    def total(self) -> int:
        return sum(getattr(self, f.name) for f in fields(self))


class FrameReader:
    """Decodes a byte stream into frames; never raises, resynchronises on the next ``0x00``.

    Parameters
    ----------
    synced : bool
        True if the stream starts at a frame boundary. False when opening a port mid-stream:
        the bytes before the first ``0x00`` are then dropped without counting an error.

    Attributes
    ----------
    frames : int
        Frames accepted so far.
    last_seq : int or None
        Sequence number of the last accepted frame.
    """

    def __init__(self, *, synced: bool = True) -> None:
        self._buffer = bytearray()
        self._dropping = not synced   # discarding up to the next delimiter
        self._counts = {f.name: 0 for f in fields(ReaderErrors)}
        self.frames = 0
        self.last_seq: int | None = None

    def errors(self) -> ReaderErrors:
        """The counters now."""
        return ReaderErrors(**self._counts)

    def feed(self, data: bytes) -> list[Frame]:
        """The frames completed by ``data``, in order; bad ones are counted and dropped."""
        *complete, rest = bytes(data).split(b"\x00")
        out = []
        for part in complete:
            encoded, self._buffer = bytes(self._buffer) + part, bytearray()
            if self._dropping:
                self._dropping = False
                continue
            frame = self._decode(encoded)
            if frame is not None:
                out.append(frame)
        if not self._dropping:
            self._buffer += rest
            if len(self._buffer) > MAX_ENCODED:
                self._counts["framing_errors"] += 1
                self._buffer.clear()
                self._dropping = True
        return out

    def _decode(self, encoded: bytes) -> Frame | None:
        if not encoded:
            return None   # back-to-back delimiters: a sender's resync, not an error
        try:
            kind, seq, body = _unwrap(encoded)
            cls = _TYPES.get(kind)
            if cls is None or len(body) != cls._BODY.size:
                raise _Rejected("framing_errors")
            try:
                frame: Frame = cls._from_body(body)
            except ValueError:   # out of range
                raise _Rejected("framing_errors") from None
        except _Rejected as rejected:
            self._counts[rejected.counter] += 1
            return None
        self._check_seq(seq, restart=cls is Hello)
        self.frames += 1
        return frame

    def _check_seq(self, seq: int, *, restart: bool) -> None:
        if self.last_seq is not None and not restart:
            ahead = (seq - self.last_seq - 1) % SEQ_MODULO
            if ahead < SEQ_MODULO // 2:
                self._counts["seq_gaps"] += ahead
            else:   # at or behind the last one: a repeat (serial lines do not reorder)
                self._counts["seq_repeats"] += 1
        self.last_seq = seq



class _Rejected(Exception):
    """A frame dropped; ``counter`` names the :class:`ReaderErrors` field it counts in."""

    def __init__(self, counter: str) -> None:
        self.counter = counter


def _unwrap(encoded: bytes) -> tuple[int, int, bytes]:
    """``(type, seq, body)`` of one COBS-encoded packet whose CRC matches."""
    try:
        if len(encoded) > MAX_ENCODED:
            raise _Rejected("framing_errors")
        data = cobs.decode(encoded)
    except cobs.DecodeError:
        raise _Rejected("framing_errors") from None
    if len(data) < _OVERHEAD:
        raise _Rejected("framing_errors")
    if Crc16CcittFalse.calc(data[:-_CRC.size]) != _CRC.unpack(data[-_CRC.size:])[0]:
        raise _Rejected("crc_errors")
    kind, seq = _HEADER.unpack(data[:_HEADER.size])
    return kind, seq, data[_HEADER.size:-_CRC.size]
