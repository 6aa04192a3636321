"""Progress on stderr, the same for every command.

A command runs in stages (``simulating 60 cycles``, ``scoring``, ``writing results``)::

    progress = Progress(enabled=not args.no_progress)
    with progress:
        run = simulate(..., progress=progress.stage("simulating 60 cycles", total=66.0,
                                                      unit="s").advance_to)
        progress.stage("writing results")
        write(run)
        progress.done()                                  # "done in 12.3 s"

On a terminal a stage with a size (simulated seconds, evaluations) is a tqdm bar, as wide as
the terminal (80 x 24 when the terminal reports a size of 0), and a stage without one is a line.
Anywhere else (a log file, a pipe, CI) every stage is one line when it starts, followed by at
most one line every :data:`LOG_INTERVAL_S` seconds while it runs: no bar redraws in the log, and
never minutes of silence.
"""
from __future__ import annotations

import os
import sys
import time
from typing import IO, Callable

__all__ = ["Progress", "Stage", "count", "is_terminal", "terminal_size",
           "DEFAULT_WIDTH", "DEFAULT_HEIGHT", "LOG_INTERVAL_S"]

DEFAULT_WIDTH = 80
"""Bar width when the terminal reports none (size 0, as some IDE consoles and containers do)."""

DEFAULT_HEIGHT = 24
"""Terminal height assumed when the terminal reports none."""

LOG_INTERVAL_S = 10.0
"""Away from a terminal, the least time between two lines of one stage."""


def is_terminal(stream: IO[str] | None) -> bool:
    """Whether ``stream`` is an interactive terminal."""
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


def terminal_size(stream: IO[str] | None) -> tuple[int, int]:
    """``(columns, lines)`` of the terminal behind ``stream``; where it reports 0 (some IDE
    consoles, containers and ``script``), ``$COLUMNS``/``$LINES`` or 80 x 24. (tqdm draws no
    bar at all in a terminal of 0 lines.)"""
    try:
        columns, lines = os.get_terminal_size(stream.fileno())  # type: ignore[union-attr]
    except (AttributeError, OSError, ValueError):
        columns, lines = 0, 0
    return (columns if columns > 0 else _from_environment("COLUMNS", DEFAULT_WIDTH),
            lines if lines > 0 else _from_environment("LINES", DEFAULT_HEIGHT))


def _from_environment(name: str, default: int) -> int:
    try:
        value = int(os.environ.get(name, ""))
    except ValueError:
        return default
    return value if value > 0 else default


