"""A planned command sequence played in place of a controller (``dropfoot runtime --protocol
identification``).

The player answers the loop's controller calls with the next planned command, trial after
trial, and tells the supervisor where the plan stimulates: its FES window for the run
(:class:`~dropfoot.runtime.supervisor.Supervisor` ``window``), so a stimulation the plan does
not hold can never reach the stimulator, and the caps are counted per trial. The valves stay as
the safe state has them (exhaust open): these tests do not inflate the PAM.
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from dropfoot.model.parameters import SAMPLE_PERIOD
from dropfoot.runtime.controller_host import ControllerResult

__all__ = ["SequencePlayer"]


class SequencePlayer:
    """Plays ``trials`` (objects with ``test``, ``index`` and a per-tick ``pulse_width`` array
    [us]) one tick per call, each trial once the foot has been still for ``settle_s``.

    Attributes
    ----------
    guid, sha256, pid
        What the run log records of a controller (the sequence has no FMU).
    """

    guid = "protocol"
    sha256 = ""
    pid = None

    def __init__(self, trials: Sequence[Any], sample_period: float = SAMPLE_PERIOD,
                 settle_s: float = 1.0, still_rad_s: float = 0.05) -> None:
        if not trials:
            raise ValueError("a protocol needs at least one trial")
        self.trials = list(trials)
        self.sample_period = float(sample_period)
        self._trial = 0
        self._tick = 0
        self._played: tuple[str, int, float] | None = None
        self._planned = 0.0
        self._trial_start = 0.0
        # each trial starts from rest, as the clinic's and the paper's probe do: once the foot
        # has been still (|theta_dot| below still_rad_s) for settle_s
        self._settle_ticks = max(1, round(settle_s / self.sample_period))
        self.still_rad_s = float(still_rad_s)
        self._still = 0

    # -- what the loop calls as it would a controller host ------------------------------------
    def start(self) -> None:
        """Nothing to start (the interface of a controller host)."""

    def close(self) -> None:
        """Nothing to stop."""

    def _start_value(self, name: str) -> float | None:
        return None

    @property
    def done(self) -> bool:
        """Every trial has been played."""
        return self._trial >= len(self.trials)

    @property
    def played(self) -> tuple[str, int, float] | None:
        """``(test, trial index, time into the trial)`` of the tick the last call played
        (None before the first)."""
        return self._played

    def step(self, t: float, inputs: Mapping[str, float]) -> ControllerResult:
        """The planned command at controller time ``t`` [s] (``inputs`` only say whether the
        foot is still); 0 us once every trial is played.

        A trial's tick is counted from its start on the controller's time, so ticks the loop
        missed are skipped in the plan as in the recording: the trial keeps its timing.
        """
        pulse = 0.0
        if not self.done and self._tick == 0 and not self._settled(inputs):
            self._played = None   # waiting: no trial time, so no stimulation window
        elif not self.done:
            trial = self.trials[self._trial]
            if self._tick == 0:
                self._trial_start = t
            k = max(self._tick, round((t - self._trial_start) / self.sample_period))
            if k < trial.ticks:
                pulse = float(trial.pulse_width[k])
                self._played = (trial.test, trial.index, k * self.sample_period)
            else:   # the trial's time ran out in missed ticks
                self._played = None
            self._tick = k + 1
            if self._tick >= trial.ticks:
                self._trial, self._tick = self._trial + 1, 0
        self._planned = pulse
        outputs = {"pulse_width": pulse, "valve_inflate": 0.0, "valve_exhaust": 1.0,
                   "theta_ref": 0.0}
        return ControllerResult(outputs, None, 0.0)

    def _settled(self, inputs: Mapping[str, float]) -> bool:
        speed = abs(float(inputs.get("theta_dot", 0.0)))
        self._still = self._still + 1 if speed < self.still_rad_s else 0
        if self._still >= self._settle_ticks:
            self._still = 0
            return True
        return False

    # -- the supervisor's window ---------------------------------------------------------------
    def window(self, trial_time: float) -> bool:
        """True where the plan stimulates: at the tick the last call played (the supervisor
        asks right after it)."""
        return self._played is not None and abs(trial_time - self._played[2]) < 1e-9 \
            and self._planned > 0.0
