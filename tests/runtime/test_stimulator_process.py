"""StimulatorProcess (pysciencemode in a child process) against the RehaStim2 emulator over a
pty: updates reach the patient, sub-20 us pulses arrive as amplitude 0, the safe stop ends the
stimulation, and a hung child, once killed, leaves the device stopping by its own watchdog."""
from __future__ import annotations

import math
import os
import signal
import threading
import time
from contextlib import contextmanager

import pytest
from device_fakes import FakePatient, wait_for

from dropfoot.devicesim.rehastim import (
    ChannelOutput,
    DeviceMode,
    RehaStim2Emulator,
    StimulatorFaults,
    open_pty,
)
from dropfoot.runtime.stimulator import StimulatorProcess, to_device_units

SETUP_REPLIES = 3  # init_channel: Stop and InitChannelListMode; then the start at amplitude 0


@contextmanager
def _rig(faults: StimulatorFaults | None = None, **options):
    """Emulator on a pty (pumped by a thread) and a started StimulatorProcess on its slave."""
    patient = FakePatient()
    emu = RehaStim2Emulator(patient, faults)
    master, slave, path = open_pty()
    stop = threading.Event()
    pump = threading.Thread(target=emu.serve, args=(master, stop), daemon=True)
    pump.start()
    stim = StimulatorProcess(path, channel=1, current_mA=40, **options)
    try:
        stim.start()
        assert wait_for(lambda: stim.ready or bool(stim.errors())), "child did not start"
        assert stim.ready, stim.errors()
        yield stim, emu, patient
    finally:
        if stim.alive:
            stim.kill()
        stim.join(2.0)
        stop.set()
        pump.join(2.0)
        os.close(master)
        os.close(slave)


def _update_and_wait(stim: StimulatorProcess, pw: float, current: float | None = None):
    """Send one update and collect acks until it is answered."""
    seq = stim.update(pw, current)
    assert seq is not None
    got = []
    assert wait_for(lambda: got.extend(stim.poll_acks()) or any(a.seq == seq for a in got))
    return [a for a in got if a.seq == seq][-1]


@pytest.mark.parametrize("request_, command", [
    ((10.0, 40.0), (0, 0)),        # under 20 us: amplitude 0, never 20 us
    ((19.4, 40.0), (0, 0)),
    ((19.6, 40.0), (20, 40)),
    ((250.0, 41.0), (250, 40)),    # 2 mA steps, rounded down
    ((900.0, 300.0), (500, 126)),  # the device's maxima
    ((100.0, -5.0), (100, 0)),
    ((math.nan, 40.0), (0, 0)),
    ((100.0, math.inf), (0, 0)),
])
def test_device_units_are_clamped_and_short_pulses_become_amplitude_0(request_, command):
    assert to_device_units(*request_) == command


def test_updates_reach_the_patient():
    with _rig() as (stim, emu, patient):
        for pw in (100, 200, 300):
            ack = _update_and_wait(stim, pw)
            assert ack.ok and ack.command == "StartChannelListModeAck" and ack.result == 0
            assert ack.round_trip_s is not None and ack.round_trip_s >= ack.latency_s > 0
            # the update's bytes went out within the library's call, before its ack
            assert ack.acked_at - ack.latency_s <= ack.written_at <= ack.acked_at
            assert patient.last == (float(pw), 40.0, True)
        _update_and_wait(stim, 150, 20)
        assert emu.state().channels == {1: ChannelOutput(150, 20)}
        assert stim.errors() == []


def test_a_pulse_under_20_us_arrives_as_amplitude_0():
    with _rig() as (stim, emu, patient):
        _update_and_wait(stim, 300)
        _update_and_wait(stim, 10)
        assert patient.last == (0.0, 0.0, True)  # not the 20 us the device would make of it
        assert emu.state().channels == {1: ChannelOutput(0, 0)}


def test_safe_stop_sets_amplitude_0_then_ends_the_stimulation():
    with _rig() as (stim, emu, patient):
        _update_and_wait(stim, 250)
        stim.safe_stop()
        assert stim.update(300) is None  # nothing more goes out
        assert wait_for(lambda: stim.stop_confirmed)
        assert patient.calls[-2:] == [(250.0, 0.0, True), (0.0, 0.0, False)]
        state = emu.state()
        assert state.mode is DeviceMode.START and state.counters["watchdog_expiries"] == 0
        assert stim.join(2.0)  # a clean exit
        assert stim.errors() == []


