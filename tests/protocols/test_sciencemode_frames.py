"""ScienceMode2 framing: byte-identical to pysciencemode's own frames, round trips, and a parser
that never raises and never accepts a corrupted frame."""
from __future__ import annotations

from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pysciencemode import Rehastim2, Rehastim2Commands, acks
from pysciencemode.utils import packet_construction

from dropfoot.protocols.sciencemode import (
    MAX_FRAME_BYTES,
    STOP_BYTE,
    STUFFED_BYTES,
    ChannelPulse,
    Command,
    FrameError,
    FrameParser,
    Packet,
    Result,
    build_frame,
    crc8,
    decode_init_channel_list,
    decode_start_channel_list,
    encode_init_channel_list,
    parse_frame,
    stuff,
    unstuff,
)

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# The commands the library sends (rehastim2_interface._send_packet, send_generic_packet).
HOST_COMMANDS = ["InitAck", "Watchdog", "GetStimulationMode", "InitChannelListMode",
                 "StartChannelListMode", "StopChannelListMode"]

packets = st.builds(Packet, number=st.integers(0, 255),
                    command=st.sampled_from([int(c) for c in Command]),
                    data=st.binary(max_size=60))


def _as_sent(value: int) -> int:
    """A header byte after the library's in-place stuffing."""
    return value ^ 0x55 if value in STUFFED_BYTES else value


def test_command_codes_are_the_librarys():
    assert {c.name: int(c) for c in Command} == {c.name: c.value for c in Rehastim2Commands}


@pytest.mark.parametrize("code", [-1, -2, -3, -8])
def test_result_codes_decode_with_the_librarys_messages(code):
    names = {-1: "Transfer error", -2: "Parameter error", -3: "Wrong mode error",
             -8: " Busy error"}  # sic: the library's leading space
    assert acks.stimulation_error(int(Result(code))) == names[code]


def test_crc8_is_poly_0x07_smbus():
    """The catalogued check value of CRC-8 (poly 0x07, init 0, unreflected) for '123456789'."""
    assert crc8(b"123456789") == 0xF4


@FAST
@given(number=st.integers(0, 255), name=st.sampled_from(HOST_COMMANDS),
       data=st.lists(st.integers(0, 255), max_size=32))
def test_frames_are_byte_identical_to_packet_construction(number, name, data):
    library = packet_construction(number, name, list(data) or None)
    ours = build_frame(number, Rehastim2Commands[name].value, bytes(data))
    assert ours == library
    packet = parse_frame(library)
    assert (packet.number, packet.command, packet.data) == \
        (_as_sent(number), Rehastim2Commands[name].value, bytes(data))


def test_get_stimulation_mode_stuffed_in_place_by_the_library_parses_as_0x0a():
    frame = packet_construction(7, "GetStimulationMode")
    assert frame[6] == 0x5F  # 0x0A ^ 0x55 with no escape byte
    assert parse_frame(frame).command == Command.GetStimulationMode


@FAST
@given(data=st.binary(max_size=80))
def test_stuffing_round_trips_and_hides_every_special_byte(data):
    wire = stuff(data)
    assert unstuff(wire) == data
    assert not {0xF0, 0x0F} & set(wire)


def test_checksums_that_stuff_to_start_or_stop_bytes_parse():
    """A checksum of 0x5A goes out as 0x81 0x0F, one of 0xA5 as 0x81 0xF0: the parse must be
    positional (found with the first parser, which cut such frames at the 0x0F)."""
    seen = set()
    parser = FrameParser()
    for number in range(256):
        for current in (30, 40):
            frame = build_frame(number, Command.StartChannelListMode, bytes((0, 0, 99, current)))
            if frame[2] not in (0x0F, 0xF0):
                continue
            seen.add(frame[2])
            assert parser.feed(frame) == [parse_frame(frame)]
    assert seen == {0x0F, 0xF0}
    assert parser.error_count == 0


@FAST
@given(stream=st.lists(packets, min_size=1, max_size=8), cuts=st.lists(st.integers(0, 400)))
def test_a_stream_cut_anywhere_gives_back_every_packet(stream, cuts):
    wire = b"".join(build_frame(p.number, p.command, p.data) for p in stream)
    parser = FrameParser()
    got: list[Packet] = []
    last = 0
    for cut in sorted(c % (len(wire) + 1) for c in cuts) + [len(wire)]:
        got += parser.feed(wire[last:cut])
        last = cut
    expected = [Packet(_as_sent(p.number), p.command, p.data) for p in stream]
    assert got == expected
    assert parser.error_count == 0