def count(n: int, noun: str) -> str:
    """``count(1, "gait cycle")`` -> ``"1 gait cycle"``; ``count(60, ...)`` -> ``"60 gait
    cycles"``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _amount(value: float, unit: str) -> str:
    """Simulated seconds with one decimal, counts as whole numbers."""
    return f"{value:.1f}" if unit == "s" else f"{value:.0f}"


class Stage:
    """One stage of a :class:`Progress`; made by :meth:`Progress.stage`.

    Its methods are the progress callbacks of the package: :meth:`advance_to` takes a position
    (simulated time [s]), calling the stage takes ``(done, total)`` (as
    :meth:`dropfoot.studies.executor.Executor.map` reports), and :meth:`add_batch` takes the
    per-batch ``(done, total)`` of the optimiser, which starts again at each generation.
    """

    def __init__(self, progress: Progress, text: str, total: float | None, unit: str,
                 then: str | None):
        self.progress = progress
        self.text = text
        self.total = total
        self.unit = unit
        self.then = then
        self.n: float = 0  # an int while counting evaluations (tqdm shows "4/4", not "4.0/4")
        self._batch = 0
        self._bar = None
        self._opened = False
        self._closed = False
        self._last_line = 0.0

    @property
    def complete(self) -> bool:
        """Whether the position reached the total."""
        return self.total is not None and self.n >= self.total * (1 - 1e-9)

    def open(self) -> None:
        """Show the stage (its line, or its bar on a terminal); done by the first update."""
        if self._opened or self._closed:
            return
        self._opened = True
        p = self.progress
        if not p.enabled:
            return
        if p.current is not None:  # a lazy stage opening after another one started
            p.current.close()
        p.current = self
        if p.terminal and (self.total is not None or self.unit):
            from tqdm import tqdm

            bar_format = None
            if self.unit == "s" and self.total is not None:
                bar_format = ("{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s "
                              "simulated [{elapsed}<{remaining}]")
            columns, lines = terminal_size(p.stream)
            self._bar = tqdm(total=self.total, desc=self.text, unit=self.unit or "it",
                             file=p.stream, ncols=columns, nrows=lines, bar_format=bar_format)
        else:
            total = (f" ({_amount(self.total, self.unit)} {self.unit})"
                     if self.total and self.unit else "")
            p.line(f"{self.text}{total}...")
        self._last_line = p.clock()

    def advance_to(self, n: float) -> None:
        """Move to position ``n`` (it only moves forward, and not past the total)."""
        self.open()
        if self._closed:
            return
        if self.total is not None:
            n = min(n, self.total)
        if n <= self.n:
            return
        if self._bar is not None:
            self._bar.update(n - self.n)
        self.n = n
        self._log()
        if self.then is not None and self.complete:
            self.progress.stage(self.then)

    def __call__(self, done: int, total: int) -> None:
        """``progress(done, total)`` of ``Executor.map``."""
        if total != self.total:
            self.total = total
            if self._bar is not None:
                self._bar.total = total
        self.advance_to(done)

    def add_batch(self, done: int, total: int) -> None:
        """``progress(done, total)`` per batch of evaluations: adds up over the batches."""
        self.advance_to(self.n + max(0, done - self._batch))
        self._batch = done if done < total else 0

    def _log(self) -> None:
        p = self.progress
        if not p.enabled or p.terminal or p.clock() - self._last_line < p.interval:
            return
        self._last_line = p.clock()
        unit = f" {self.unit}" if self.unit else ""
        done = _amount(self.n, self.unit)
        if self.total:
            p.line(f"{self.text}: {done}/{_amount(self.total, self.unit)}{unit} "
                   f"({100 * self.n / self.total:.0f} %)")
        else:
            p.line(f"{self.text}: {done}{unit}")

    def close(self) -> None:
        """End the stage (closes its bar; idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        if self.progress.current is self:
            self.progress.current = None


class Progress:
    """The progress of one command, stage by stage, on stderr.

    Parameters
    ----------
    enabled
        ``False`` shows nothing (``--no-progress``).
    stream
        Where to write (default: ``sys.stderr`` at the time of the call).
    terminal
        Bars (``True``) or lines (``False``); by default bars when ``stream`` is a terminal.
    interval
        Away from a terminal, the least time [s] between two lines of one stage.
    clock
        Seconds, monotonic (for tests).
    """

    def __init__(self, enabled: bool = True, *, stream: IO[str] | None = None,
                 terminal: bool | None = None, interval: float = LOG_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic):
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled and self.stream is not None
        self.terminal = is_terminal(self.stream) if terminal is None else terminal
        self.interval = interval
        self.clock = clock
        self.started = clock()
        self.current: Stage | None = None

    def line(self, text: str) -> None:
        """Write one line (nothing when disabled)."""
        if self.enabled:
            print(text, file=self.stream, flush=True)

    def stage(self, text: str, total: float | None = None, unit: str = "", *,
              lazy: bool = False, then: str | None = None) -> Stage:
        """End the current stage and start the next.

        Parameters
        ----------
        text
            What happens, e.g. ``"simulating 60 cycles"``.
        total
            The size of the stage (in ``unit``), for a bar and a percentage.
        unit
            ``"s"`` (simulated seconds, shown as such), ``"eval"``, ...; with a unit but no
            total, a terminal shows a counter.
        lazy
            Show the stage at its first update only: for a stage whose callback a function
            calls after its checks, so that a refused input is not preceded by a stage line.
        then
            The stage that starts when this one reaches its total (e.g. ``"scoring"`` after
            the simulation, inside the same call).

        Returns
        -------
        Stage
            Its methods are the progress callbacks to pass on.
        """
        self.end_stage()
        stage = Stage(self, text, total, unit, then)
        if not lazy:
            stage.open()
        return stage

    def end_stage(self) -> None:
        """End the current stage, if any."""
        if self.current is not None:
            self.current.close()

    def done(self) -> None:
        """End the last stage and print ``done in 12.3 s``."""
        self.end_stage()
        self.line(f"done in {self.clock() - self.started:.1f} s")

    def close(self) -> None:
        """End the current stage (closes a bar after an error or Ctrl-C)."""
        self.end_stage()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
