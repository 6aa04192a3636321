"""The RehaStim2 emulator: at explicit times with the library's own frames, and over a pty with
the unmodified pysciencemode ``Rehastim2`` driving it."""
from __future__ import annotations

import os
import threading
from contextlib import contextmanager

import pytest
from device_fakes import FakePatient, wait_for
from pysciencemode import Channel, Device, Modes, Rehastim2, acks
from pysciencemode.utils import packet_construction

from dropfoot.devicesim.rehastim import (
    INIT_INTERVAL_S,
    WATCHDOG_TIMEOUT_S,
    ChannelOutput,
    DeviceMode,
    RehaStim2Emulator,
    StimulatorFaults,
    open_pty,
)
from dropfoot.protocols.sciencemode import Command, FrameError, FrameParser, parse_frame


def _frames(data: bytes) -> list:
    return FrameParser().feed(data)


def _connected(emu: RehaStim2Emulator, t: float = 0.0) -> float:
    """Take the first Init and answer InitAck, as Rehastim2.__init__ does."""
    init = parse_frame(emu.poll(t))
    emu.receive(packet_construction(init.number, "InitAck", [0]), t)
    return t


def _command(emu: RehaStim2Emulator, t: float, name: str, data: list[int] | None = None,
             number: int = 1) -> bytes:
    """Send one library-built command at t; return the reply frame(s) due after the latency."""
    emu.receive(packet_construction(number, name, data), t)
    assert emu.poll(t) == b""  # nothing before the latency has passed
    return emu.poll(t + 0.01)


def _init_data(interval_coded: int = 48, lff: int = 0, mask: int = 1, execution: int = 0):
    return [lff, mask, 0, 1, interval_coded >> 8, interval_coded & 0xFF, execution]


def _stimulating(emu, t=0.0, pw=150, current=40):
    _connected(emu, t)
    _command(emu, t, "InitChannelListMode", _init_data())
    reply = _command(emu, t, "StartChannelListMode", [0, pw >> 8, pw & 0xFF, current])
    assert acks.start_stimulation_ack(reply) == "Stimulation started"


# ---- explicit time ---------------------------------------------------------------------

def test_init_every_half_second_until_init_ack():
    emu = RehaStim2Emulator(FakePatient())
    sent = [t / 100 for t in range(0, 201) if emu.poll(t / 100)]
    assert sent == [0.0, 0.5, 1.0, 1.5, 2.0]
    init = parse_frame(emu.poll(2.5))
    assert init.command == Command.Init and len(init.data) == 1  # the version byte
    frame = emu.poll(3.0)
    assert len(frame) > 8  # the library drops reads of 8 bytes or fewer
    emu.receive(packet_construction(parse_frame(frame).number, "InitAck", [0]), 3.0)
    for k in range(1, 5):  # connected (and kept alive): no more Init
        emu.receive(packet_construction(k, "Watchdog"), 3.0 + k * INIT_INTERVAL_S)
        assert emu.poll(3.0 + k * INIT_INTERVAL_S) == b""
    assert emu.state().connected and emu.state().counters["inits_sent"] == 7


def test_the_librarys_session_gets_the_librarys_expected_acks():
    patient = FakePatient()
    emu = RehaStim2Emulator(patient)
    _connected(emu)
    assert acks.stop_stimulation_ack(_command(emu, 0, "StopChannelListMode")) == \
        "Stimulation stopped"
    assert acks.init_stimulation_ack(_command(emu, 0, "InitChannelListMode", _init_data())) \
        == "Stimulation initialized"
    reply = _command(emu, 0, "StartChannelListMode", [0, 0, 150, 40], number=17)
    assert acks.start_stimulation_ack(reply) == "Stimulation started"
    assert parse_frame(reply).number == 17  # the packet number is echoed
    assert patient.last == (150.0, 40.0, True)
    assert acks.get_mode_ack(_command(emu, 0, "GetStimulationMode")) == "Stimulation started"
    assert acks.stop_stimulation_ack(_command(emu, 0, "StopChannelListMode")) == \
        "Stimulation stopped"
    assert patient.last == (0.0, 0.0, False)
    assert emu.state().mode is DeviceMode.START


def test_replies_wait_for_the_latency():
    emu = RehaStim2Emulator(FakePatient(), StimulatorFaults(latency=0.05))
    _connected(emu)
    emu.receive(packet_construction(1, "StopChannelListMode"), 1.0)
    assert emu.poll(1.049) == b""
    assert parse_frame(emu.poll(1.05)).command == Command.StopChannelListModeAck


