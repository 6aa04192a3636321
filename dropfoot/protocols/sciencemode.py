"""ScienceMode2 framing (Hasomed RehaStim2), for the device side and for checking what the host
library (``pysciencemode``) receives.

A frame on the wire (ScienceMode2 description and protocol v1.24, 2012-12-12, section 2.2)::

    0xF0 | 0x81 crc^0x55 | 0x81 len^0x55 | packet number | command | command data | 0x0F

* The checksum and the length are one byte each but are *always* stuffed (two bytes each), so
  the packet number and the command sit at fixed offsets 5 and 6 and the data starts at 7.
* Both are computed over the *stuffed* bytes between the length and the stop byte ("the
  stuffed packet number, the command and the command data"); the checksum is CRC-8 with the
  polynomial x^8 + x^2 + x + 1 (0x07, init 0, no reflection: crccheck's ``Crc8``).
* A data byte equal to one of :data:`STUFFED_BYTES` is sent as ``0x81, byte ^ 0x55``.

Where this follows ``pysciencemode`` (1.1.5) rather than the protocol text (see
``docs/sciencemode.md`` for the source lines):

* the stuffed set is the library's ``[0xF0, 0x0F, 0x81, 0x55, 0x0A]`` (the protocol names only
  start, stop and stuffing byte); :class:`FrameParser` undoes any ``0x81`` escape, so either
  peer's set parses;
* the library "stuffs" a special packet number or command *in place* (XOR 0x55, no escape byte)
  and reads replies at the fixed offsets 5, 6 and 7 without unstuffing them. So
  :func:`build_frame` encodes the header the library's way (an escape there would shift the
  offsets the library reads), and :func:`parse_frame` reads an in-place stuffed
  ``GetStimulationMode`` (0x0A sent as 0x5F) back as 0x0A.

Standard library and crccheck only: the emulator (:mod:`dropfoot.devicesim.rehastim`) and the
host side's ack check (:mod:`dropfoot.runtime.stimulator`) both use it.
"""
from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass
from enum import IntEnum

from crccheck.crc import Crc8

from dropfoot.errors import DropfootError

__all__ = ["START_BYTE", "STOP_BYTE", "STUFFING_BYTE", "STUFFING_KEY", "STUFFED_BYTES",
           "MAX_FRAME_BYTES", "Command", "Result", "StimulationErrorCode", "ChannelMode",
           "FrameError", "Packet", "Rejected", "FrameParser", "crc8", "stuff", "unstuff",
           "build_frame", "parse_frame", "ack_command", "signed_byte", "ChannelListInit",
           "ChannelPulse", "decode_init_channel_list", "encode_init_channel_list",
           "decode_start_channel_list", "encode_start_channel_list", "active_channels",
           "PULSE_WIDTH_US", "CURRENT_MA", "CURRENT_STEP_MA"]

PULSE_WIDTH_US = (20, 500)
"""Pulse widths the RehaStim2 delivers besides 0 [us] (ScienceMode2): a command of 1..19 us
comes out as 20 us, so a host sends 0 instead of anything in (0, 20)."""
CURRENT_MA = (0, 126)
"""The RehaStim2's output current [mA] (ScienceMode2, at 1 kOhm; the protocol's byte allows
130)."""
CURRENT_STEP_MA = 2
"""The RehaStim2's current resolution [mA]."""

START_BYTE = 0xF0
STOP_BYTE = 0x0F
STUFFING_BYTE = 0x81
STUFFING_KEY = 0x55
#: The bytes that never travel raw inside a frame (pysciencemode's set, utils.py).
STUFFED_BYTES = frozenset({0xF0, 0x0F, 0x81, 0x55, 0x0A})
#: Longest frame accepted: 5 header bytes, packet number and command, up to 60 data bytes
#: (protocol: "command data < 61 byte"), every one of them possibly stuffed, and the stop byte.
MAX_FRAME_BYTES = 5 + 2 * (2 + 60) + 1
_HEADER_BYTES = 5  # start byte, stuffed checksum (2), stuffed length (2)


