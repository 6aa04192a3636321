"""The I/O board protocol: round trips, fuzzing (never raise, never accept a corrupt frame),
sequence counting, range checks (docs/board-protocol.md)."""
from __future__ import annotations

import math
import struct

import pytest
from cobs import cobs
from crccheck.crc import Crc16CcittFalse
from hypothesis import given
from hypothesis import strategies as st

from dropfoot.protocols.board import (
    MAX_ENCODED,
    CommandFrame,
    FrameReader,
    FrameWriter,
    Heartbeat,
    Hello,
    SensorFrame,
    encode,
    frame_packet,
    packet,
)

finite32 = st.floats(allow_nan=False, allow_infinity=False, width=32)
u32 = st.integers(0, 2**32 - 1)
sensor_frames = st.builds(SensorFrame, u32, finite32, finite32, finite32, finite32, finite32,
                          st.booleans(), st.integers(0, 7))
command_frames = st.builds(CommandFrame, st.floats(0, 1), st.floats(0, 1),
                           st.integers(1_000, 100_000))
frames = st.one_of(sensor_frames, command_frames, st.builds(Heartbeat, u32),
                   st.builds(Hello, st.integers(0, 255)))


def chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    """``data`` split at the given positions (taken modulo its length)."""
    points = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    return [data[a:b] for a, b in zip(points, points[1:])]


def feed_all(reader: FrameReader, chunks: list[bytes]) -> list:
    return [frame for chunk in chunks for frame in reader.feed(chunk)]


def raw_frame(kind: int, seq: int, body: bytes) -> bytes:
    """A frame with a valid CRC around any body (to reach the checks behind the CRC)."""
    head = struct.pack("<BH", kind, seq) + body
    return frame_packet(head + struct.pack("<H", Crc16CcittFalse.calc(head)))


@given(st.lists(frames, max_size=20), st.integers(0, 2**16 - 1),
       st.lists(st.integers(0, 10_000), max_size=10))
def test_every_frame_type_round_trips_through_any_chunking(sent, seq0, cuts):
    writer = FrameWriter(seq0)
    stream = b"".join(writer.encode(f) for f in sent)
    reader = FrameReader()
    assert feed_all(reader, chunked(stream, cuts)) == sent
    assert reader.errors().total == 0   # the wrap past 65535 is no gap
    assert reader.last_seq == (None if not sent else (seq0 + len(sent) - 1) % 2**16)


def test_values_are_kept_as_the_wire_carries_them():
    """Floats become float32 and duties 1e-4 steps in the constructor, so equality is exact."""
    frame = SensorFrame(1, 0.1, -0.2, 3.0, -4.0, 12_345.678, True, 5)
    assert frame.shank_pitch == struct.unpack("<f", struct.pack("<f", 0.1))[0]
    assert (frame.failsafe, frame.inflate_open, frame.exhaust_open) == (True, False, True)
    assert CommandFrame(0.123456, 0.99996).inflate_duty == 0.1235
    assert CommandFrame(0.123456, 0.99996).exhaust_duty == 1.0
    assert len(encode(frame, 0)) <= MAX_ENCODED


@given(st.binary(max_size=3000), st.lists(st.integers(0, 3000), max_size=20))
def test_feed_never_raises_and_chunking_changes_nothing(data, cuts):
    whole = FrameReader()
    frames_whole = whole.feed(data)
    parts = FrameReader()
    assert feed_all(parts, chunked(data, cuts)) == frames_whole
    assert parts.errors() == whole.errors()


@st.composite
def corrupted_streams(draw):
    sent = draw(st.lists(frames, min_size=1, max_size=8))
    stream = bytearray(b"".join(FrameWriter(draw(st.integers(0, 2**16 - 1))).encode(f)
                                for f in sent))
    where = draw(st.integers(0, len(stream) - 1))
    how = draw(st.sampled_from(["flip", "insert", "delete"]))
    if how == "flip":
        stream[where] ^= draw(st.integers(1, 255))
    elif how == "insert":
        stream.insert(where, draw(st.integers(0, 255)))
    else:
        del stream[where]
    cuts = draw(st.lists(st.integers(0, len(stream)), max_size=6))
    return sent, bytes(stream) + b"\x00", cuts   # a final delimiter flushes the last frame


def is_subsequence(part: list, whole: list) -> bool:
    it = iter(whole)
    return all(any(x == y for y in it) for x in part)


@given(corrupted_streams())
def test_a_single_corrupted_byte_never_yields_a_frame_that_was_not_sent(case):
    sent, stream, cuts = case
    reader = FrameReader()
    got = feed_all(reader, chunked(stream, cuts))
    assert is_subsequence(got, sent)
    assert len(got) >= len(sent) - 2   # resynchronised at the next delimiter
    if got != sent:
        errors = reader.errors()
        assert errors.crc_errors + errors.framing_errors >= 1   # every loss is counted


def test_a_flipped_bit_anywhere_in_a_frame_is_caught():
    """Every single-bit error inside every frame type is rejected (CRC-16 catches them all)."""
    for frame in (SensorFrame(7, 0.1, 0.2, 0.3, 0.4, 5e4, True, 3), CommandFrame(0.3, 0.5),
                  Heartbeat(99), Hello()):
        good = encode(frame, 1234)
        for i in range(len(good) - 1):
            for bit in range(8):
                bad = bytearray(good)
                bad[i] ^= 1 << bit
                reader = FrameReader()
                assert reader.feed(bytes(bad) + b"\x00") == [], (frame, i, bit)