@pytest.mark.parametrize("pw, current, delivered", [
    (10, 40, ChannelOutput(20, 40)),     # 1..19 us become 20 us
    (0, 40, ChannelOutput(0, 40)),       # 0 us: no pulse
    (500, 41, ChannelOutput(500, 40)),   # 2 mA steps
    (300, 130, ChannelOutput(300, 126)),  # the output stage's 126 mA
])
def test_the_device_delivers_its_own_steps(pw, current, delivered):
    patient = FakePatient()
    emu = RehaStim2Emulator(patient)
    _stimulating(emu, pw=pw, current=current)
    assert emu.state().channels == {1: delivered}
    assert patient.last == (float(delivered.pulse_width_us), float(delivered.current_mA), True)


@pytest.mark.parametrize("data", [
    _init_data(interval_coded=13),    # 7.5 ms: under the 8 ms minimum
    _init_data(interval_coded=2049),  # over 1025 ms
    _init_data(interval_coded=0),     # one-shot mode: not emulated
    _init_data(lff=8),
    _init_data(mask=0),
    _init_data(execution=2),
    _init_data()[:-1],                # too few parameters
])
def test_an_out_of_range_init_gets_a_parameter_error(data):
    emu = RehaStim2Emulator(FakePatient())
    _connected(emu)
    reply = _command(emu, 0, "InitChannelListMode", data)
    assert acks.init_stimulation_ack(reply) == "Parameter error"
    assert emu.state().mode is DeviceMode.START


@pytest.mark.parametrize("pulse", [[0, 1, 245, 40],   # 501 us
                                   [0, 0, 100, 131],  # 131 mA
                                   [3, 0, 100, 40],   # Modes.NONE
                                   [0, 0, 100]])      # too few bytes
def test_an_out_of_range_update_gets_a_parameter_error_and_changes_nothing(pulse):
    patient = FakePatient()
    emu = RehaStim2Emulator(patient)
    _stimulating(emu, pw=150, current=40)
    reply = _command(emu, 0, "StartChannelListMode", pulse)
    assert acks.start_stimulation_ack(reply) == "Parameter error"
    assert emu.state().channels == {1: ChannelOutput(150, 40)}
    assert patient.last == (150.0, 40.0, True)


def test_commands_in_the_wrong_mode_are_refused():
    emu = RehaStim2Emulator(FakePatient())
    _connected(emu)
    assert acks.start_stimulation_ack(_command(emu, 0, "StartChannelListMode",
                                               [0, 0, 100, 40])) == "Wrong mode error"
    _command(emu, 0, "InitChannelListMode", _init_data())
    _command(emu, 0, "StartChannelListMode", [0, 0, 100, 40])
    assert acks.init_stimulation_ack(_command(emu, 0, "InitChannelListMode", _init_data())) \
        == "Wrong mode error"


def test_the_watchdog_stops_stimulation_after_1_2_s_without_a_valid_packet():
    patient = FakePatient()
    emu = RehaStim2Emulator(patient)
    _stimulating(emu)
    for t in (1.0, 2.0, 3.0):  # watchdog packets 1 s apart keep it alive
        emu.receive(packet_construction(5, "Watchdog"), t)
        assert emu.poll(t + 1.0) == b"" and emu.state().stimulating
    corrupt = bytearray(packet_construction(6, "Watchdog"))
    corrupt[5] ^= 1
    emu.receive(bytes(corrupt), 4.0)  # an invalid packet does not count
    assert emu.poll(3.0 + WATCHDOG_TIMEOUT_S - 0.001) == b"" and emu.state().stimulating
    init = emu.poll(3.0 + WATCHDOG_TIMEOUT_S + 0.001)
    state = emu.state()
    assert not state.stimulating and not state.connected and state.mode is DeviceMode.START
    assert state.counters["watchdog_expiries"] == 1
    assert patient.last == (0.0, 0.0, False)
    assert parse_frame(init).command == Command.Init  # and it asks for a new connection


def test_a_corrupt_command_is_answered_with_the_transfer_error():
    emu = RehaStim2Emulator(FakePatient())
    _connected(emu)
    frame = bytearray(packet_construction(8, "InitChannelListMode", _init_data()))
    frame[9] ^= 0x02  # a data byte
    emu.receive(bytes(frame), 0.0)
    reply = emu.poll(0.01)
    assert acks.init_stimulation_ack(reply) == "Transfer error"
    assert emu.state().mode is DeviceMode.START


def test_unknown_commands_are_echoed_and_watchdogs_not_answered():
    emu = RehaStim2Emulator(FakePatient())
    _connected(emu)
    reply = parse_frame(_command(emu, 0, "SinglePulse", [0, 0, 100, 20]))
    assert (reply.command, reply.data) == (Command.UnknownCommand, bytes((Command.SinglePulse,)))
    assert _command(emu, 0, "Watchdog") == b""