class Command(IntEnum):
    """ScienceMode2 command codes; the same values as ``pysciencemode.Rehastim2Commands``
    (a test checks it), restated so this module needs neither numpy nor pyserial."""

    Init = 1
    InitAck = 2
    UnknownCommand = 3
    Watchdog = 4
    GetStimulationMode = 10
    GetStimulationModeAck = 11
    GetMotomedMode = 12
    GetMotomedModeAck = 13
    InitChannelListMode = 30
    InitChannelListModeAck = 31
    StartChannelListMode = 32
    StartChannelListModeAck = 33
    StopChannelListMode = 34
    StopChannelListModeAck = 35
    SinglePulse = 36
    SinglePulseAck = 37
    StimulationError = 38
    InitPhaseTraining = 50
    InitPhaseTrainingAck = 51
    StartPhase = 52
    StartPhaseAck = 53
    PausePhase = 54
    PausePhaseAck = 55
    StopPhaseTraining = 56
    StopPhaseTrainingAck = 57
    PhaseResult = 58
    ActualValues = 60
    SetRotationDirection = 70
    SetRotationDirectionAck = 71
    SetSpeed = 72
    SetSpeedAck = 73
    SetGear = 74
    SetGearAck = 75
    SetKeyboardLock = 76
    SetKeyboardLockAck = 77
    StartBasicTraining = 80
    StartBasicTrainingAck = 81
    PauseBasicTraining = 82
    PauseBasicTrainingAck = 83
    ContinueBasicTraining = 84
    ContinueBasicTrainingAck = 85
    StopBasicTraining = 86
    StopBasicTrainingAck = 87
    MotomedCommandDone = 89
    MotomedError = 90


_COMMAND_CODES = frozenset(int(c) for c in Command)


class Result(IntEnum):
    """The result byte of a response (protocol section 5.1; pysciencemode acks.py decodes the
    same numbers), a signed byte on the wire."""

    OK = 0
    TRANSFER_ERROR = -1
    PARAMETER_ERROR = -2
    WRONG_MODE = -3
    MOTOMED_CONNECTION = -4
    INCOMPATIBLE_VERSION = -5
    INVALID_MOTOMED_TRAINER = -6
    MOTOMED_BUSY = -7
    BUSY = -8


class StimulationErrorCode(IntEnum):
    """The error byte of an unsolicited ``StimulationError`` packet (acks.rehastim_error)."""

    EMERGENCY_SWITCH = -1
    ELECTRODE = -2
    STIMULATION_MODULE = -3


class ChannelMode(IntEnum):
    """Pulse mode of a channel in ``StartChannelListMode`` (``pysciencemode.Modes``; its
    ``NONE`` = 3 is not a RehaStim2 mode)."""

    SINGLE = 0
    DOUBLET = 1
    TRIPLET = 2


class FrameError(DropfootError, ValueError):
    """A frame or a command's data that does not decode; ``reason`` is a short tag."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass(frozen=True)
class Packet:
    """One decoded packet.

    Attributes
    ----------
    number : int
        Packet number byte as received (0..255; an in-place stuffed one stays as sent).
    command : int
        Command code (0..255); a :class:`Command` when known.
    data : bytes
        Command data, unstuffed.
    """

    number: int
    command: int
    data: bytes = b""

    @property
    def name(self) -> str:
        """The command's name, or ``"0x.."`` for an unknown code."""
        return Command(self.command).name if self.command in _COMMAND_CODES else \
            f"0x{self.command:02X}"


@dataclass(frozen=True)
class Rejected:
    """A framed but invalid packet (kept by :class:`FrameParser` so a device can answer it
    with a transfer error). ``number`` and ``command`` are the raw header bytes when the frame
    reached them."""

    reason: str
    number: int | None
    command: int | None


def crc8(data: bytes) -> int:
    """CRC-8, polynomial 0x07, initial value 0, not reflected (ScienceMode2's checksum)."""
    return int(Crc8.calc(data))