def test_sequence_gaps_repeats_and_the_wrap():
    hb = Heartbeat(0)
    reader = FrameReader()
    reader.feed(b"".join(encode(hb, s) for s in [65533, 65534, 65535, 0, 1]))
    assert reader.errors().seq_gaps == 0
    reader.feed(b"".join(encode(hb, s) for s in [4, 5, 9]))   # 2, 3 then 6, 7, 8 missing
    assert reader.errors().seq_gaps == 5
    reader.feed(encode(hb, 9) + encode(hb, 3))
    assert reader.errors().seq_repeats == 2
    reader.feed(encode(Hello(), 0) + encode(hb, 1))   # a Hello restarts the count
    assert (reader.errors().seq_gaps, reader.errors().seq_repeats) == (5, 2)
    assert reader.frames == 12


@pytest.mark.parametrize("kind, body", [
    (0x01, struct.pack("<I5fBB", 0, math.nan, 0, 0, 0, 0, 0, 0)),        # NaN pitch
    (0x01, struct.pack("<I5fBB", 0, 0, 0, 0, 0, math.inf, 0, 0)),        # inf pressure
    (0x01, struct.pack("<I5fBB", 0, 0, 0, 0, 0, 0, 2, 0)),               # footswitch 2
    (0x01, struct.pack("<I5fBB", 0, 0, 0, 0, 0, 0, 0, 0x08)),            # reserved flag bit
    (0x02, struct.pack("<HHI", 10_001, 0, 25_000)),                      # duty > 1
    (0x02, struct.pack("<HHI", 0, 0, 0)),                                # period 0
    (0x02, struct.pack("<HHI", 0, 0, 25_000) + b"\x01"),                 # a byte too many
    (0x03, b"\x01\x02\x03"),                                             # a byte too few
    (0x7F, b""),                                                         # unknown type
])
def test_bad_values_behind_a_good_crc_are_framing_errors(kind, body):
    reader = FrameReader()
    assert reader.feed(raw_frame(kind, 0, body) + encode(Heartbeat(5), 1)) == [Heartbeat(5)]
    assert reader.errors().framing_errors == 1
    assert reader.errors().crc_errors == 0


def test_bad_cobs_short_packets_and_bad_crcs_are_counted():
    good = packet(Heartbeat(1), 0)
    reader = FrameReader()
    reader.feed(b"\x05\x01\x00")                                  # COBS block past the end
    reader.feed(frame_packet(good[:4]))                           # shorter than a header + CRC
    reader.feed(frame_packet(good[:-1] + bytes([good[-1] ^ 1])))  # wrong CRC
    assert (reader.errors().framing_errors, reader.errors().crc_errors) == (2, 1)
    assert reader.frames == 0


def test_oversized_garbage_is_dropped_and_the_next_frame_read():
    reader = FrameReader()
    for _ in range(100):   # 10 kB without a delimiter: never buffered beyond MAX_ENCODED
        assert reader.feed(b"\x55" * 100) == []
        assert len(reader._buffer) <= MAX_ENCODED
    assert reader.feed(b"\x00" + encode(Heartbeat(3), 0)) == [Heartbeat(3)]
    assert reader.errors().framing_errors == 1


def test_an_unsynced_reader_drops_the_partial_first_frame_silently():
    stream = encode(Heartbeat(1), 0) + encode(Heartbeat(2), 1)
    reader = FrameReader(synced=False)
    assert reader.feed(stream[5:]) == [Heartbeat(2)]
    assert reader.errors().total == 0


@pytest.mark.parametrize("make", [
    lambda: SensorFrame(2**32, 0, 0, 0, 0, 0),
    lambda: SensorFrame(0, math.nan, 0, 0, 0, 0),
    lambda: SensorFrame(0, 0, 0, 0, 0, 1e39),   # finite but beyond float32
    lambda: SensorFrame(0, 0, 0, 0, 0, 0, flags=8),
    lambda: CommandFrame(1.5, 0),
    lambda: CommandFrame(0, math.nan),
    lambda: CommandFrame(0, 0, period_us=200_000),
    lambda: Heartbeat(-1),
    lambda: Hello(256),
    lambda: packet(Heartbeat(0), 2**16),
])
def test_out_of_range_values_are_refused_with_their_name(make):
    with pytest.raises(ValueError, match=r"\.(t_us|shank_pitch|pressure|flags|inflate_duty"
                                         r"|exhaust_duty|period_us|version|seq) must be"):
        make()


def test_the_crc_is_ccitt_false():
    """The check value of CRC-16/CCITT-FALSE, so firmware can verify its implementation."""
    assert Crc16CcittFalse.calc(b"123456789") == 0x29B1
    data = packet(Heartbeat(0x04030201), 0x0605)
    assert data[:7] == bytes([0x03, 0x05, 0x06, 0x01, 0x02, 0x03, 0x04])
    assert cobs.decode(encode(Heartbeat(0x04030201), 0x0605)[:-1]) == data