def test_commands_before_init_ack_are_not_answered():
    emu = RehaStim2Emulator(FakePatient())
    emu.poll(0.0)
    emu.receive(packet_construction(1, "StopChannelListMode"), 0.0)
    assert _frames(emu.poll(0.01)) == []
    assert emu.state().counters["ignored_not_connected"] == 1


def test_no_ack_fault_executes_silently():
    patient = FakePatient()
    emu = RehaStim2Emulator(patient, StimulatorFaults(no_ack_after=2))
    _connected(emu)
    assert _command(emu, 0, "InitChannelListMode", _init_data())
    assert _command(emu, 0, "StartChannelListMode", [0, 0, 100, 40])
    assert _command(emu, 0, "StartChannelListMode", [0, 0, 200, 40]) == b""
    assert patient.last == (200.0, 40.0, True)
    assert emu.state().counters["replies_suppressed"] == 1


def test_garbage_fault_corrupts_the_checksum_which_the_library_never_checks():
    emu = RehaStim2Emulator(FakePatient(), StimulatorFaults(garbage_after=0))
    _connected(emu)
    reply = _command(emu, 0, "StopChannelListMode")
    with pytest.raises(FrameError, match="checksum"):
        parse_frame(reply)
    assert acks.stop_stimulation_ack(reply) == "Stimulation stopped"  # the library reads it


def test_error_ack_fault_refuses_the_command():
    patient = FakePatient()
    emu = RehaStim2Emulator(patient, StimulatorFaults(error_ack_after=2))
    _stimulating(emu, pw=100, current=40)
    reply = _command(emu, 0, "StartChannelListMode", [0, 0, 250, 40])
    assert acks.start_stimulation_ack(reply) == " Busy error"
    assert emu.state().channels == {1: ChannelOutput(100, 40)}


@pytest.mark.parametrize("field, value", [("latency", -1.0), ("no_ack_after", -1),
                                          ("error_code", 0)])
def test_bad_faults_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        StimulatorFaults(**{field: value})


# ---- over a pty, with the unmodified library ----------------------------------------------

@contextmanager
def _pty_emulator(faults: StimulatorFaults | None = None):
    patient = FakePatient()
    emu = RehaStim2Emulator(patient, faults)
    master, slave, path = open_pty()
    stop = threading.Event()
    pump = threading.Thread(target=emu.serve, args=(master, stop), daemon=True)
    pump.start()
    try:
        yield emu, patient, path
    finally:
        stop.set()
        pump.join(2.0)
        os.close(master)
        os.close(slave)


def test_pysciencemode_drives_the_emulator_over_a_pty():
    with _pty_emulator() as (emu, patient, path):
        stim = Rehastim2(path, show_log=False)  # waits for Init, answers InitAck
        try:
            channel = Channel(mode=Modes.SINGLE, no_channel=1, amplitude=0, pulse_width=0,
                              device_type=Device.Rehastim2)
            stim.init_channel(stimulation_interval=25, list_channels=[channel])
            for pw, current in ((100, 20), (250, 30), (10, 30)):
                channel.set_pulse_width(pw)
                channel.set_amplitude(current)
                stim.start_stimulation(upd_list_channels=[channel])
            assert patient.calls[-3:] == [(100.0, 20.0, True), (250.0, 30.0, True),
                                          (20.0, 30.0, True)]  # 10 us became 20 us
            stim.pause_stimulation()
            assert patient.last == (20.0, 0.0, True)
            stim.end_stimulation()
            state = emu.state()
            assert state.mode is DeviceMode.START and patient.last == (0.0, 0.0, False)
            # init_channel sent Stop before InitChannelListMode; end_stimulation the second
            assert state.counters["stops"] == 2 and state.counters["starts"] == 4
            assert state.counters["frames_rejected"] == 0
        finally:
            stim.disconnect()
            stim.close_port()


def test_over_the_pty_silence_stops_stimulation_by_the_watchdog():
    with _pty_emulator() as (emu, patient, path):
        stim = Rehastim2(path, show_log=False)
        try:
            channel = Channel(mode=Modes.SINGLE, no_channel=1, amplitude=40, pulse_width=200,
                              device_type=Device.Rehastim2)
            stim.init_channel(stimulation_interval=25, list_channels=[channel])
            stim.start_stimulation(upd_list_channels=[channel])
            assert emu.state().stimulating
        finally:
            stim.disconnect()  # ends the library's watchdog thread: the host falls silent
            stim.close_port()
        assert wait_for(lambda: not emu.state().stimulating, timeout=5.0)
        state = emu.state()
        assert state.counters["watchdog_expiries"] == 1 and state.counters["stops"] == 1
        assert patient.last == (0.0, 0.0, False)