def signed_byte(value: int) -> int:
    """A result code (-128..127) as its wire byte (two's complement)."""
    if not -128 <= value <= 255:
        raise ValueError(f"result code {value} does not fit in a byte")
    return value & 0xFF


def _stuff_byte(value: int) -> int:
    return value ^ STUFFING_KEY


def stuff(data: bytes) -> bytes:
    """Escape every byte of ``data`` that is in :data:`STUFFED_BYTES` (0x81, byte ^ 0x55)."""
    out = bytearray()
    for b in data:
        if b in STUFFED_BYTES:
            out += bytes((STUFFING_BYTE, _stuff_byte(b)))
        else:
            out.append(b)
    return bytes(out)


def unstuff(wire: bytes) -> bytes:
    """Undo :func:`stuff`; raises :class:`FrameError` on a dangling or invalid escape."""
    out = bytearray()
    escaped = False
    for b in wire:
        if escaped:
            value = _stuff_byte(b)
            if value not in STUFFED_BYTES:
                raise FrameError("bad_escape", f"0x81 0x{b:02X}")
            out.append(value)
            escaped = False
        elif b == STUFFING_BYTE:
            escaped = True
        elif b in (START_BYTE, STOP_BYTE):
            raise FrameError("raw_special", f"0x{b:02X} inside a frame")
        else:
            out.append(b)
    if escaped:
        raise FrameError("bad_escape", "escape byte at the end")
    return bytes(out)


def _header_byte(value: int) -> int:
    """The library's in-place header stuffing (utils._stuff_packet_byte, no escape byte)."""
    return _stuff_byte(value) if value in STUFFED_BYTES else value


def build_frame(number: int, command: int, data: bytes = b"") -> bytes:
    """Encode one packet as pysciencemode's ``packet_construction`` does.

    Parameters
    ----------
    number : int
        Packet number 0..255.
    command : int
        Command code 0..255.
    data : bytes
        Command data (unstuffed), at most 60 bytes.

    Returns
    -------
    bytes
        The frame, start to stop byte.
    """
    if not (0 <= number <= 255 and 0 <= command <= 255):
        raise ValueError(f"packet number {number} and command {command} must be 0..255")
    if len(data) > 60:
        raise ValueError(f"command data is {len(data)} bytes; ScienceMode2 allows at most 60")
    payload = bytes((_header_byte(number), _header_byte(command))) + stuff(data)
    return (bytes((START_BYTE, STUFFING_BYTE, _stuff_byte(crc8(payload)), STUFFING_BYTE,
                   _stuff_byte(len(payload))))
            + payload + bytes((STOP_BYTE,)))


def _decode_command(raw: int) -> int:
    """A command byte: the library sends 0x0A (GetStimulationMode) in place as 0x5F."""
    if raw not in _COMMAND_CODES and _stuff_byte(raw) in STUFFED_BYTES \
            and _stuff_byte(raw) in _COMMAND_CODES:
        return _stuff_byte(raw)
    return raw


def parse_frame(frame: bytes) -> Packet:
    """Decode one complete frame (start to stop byte).

    Raises
    ------
    FrameError
        With ``reason`` one of ``short``, ``framing``, ``length``, ``checksum``,
        ``bad_escape``, ``raw_special``.
    """
    if len(frame) < _HEADER_BYTES + 3:
        raise FrameError("short", f"{len(frame)} bytes")
    if frame[0] != START_BYTE or frame[-1] != STOP_BYTE:
        raise FrameError("framing", "no start or stop byte")
    if frame[1] != STUFFING_BYTE or frame[3] != STUFFING_BYTE:
        raise FrameError("framing", "checksum and length must be stuffed")
    payload = frame[_HEADER_BYTES:-1]
    if _stuff_byte(frame[4]) != len(payload):
        raise FrameError("length", f"says {_stuff_byte(frame[4])}, has {len(payload)}")
    if _stuff_byte(frame[2]) != crc8(payload):
        raise FrameError("checksum", f"says 0x{_stuff_byte(frame[2]):02X}, "
                                     f"computed 0x{crc8(payload):02X}")
    body = unstuff(payload)
    if len(body) < 2:
        raise FrameError("short", "no packet number and command")
    return Packet(number=body[0], command=_decode_command(body[1]), data=body[2:])


