"""dropfoot.io.progress: a bar on a terminal (even one of size 0), a line per stage elsewhere."""
from __future__ import annotations

import fcntl
import io
import os
import pty
import re
import struct
import termios

from dropfoot.io.progress import Progress, terminal_size


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _log(**kwargs) -> tuple[Progress, io.StringIO, Clock]:
    stream, clock = io.StringIO(), Clock()
    return Progress(stream=stream, clock=clock, **kwargs), stream, clock


# ------------------------------------------------------------------------------ not a terminal
def test_away_from_a_terminal_each_stage_is_one_line():
    progress, stream, clock = _log()
    assert not progress.terminal  # a StringIO is not a terminal
    simulating = progress.stage("simulating 60 gait cycles", total=66.0, unit="s",
                                then="scoring")
    for k in range(67):  # 66 s simulated at one second of wall time per second
        clock.t = 100.0 + k
        simulating.advance_to(float(k))
    progress.stage("writing results")
    clock.t += 1.0
    progress.done()
    assert stream.getvalue().splitlines() == [
        "simulating 60 gait cycles (66.0 s)...",
        *(f"simulating 60 gait cycles: {k:.1f}/66.0 s ({100 * k / 66:.0f} %)"
          for k in range(10, 61, 10)),  # one line per 10 s of wall time
        "scoring...", "writing results...", "done in 67.0 s"]


def test_at_most_one_line_per_interval_however_many_updates():
    progress, stream, clock = _log(interval=10.0)
    stage = progress.stage("evaluating", total=10_000, unit="eval")
    for done in range(1, 10_001):
        clock.t = 100.0 + done / 100  # 100 s in all
        stage(done, 10_000)
    assert len(stream.getvalue().splitlines()) == 1 + 10


def test_a_lazy_stage_shows_at_its_first_update_only():
    """E.g. the simulation stage: the API checks its inputs before the first step; a refused
    input must not follow a stage line."""
    progress, stream, _ = _log()
    stage = progress.stage("simulating", total=1.0, unit="s", lazy=True)
    assert stream.getvalue() == ""
    stage.advance_to(0.0)
    assert stream.getvalue() == "simulating (1.0 s)...\n"


def test_disabled_shows_nothing():
    progress, stream, _ = _log(enabled=False)
    progress.stage("simulating", total=1.0, unit="s").advance_to(1.0)
    progress.stage("writing results")
    progress.done()
    assert stream.getvalue() == ""


def test_batches_of_the_optimiser_add_up():
    """The optimiser reports (done, total) per generation, starting again at each."""
    progress, stream, clock = _log()
    stage = progress.stage("optimizing", unit="eval")
    for _generation in range(3):
        for done in range(1, 5):
            stage.add_batch(done, 4)
    assert stage.n == 12
    clock.t += 11
    stage.add_batch(1, 1)
    assert stream.getvalue().splitlines()[-1] == "optimizing: 13 eval"


def test_positions_only_move_forward_and_stop_at_the_total():
    progress, _, _ = _log()
    stage = progress.stage("simulating", total=2.0, unit="s")
    stage.advance_to(1.5)
    stage.advance_to(1.0)
    assert stage.n == 1.5
    stage.advance_to(2.0000001)  # k * base_step past the total by round-off
    assert stage.n == 2.0 and stage.complete


# ---------------------------------------------------------------------------------- terminal
def test_a_terminal_of_size_zero_gets_a_bar_of_the_fallback_size(monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.delenv("LINES", raising=False)
    master, slave = pty.openpty()
    try:
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 0, 0, 0, 0))
        with os.fdopen(slave, "w", closefd=False) as stream:
            assert stream.isatty() and os.get_terminal_size(slave) == (0, 0)
            assert terminal_size(stream) == (80, 24)
            monkeypatch.setenv("COLUMNS", "120")
            assert terminal_size(stream) == (120, 24)
    finally:
        os.close(master)
        os.close(slave)


def test_the_bar_is_drawn_when_the_terminal_reports_no_size():
    """tqdm draws nothing in a terminal of 0 lines; the fallback size makes it draw."""
    stream = io.StringIO()  # no fileno: the size is unknown, as in a terminal of size 0
    progress = Progress(stream=stream, terminal=True)
    stage = progress.stage("simulating 2 gait cycles", total=2.2, unit="s")
    stage.advance_to(2.2)
    progress.done()
    text = stream.getvalue()
    assert "simulating 2 gait cycles: 100%" in text and "2.2/2.2 s simulated" in text
    assert re.search(r"100%\|[#█]{10,}\|", text), text
    assert max(len(line) for line in text.replace("\r", "\n").splitlines()) <= 80


def test_stages_without_a_size_are_lines_on_a_terminal_too():
    stream = io.StringIO()
    progress = Progress(stream=stream, terminal=True)
    progress.stage("writing results")
    progress.done()
    assert stream.getvalue().splitlines() == ["writing results...", "done in 0.0 s"]