@FAST
@given(noise=st.binary(max_size=200))
def test_the_parser_never_raises_and_counts_what_it_drops(noise):
    parser = FrameParser()
    found = parser.feed(noise)
    assert parser.packets == len(found)
    assert parser.pending < MAX_FRAME_BYTES  # memory stays bounded
    if not found and noise:  # dropped (and counted) or held for the rest of a frame
        assert parser.error_count > 0 or parser.pending > 0


@FAST
@given(packet=packets, garbage=st.binary(max_size=100))
def test_a_frame_after_garbage_is_always_recovered(packet, garbage):
    frame = build_frame(packet.number, packet.command, packet.data)
    got = FrameParser().feed(garbage + frame)
    assert got[-1] == parse_frame(frame)


@FAST
@given(packet=packets, where=st.integers(0, 200), value=st.integers(0, 255),
       follower=packets)
def test_a_corrupted_byte_is_never_accepted(packet, where, value, follower):
    """Any single substituted byte (CRC-8 catches every burst of up to 8 bits; the length
    fixes where the stop byte must be) yields no packet, and the next frame still parses.
    A substituted 0xF0 starts a new frame there, which the CRC almost always rejects; the
    original packet is never among what comes out."""
    frame = bytearray(build_frame(packet.number, packet.command, packet.data))
    where %= len(frame)
    if frame[where] == value:
        value ^= 0xFF
    frame[where] = value
    nxt = build_frame(follower.number, follower.command, follower.data)
    parser = FrameParser()
    got = parser.feed(bytes(frame))
    original = Packet(_as_sent(packet.number), packet.command, packet.data)
    if value != 0xF0:
        assert got == []
    assert original not in got
    assert parser.feed(nxt)[-1] == parse_frame(nxt)


@pytest.mark.parametrize("reason, mutate", [
    ("checksum", lambda f: f[:7] + bytes((f[7] ^ 1,)) + f[8:]),
    ("length", lambda f: f[:4] + bytes((f[4] ^ 1,)) + f[5:]),
    ("framing", lambda f: f[:1] + b"\x00" + f[2:]),
])
def test_rejected_frames_are_counted_by_reason(reason, mutate):
    frame = build_frame(9, Command.StartChannelListMode, bytes((0, 0, 200, 40)))
    parser = FrameParser()
    assert parser.feed(mutate(frame)) == []
    assert parser.errors[reason] == 1
    rejected = parser.pop_rejected()
    if reason == "framing":
        assert rejected == []
    else:  # a device answers these with the transfer error: it needs the command
        assert [(r.number, r.command) for r in rejected] == [(9, Command.StartChannelListMode)]


def test_parse_frame_names_what_is_wrong():
    frame = build_frame(1, Command.Watchdog)
    with pytest.raises(FrameError, match="checksum"):
        parse_frame(frame[:2] + bytes((frame[2] ^ 4,)) + frame[3:])
    with pytest.raises(FrameError, match="short"):
        parse_frame(frame[:5] + bytes((STOP_BYTE,)))


def _library_channel_init(interval_ms: int, ipi_ms: int, lff: int, mask: int) -> bytes:
    """The library's own InitChannelListMode frame (its method, run on a plain namespace)."""
    ns = SimpleNamespace(stimulation_interval=interval_ms, inter_pulse_interval=ipi_ms,
                         low_frequency_factor=lff, electrode_number=mask,
                         electrode_number_low_frequency=0, packet_count=3)
    ns._msb_lsb_main_stim = lambda: Rehastim2._msb_lsb_main_stim(ns)
    return Rehastim2._packet_init_stimulation(ns)


@pytest.mark.parametrize("interval_ms", [8, 25, 128, 129, 500, 1025])
def test_the_librarys_channel_init_decodes_to_its_interval(interval_ms):
    init = decode_init_channel_list(parse_frame(_library_channel_init(interval_ms, 2, 1,
                                                                      0b101)).data)
    assert init.main_interval_ms == interval_ms
    assert init.inter_pulse_interval_ms == 2.0
    assert (init.low_frequency_factor, init.active_mask, init.channel_execution) == (1, 5, 0)
    assert encode_init_channel_list(init) == parse_frame(
        _library_channel_init(interval_ms, 2, 1, 0b101)).data


@FAST
@given(pulses=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 500), st.integers(0, 130)),
                       min_size=1, max_size=8))
def test_the_librarys_channel_update_decodes_to_its_pulses(pulses):
    ns = SimpleNamespace(amplitude=[p[2] for p in pulses], pulse_width=[p[1] for p in pulses],
                         mode=[p[0] for p in pulses], packet_count=4,
                         _msb_lsb_pulse_stim=Rehastim2._msb_lsb_pulse_stim)
    frame = Rehastim2._packet_start_stimulation(ns)
    got = decode_start_channel_list(parse_frame(frame).data, len(pulses))
    assert got == [ChannelPulse(*p) for p in pulses]
