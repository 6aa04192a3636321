"""The I/O board emulator, with a fake patient and explicit time; one exchange over a real pty
with BoardLink (docs/board-protocol.md, the board-side contract)."""
from __future__ import annotations

import math
import os
import termios
import threading
import time
import tty
from dataclasses import dataclass

import pytest
from device_fakes import wait_for
from hypothesis import given
from hypothesis import strategies as st

from dropfoot.devicesim.board import BoardEmulator, BoardFaults, effective_duties, valves_open
from dropfoot.errors import SettingsError
from dropfoot.protocols.board import (
    PROTOCOL_VERSION,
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
from dropfoot.runtime.board_link import BoardLink, LinkErrors

MS = 1e-3


@dataclass
class Sample:
    shank_pitch: float = 0.1
    foot_pitch: float = -0.2
    shank_rate: float = 0.3
    foot_rate: float = -0.4
    pressure: float = 1e5
    footswitch: bool = True


class FakePatient:
    """Records the valve duties it is given; its readings are constants."""

    def __init__(self, sample: Sample | None = None) -> None:
        self.valves: list[tuple[float, float]] = []
        self.samples = 0
        self._sample = sample or Sample()

    def set_valves(self, inflate_duty: float, exhaust_duty: float, *,
                   now: float | None = None) -> None:
        self.valves.append((inflate_duty, exhaust_duty))

    def sample(self, now: float) -> Sample:
        self.samples += 1
        return self._sample


def command(inflate: float, exhaust: float, seq: int = 0, period_us: int = 25_000) -> bytes:
    return encode(CommandFrame(inflate, exhaust, period_us), seq)


def run(board: BoardEmulator, start: float, stop: float, step: float = MS,
        reader: FrameReader | None = None) -> list[tuple[float, object]]:
    """Poll the board every ``step`` over [start, stop): the (time, frame) pairs it sends."""
    reader = reader or FrameReader()
    out = []
    for k in range(round((stop - start) / step)):
        now = start + k * step
        out += [(now, f) for f in reader.feed(board.poll(now))]
    return out


def of_type(pairs, kind) -> list:
    return [f for _, f in pairs if isinstance(f, kind)]


def test_sensor_frames_every_10_ms_heartbeats_every_100_ms():
    board = BoardEmulator(FakePatient())
    reader = FrameReader()
    pairs = run(board, 0.0, 1.0, reader=reader)
    sensors = of_type(pairs, SensorFrame)
    assert len(sensors) == 100 and len(of_type(pairs, Heartbeat)) == 10
    assert of_type(pairs, Hello) == [Hello(PROTOCOL_VERSION)]
    assert {b.t_us - a.t_us for a, b in zip(sensors, sensors[1:])} == {10_000}
    assert sensors[0] == SensorFrame(0, 0.1, -0.2, 0.3, -0.4, 1e5, True, sensors[0].flags)
    assert reader.errors().total == 0


def test_a_late_poll_sends_one_sensor_frame_not_a_burst():
    board = BoardEmulator(FakePatient())
    pairs = run(board, 0.0, 1.0, step=0.025)
    assert len(of_type(pairs, SensorFrame)) == 40


@given(st.floats(0, 1), st.floats(0, 1), st.floats(0, 1))
def test_effective_duties_never_open_both_valves(inflate, exhaust, fraction):
    d_i, d_e = effective_duties(inflate, exhaust)
    assert d_e == exhaust and 0.0 <= d_i <= inflate and d_i + d_e <= 1.0 + 1e-12
    assert valves_open(d_i, d_e, 0.025, fraction * 0.025) != (True, True)


@given(st.integers(0, 10_000), st.integers(0, 10_000))
def test_on_times_follow_the_command_and_never_overlap(inflate_steps, exhaust_steps):
    patient = FakePatient()
    board = BoardEmulator(patient)
    board.poll(0.0)
    board.receive(command(inflate_steps / 1e4, exhaust_steps / 1e4), 0.0)
    d_i, d_e = effective_duties(inflate_steps / 1e4, exhaust_steps / 1e4)
    assert patient.valves[-1] == (d_i, d_e)
    dt = 0.1 * MS
    states = [board.valves(k * dt) for k in range(300)]   # 30 ms: a period and the hold after
    assert (True, True) not in states
    on_inflate = sum(s[0] for s in states) * dt
    on_exhaust = sum(s[1] for s in states) * dt
    assert abs(on_inflate - d_i * 0.025) <= dt and abs(on_exhaust - d_e * 0.025) <= dt
    assert states[-1] == (False, False) and patient.valves[-1] == (0.0, 0.0)   # hold


def test_exhaust_wins_when_the_duties_sum_past_one():
    patient = FakePatient()
    board = BoardEmulator(patient)
    board.receive(command(0.8, 0.5), 0.0)
    assert patient.valves[-1] == (0.5, 0.5)
    assert board.valves(0.012) == (True, False) and board.valves(0.013) == (False, True)
    frames = of_type(run(board, 0.0, 0.025), SensorFrame)
    assert not any(f.inflate_open and f.exhaust_open for f in frames)
    assert [f.inflate_open for f in frames] == [True, True, False]   # at 0, 10 and 20 ms


def test_failsafe_at_start_after_the_timeout_and_recovery():
    patient = FakePatient()
    board = BoardEmulator(patient)
    first = of_type(run(board, 0.0, 0.05), SensorFrame)
    assert patient.valves == [(0.0, 1.0)] and all(f.failsafe and f.exhaust_open for f in first)
    board.receive(command(0.6, 0.2, seq=0), 0.05)
    assert not board.failsafe and patient.valves[-1] == (0.6, 0.2)
    board.receive(encode(Heartbeat(1), 1), 0.1)   # a heartbeat is not a command
    running = of_type(run(board, 0.05, 0.15), SensorFrame)
    assert not any(f.failsafe for f in running)
    later = of_type(run(board, 0.15, 0.3), SensorFrame)
    assert board.failsafe and patient.valves[-1] == (0.0, 1.0)
    assert all(f.failsafe and f.exhaust_open and not f.inflate_open for f in later)
    bad = packet(CommandFrame(0.6, 0.2), 2)
    board.receive(frame_packet(bad[:-1] + bytes([bad[-1] ^ 1])), 0.3)   # a bad CRC: still safe
    assert board.failsafe and board.errors().crc_errors == 1
    board.receive(command(0.1, 0.0, seq=3), 0.31)
    assert not board.failsafe and patient.valves[-1] == (0.1, 0.0)
    assert board.commands == 2


def test_the_timeout_is_measured_from_the_last_valid_command():
    patient = FakePatient()
    board = BoardEmulator(patient)
    writer = FrameWriter()
    for k in range(10):   # a command every 25 ms keeps it out of failsafe
        board.receive(writer.encode(CommandFrame(0.2, 0.1)), k * 0.025)
        run(board, k * 0.025, (k + 1) * 0.025)
        assert not board.failsafe
    board.poll(9 * 0.025 + 0.0999)
    assert not board.failsafe
    board.poll(9 * 0.025 + 0.1)
    assert board.failsafe and patient.valves[-1] == (0.0, 1.0)


def test_the_board_answers_a_hello():
    board = BoardEmulator(FakePatient())
    reader = FrameReader()
    reader.feed(board.poll(0.0))
    board.receive(encode(Hello(), 0), 0.001)
    assert reader.feed(board.poll(0.002)) == [Hello()]


def faulty_run(faults: BoardFaults, stop: float = 0.5):
    reader = FrameReader()
    pairs = run(BoardEmulator(FakePatient(), faults=faults), 0.0, stop, reader=reader)
    return pairs, reader.errors()


def test_silence_stops_the_sensor_frames_but_not_the_heartbeats():
    pairs, errors = faulty_run(BoardFaults(silence_after=0.2))
    assert max(f.t_us for f in of_type(pairs, SensorFrame)) == 190_000
    assert len(of_type(pairs, Heartbeat)) == 5 and errors.total == 0


def test_garbage_replaces_every_frame():
    pairs, errors = faulty_run(BoardFaults(garbage_after=0.2, seed=3))
    assert len(pairs) == 1 + 20 + 2   # hello, sensors and heartbeats before 0.2 s
    assert errors.crc_errors + errors.framing_errors >= 1   # random bytes hold few 0x00


def test_crc_corruption_is_counted_frame_by_frame():
    pairs, errors = faulty_run(BoardFaults(crc_errors_after=0.2))
    assert len(pairs) == 1 + 20 + 2
    assert errors.crc_errors == 30 + 3 and errors.framing_errors == 0


def test_sequence_gaps_are_counted_frame_by_frame():
    pairs, errors = faulty_run(BoardFaults(seq_gap_after=0.2))
    assert len(pairs) == 1 + 50 + 5 and errors.seq_gaps == 30 + 3


def test_close_stops_all_output():
    board = BoardEmulator(FakePatient(), faults=BoardFaults(close_after=0.3))
    assert len(of_type(run(board, 0.0, 0.5), SensorFrame)) == 30
    assert not board.closed(0.299) and board.closed(0.3)


def test_latency_and_jitter_delay_sensor_frames_in_order():
    pairs, errors = faulty_run(BoardFaults(latency=0.002, jitter=0.004, seed=1), stop=1.0)
    delays = [now - f.t_us * 1e-6 for now, f in pairs if isinstance(f, SensorFrame)]
    assert len(delays) >= 99 and errors.total == 0   # in order: no repeats, no gaps
    assert min(delays) >= 0.002 - 1e-9 and max(delays) < 0.006 + MS
    assert max(delays) - min(delays) >= 0.002   # the jitter shows


def test_a_non_finite_reading_is_counted_not_sent():
    board = BoardEmulator(FakePatient(Sample(pressure=math.nan)))
    assert of_type(run(board, 0.0, 0.1), SensorFrame) == []
    assert board.invalid_samples == 10


def test_faults_by_name():
    assert BoardFaults.parse(["silence_after=2", "jitter=0.001", "seed=4"]) == BoardFaults(
        silence_after=2.0, jitter=0.001, seed=4)
    with pytest.raises(SettingsError, match="silence_after, garbage_after"):
        BoardFaults.parse(["silense_after=2"])
    with pytest.raises(SettingsError, match="latency must be a time >= 0 s"):
        BoardFaults.parse(["latency=-1"])
    with pytest.raises(SettingsError, match="close_after: 'soon' is not a number"):
        BoardFaults.parse(["close_after=soon"])
    with pytest.raises(SettingsError, match="sensor_period must be > 0"):
        BoardEmulator(FakePatient(), sensor_period=0)


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(slave, termios.TCSANOW)   # before any byte: a cooked tty would echo them
    yield master, slave
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


@pytest.mark.parametrize("by", ["fd", "name"])
def test_serve_and_board_link_over_a_pty(pty_pair, by):
    """An open descriptor, or the pty's name opened by pyserial as a real port would be."""
    master, slave = pty_pair
    patient = FakePatient()
    board = BoardEmulator(patient)
    stop = threading.Event()
    link = BoardLink(slave if by == "fd" else os.ttyname(slave))   # pyserial flushes at open
    server = threading.Thread(target=board.serve, args=(master, stop), daemon=True)
    server.start()
    try:
        for _ in range(12):   # about 0.3 s of commands at 40 Hz
            assert link.send_command(0.4, 0.3)
            time.sleep(0.025)
        assert link.send_heartbeat()
        assert wait_for(lambda: board.commands == 12, timeout=5.0)
        stop.set()
        server.join()
        assert wait_for(lambda: link.sensor_frames == board.sensor_frames, timeout=5.0)
        assert board.sensor_frames >= 3 and board.dropped_bytes == 0
        assert link.errors() == LinkErrors() and board.errors().total == 0
        assert link.board_version == PROTOCOL_VERSION
        assert (0.4, 0.3) in patient.valves
        frame, received_at = link.latest()
        assert isinstance(frame, SensorFrame) and received_at <= time.monotonic()
        assert link.latest_heartbeat()[0] is not None
    finally:
        stop.set()
        link.close()


def test_a_closed_board_port_is_an_io_error_on_the_link(pty_pair):
    master, slave = pty_pair
    board = BoardEmulator(FakePatient(), faults=BoardFaults(close_after=0.05))
    stop = threading.Event()
    server = threading.Thread(target=board.serve, args=(master, stop), daemon=True)
    server.start()
    link = BoardLink(slave)
    try:
        server.join(timeout=5)
        assert not server.is_alive()   # serve returned by itself, having closed the master
        assert wait_for(lambda: not link.alive, timeout=5.0)
        assert link.errors().io_errors == 1 and "closed" in link.errors().io_error
        assert not link.send_command(0.0, 1.0)   # the write fails, counted, no exception
        assert link.errors().io_errors == 2
    finally:
        stop.set()
        link.close()


class LoopSerial:
    """A pyserial-like object without a descriptor: what is written is read back."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.lock = threading.Lock()

    def read(self, size: int = 1) -> bytes:
        with self.lock:
            data, self.buffer = bytes(self.buffer[:size]), self.buffer[size:]
        return data

    def write(self, data: bytes) -> int:
        with self.lock:
            self.buffer += data
        return len(data)

    def close(self) -> None:
        pass


def test_board_link_over_a_serial_like_object():
    port = LoopSerial()
    link = BoardLink(port)
    try:
        # its own Hello
        assert wait_for(lambda: link.board_version == PROTOCOL_VERSION, timeout=5.0)
        port.write(encode(SensorFrame(5, 0, 0, 0, 0, 2e4), 1) + b"\x13\x37\x00")
        assert wait_for(lambda: link.sensor_frames == 1 and link.errors().framing_errors,
                        timeout=5.0)
        assert link.latest()[0] == SensorFrame(5, 0, 0, 0, 0, 2e4)
        with pytest.raises(ValueError, match="inflate_duty"):
            link.send_command(1.2, 0.0)
    finally:
        link.close()
    assert not link.alive and not link.send_heartbeat()


def test_a_board_waiting_for_its_host_is_silent_until_the_hello():
    """With ``wait_for_host`` the board sends nothing and leaves the patient alone (its clock
    unstarted) until the host's Hello; then it streams as from power-up."""
    patient = FakePatient()
    board = BoardEmulator(patient, wait_for_host=True)
    assert board.poll(0.0) == b"" and board.poll(0.5) == b""
    board.receive(encode(CommandFrame(1.0, 0.0), 0), 0.6)   # a command is not a hello
    assert board.poll(0.7) == b"" and patient.valves == [] and patient.samples == 0
    board.receive(encode(Hello(), 1), 1.0)
    reader = FrameReader()
    frames = reader.feed(board.poll(1.0) + board.poll(1.1))
    assert any(isinstance(f, SensorFrame) for f in frames)
    assert patient.valves[0] == (0.0, 1.0)   # failsafe from its start, as at power-up