class FrameParser:
    """Splits a byte stream into packets; never raises and never returns a corrupt packet.

    The parse is positional, as the frame is: the stuffed checksum and length follow the start
    byte at fixed places, and their values may well be 0xF0 or 0x0F (a checksum of 0x5A goes
    out as 0x81 0x0F), so only the payload can be searched for start and stop bytes. The
    length says where the stop byte must be.

    A frame that fails a check is rejected and the search for a start byte resumes at its
    second byte, so a valid frame right after garbage is never lost; a start or stop byte
    inside the declared payload rejects the frame at once (the protocol's "packet frame
    error"). Rejections are counted in :attr:`errors` by reason (``framing``, ``length``,
    ``restart``, ``checksum``, ``bad_escape``, ``raw_special``, ``short``); ``noise`` counts
    the bytes dropped outside a frame (the rest of a rejected frame included). The rejected
    frames whose checksum or length was wrong are kept (the last 64) for :meth:`pop_rejected`:
    a device answers those with the transfer error.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.errors: Counter[str] = Counter()
        self.packets = 0
        self._rejected: deque[Rejected] = deque(maxlen=64)

    def feed(self, data: bytes) -> list[Packet]:
        """Consume ``data``; return the valid packets completed by it, in order."""
        self._buf += data
        found: list[Packet] = []
        while True:
            start = self._buf.find(START_BYTE)
            if start < 0:
                if self._buf:
                    self.errors["noise"] += len(self._buf)
                    self._buf.clear()
                break
            if start:
                self.errors["noise"] += start
                del self._buf[:start]
            verdict = self._attempt()
            if verdict is None:  # wait for more bytes
                break
            if isinstance(verdict, Packet):
                found.append(verdict)
            else:
                self._reject(verdict)
                del self._buf[:1]  # resume the search after this start byte
        self.packets += len(found)
        return found

    def pop_rejected(self) -> list[Rejected]:
        """The rejected frames with a wrong checksum or length since the last call."""
        out = list(self._rejected)
        self._rejected.clear()
        return out

    @property
    def error_count(self) -> int:
        """All errors so far (noise bytes included)."""
        return sum(self.errors.values())

    @property
    def pending(self) -> int:
        """Bytes held for a frame not complete yet (always < :data:`MAX_FRAME_BYTES`)."""
        return len(self._buf)

    def _attempt(self) -> Packet | str | None:
        """The frame at the start of the buffer: a packet (consumed), a reason to reject it,
        or None when it is not complete yet."""
        buf = self._buf
        if (len(buf) > 1 and buf[1] != STUFFING_BYTE) or (len(buf) > 3 and buf[3] != STUFFING_BYTE):
            return "framing"
        if len(buf) < _HEADER_BYTES:
            return None
        length = _stuff_byte(buf[4])
        if not 2 <= length <= MAX_FRAME_BYTES - _HEADER_BYTES - 1:
            return "length"
        payload = buf[_HEADER_BYTES:_HEADER_BYTES + length]
        if START_BYTE in payload:
            return "restart"
        if STOP_BYTE in payload:
            return "length"
        end = _HEADER_BYTES + length
        if len(buf) <= end:
            return None
        if buf[end] != STOP_BYTE:
            return "length"
        try:
            packet = parse_frame(bytes(buf[:end + 1]))
        except FrameError as error:
            return error.reason
        del buf[:end + 1]
        return packet

    def _reject(self, reason: str) -> None:
        self.errors[reason] += 1
        buf = self._buf
        if reason in ("checksum", "length") and len(buf) > 6:
            self._rejected.append(Rejected(reason, buf[5], buf[6]))


def ack_command(command: int) -> int | None:
    """The response code of a PC command (``InitChannelListMode`` -> ``...Ack``), or None when
    the command has no response (``Watchdog``, ``InitAck``, device-to-PC packets)."""
    if command in (Command.Init, Command.InitAck, Command.Watchdog, Command.StimulationError,
                   Command.PhaseResult, Command.ActualValues, Command.MotomedCommandDone,
                   Command.MotomedError, Command.UnknownCommand):
        return None
    if command in _COMMAND_CODES and command + 1 in _COMMAND_CODES and command % 2 == 0:
        return command + 1
    return None


# ---- command data ------------------------------------------------------------------------

@dataclass(frozen=True)
class ChannelListInit:
    """``InitChannelListMode`` data (protocol 4.3), as coded on the wire.

    Attributes
    ----------
    low_frequency_factor : int
        0..7, pulses skipped on the low-frequency channels.
    active_mask : int
        Bit 0 = channel 1 ... bit 7 = channel 8.
    low_frequency_mask : int
        The channels the low-frequency factor applies to.
    inter_pulse_coded : int
        Inter-pulse interval = coded * 0.5 ms + 1.5 ms.
    main_interval_coded : int
        0..2048; main stimulation interval = coded * 0.5 ms + 1 ms (0 = one-shot).
    channel_execution : int
        0 = fixed interval, 1 = as fast as possible.
    """

    low_frequency_factor: int
    active_mask: int
    low_frequency_mask: int
    inter_pulse_coded: int
    main_interval_coded: int
    channel_execution: int

    @property
    def main_interval_ms(self) -> float:
        """Main stimulation interval [ms]."""
        return self.main_interval_coded * 0.5 + 1.0

    @property
    def inter_pulse_interval_ms(self) -> float:
        """Inter-pulse interval [ms] (doublets and triplets)."""
        return self.inter_pulse_coded * 0.5 + 1.5


@dataclass(frozen=True)
class ChannelPulse:
    """One channel's 4 bytes of ``StartChannelListMode``: mode, pulse width [us] (MSB, LSB),
    current [mA]."""

    mode: int
    pulse_width_us: int
    current_mA: int


def active_channels(mask: int) -> list[int]:
    """Channel numbers (1..8) set in a channel mask, in increasing order."""
    return [bit + 1 for bit in range(8) if mask >> bit & 1]


def decode_init_channel_list(data: bytes) -> ChannelListInit:
    """Decode ``InitChannelListMode`` data (7 bytes); :class:`FrameError` ``parameters``
    when there are too many or too few."""
    if len(data) != 7:
        raise FrameError("parameters", f"InitChannelListMode has 7 data bytes, got {len(data)}")
    return ChannelListInit(low_frequency_factor=data[0], active_mask=data[1],
                           low_frequency_mask=data[2], inter_pulse_coded=data[3],
                           main_interval_coded=data[4] << 8 | data[5],
                           channel_execution=data[6])


def encode_init_channel_list(init: ChannelListInit) -> bytes:
    """Inverse of :func:`decode_init_channel_list`."""
    return bytes((init.low_frequency_factor, init.active_mask, init.low_frequency_mask,
                  init.inter_pulse_coded, init.main_interval_coded >> 8,
                  init.main_interval_coded & 0xFF, init.channel_execution))


def decode_start_channel_list(data: bytes, n_channels: int) -> list[ChannelPulse]:
    """Decode ``StartChannelListMode`` data: 4 bytes per active channel, in channel order;
    :class:`FrameError` ``parameters`` when the count does not match ``n_channels``."""
    if len(data) != 4 * n_channels:
        raise FrameError("parameters", f"StartChannelListMode for {n_channels} channel(s) has "
                                       f"{4 * n_channels} data bytes, got {len(data)}")
    return [ChannelPulse(mode=data[i], pulse_width_us=data[i + 1] << 8 | data[i + 2],
                         current_mA=data[i + 3]) for i in range(0, len(data), 4)]


def encode_start_channel_list(pulses: list[ChannelPulse]) -> bytes:
    """Inverse of :func:`decode_start_channel_list` (pulse width MSB first, as the library)."""
    out = bytearray()
    for p in pulses:
        out += bytes((p.mode, p.pulse_width_us >> 8, p.pulse_width_us & 0xFF, p.current_mA))
    return bytes(out)