def test_a_killed_hung_child_leaves_the_device_to_its_watchdog():
    """The device stops answering after the first update: the child hangs in the library's
    ack wait; the parent sees the timeout without blocking; after the kill nothing keeps the
    link and the emulator stops by its 1.2 s watchdog, not by a stop command."""
    faults = StimulatorFaults(no_ack_after=SETUP_REPLIES + 1)
    with _rig(faults) as (stim, emu, patient):
        assert _update_and_wait(stim, 200).ok
        stim.update(300)  # executed by the device, never answered
        assert wait_for(lambda: any(e.kind == "ack_timeout" for e in stim.errors()))
        assert emu.state().stimulating and patient.last == (300.0, 40.0, True)
        stops_before = emu.state().counters["stops"]
        stim.kill()
        assert wait_for(lambda: not stim.alive)
        assert wait_for(lambda: not emu.state().stimulating)
        state = emu.state()
        assert state.counters["watchdog_expiries"] == 1
        assert state.counters["stops"] == stops_before
        assert patient.last == (0.0, 0.0, False)
        assert not any(e.kind == "child_died" for e in stim.errors())  # killed on purpose


def test_a_dead_child_is_reported():
    with _rig() as (stim, _emu, _patient):
        os.kill(stim.pid, signal.SIGKILL)
        assert wait_for(lambda: any(e.kind == "child_died" for e in stim.errors()))
        assert stim.update(100) is None


def test_an_error_ack_is_reported():
    with _rig(StimulatorFaults(error_ack_after=SETUP_REPLIES)) as (stim, emu, _patient):
        ack = _update_and_wait(stim, 200)
        assert not ack.ok and ack.result == -8
        assert [e.kind for e in stim.errors()] == ["error_ack"]
        assert emu.state().channels == {1: ChannelOutput(0, 0)}  # refused by the device


def test_a_corrupt_ack_is_reported_though_the_library_takes_it():
    with _rig(StimulatorFaults(garbage_after=SETUP_REPLIES)) as (stim, _emu, patient):
        ack = _update_and_wait(stim, 200)
        assert not ack.ok and ack.result is None
        assert [e.kind for e in stim.errors()] == ["corrupt_ack"]
        assert patient.last == (200.0, 40.0, True)  # executed; only the answer was bad


def test_the_child_keeps_an_idle_link_alive():
    """pysciencemode's own watchdog thread leaves up to 1.6 s between packets, more than the
    device's 1.2 s; the child's keep-alive does not."""
    with _rig() as (stim, emu, _patient):
        time.sleep(1.8)
        state = emu.state()
        assert state.counters["watchdog_expiries"] == 0
        assert state.mode is DeviceMode.STARTED and state.connected
        assert stim.errors() == []


def test_a_stalled_loop_gets_amplitude_0_from_the_child():
    with _rig(hold_timeout_s=0.1) as (stim, emu, patient):
        _update_and_wait(stim, 300)
        assert wait_for(lambda: any(e.kind == "hold_timeout" for e in stim.errors()))
        assert wait_for(lambda: emu.state().channels == {1: ChannelOutput(0, 0)})
        assert patient.last == (0.0, 0.0, True)
        assert _update_and_wait(stim, 120).ok  # and it resumes on the next update
        assert patient.last == (120.0, 40.0, True)


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="stimulation_interval_ms"):
        StimulatorProcess("/dev/null", stimulation_interval_ms=5)
    with pytest.raises(ValueError, match="channel"):
        StimulatorProcess("/dev/null", channel=9)


def test_sigterm_stops_the_stimulation_cleanly():
    """multiprocessing's exit handler terminates daemon children: the child then stops the
    stimulation itself rather than leaving it to the device's watchdog."""
    with _rig() as (stim, emu, patient):
        _update_and_wait(stim, 250)
        stops = emu.state().counters["stops"]
        os.kill(stim.pid, signal.SIGTERM)
        assert wait_for(lambda: not stim.alive)
        state = emu.state()
        assert state.counters["stops"] == stops + 1 and state.mode is DeviceMode.START
        assert patient.calls[-2:] == [(250.0, 0.0, True), (0.0, 0.0, False)]
