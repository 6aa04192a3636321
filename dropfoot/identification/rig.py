"""The identification tests the orthosis itself can run (``dropfoot runtime --protocol
identification``): their command sequences, and their recordings as the test files of
:mod:`dropfoot.identification.data`.

The orthosis measures the ankle angle (the IMUs) and the PAM pressure; it has no torque cell
and no flow meter. Of Definition 1's tests it can therefore run

* ``irc_free``, the Section 4.2 variant of test 2: the foot hangs free, a slow FES ramp and
  steps, the angle recorded (what ``dropfoot identify`` fits the recruitment curve to);
* the **fatigue probe** of §4.5: 300 us for 1 s from rest, the angle's rise recorded
  (``probe.csv``; compared before and after a session, Table 7).

The others need the rig's torque cell (tests 1, 2 with the foot fixed, 3, 4, 5) or the bench's
flow meter and length gauge (tests 6, 7): ``dropfoot clinic`` describes them, a rig records them.

Each test is a list of **trials**. The runtime plays each trial's planned commands tick by
tick through the safety supervisor, whose FES window becomes the trial's planned stimulation
(nothing is stimulated where the plan does not stimulate), its caps counted per trial. The
ramp is 4 s here (the clinic's virtual test: 10 s) so that a trial stays within the
supervisor's largest per-trial stimulation (5 s, ``limits-identification.toml``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from dropfoot.identification.data import FORMATS, TRIAL
from dropfoot.model.parameters import SAMPLE_PERIOD

__all__ = ["RIG_TESTS", "RIG_PROTOCOLS", "Trial", "rig_trials", "write_rig_files"]


RIG_PROTOCOLS: dict[str, str] = {
    "irc_free": "foot hanging free: 1 s rest, ramp 0-300 us over 4 s, 2 s rest; then 1 s rest "
                "and three steps (90-280 us, seeded) of 1.5 s on, 1.5 s off; 40 Hz",
    "probe": "the fatigue probe of section 4.5: 2 s rest, 300 us for 1 s, 1 s rest; 40 Hz",
}
"""What each test plays (the trials in order)."""

RIG_TESTS = tuple(RIG_PROTOCOLS)


@dataclass(frozen=True)
class Trial:
    """One trial: a planned command per tick from its start."""

    test: str
    index: int
    pulse_width: np.ndarray
    """Planned pulse width per tick [us]."""

    @property
    def ticks(self) -> int:
        return int(self.pulse_width.size)

    @property
    def stimulated_s(self) -> float:
        """Planned stimulated time [s] (what the supervisor's per-trial cap must allow)."""
        return float(np.count_nonzero(self.pulse_width > 0) * SAMPLE_PERIOD)

    @property
    def longest_burst_s(self) -> float:
        """Longest planned stimulation without a tick of rest [s]."""
        longest = run = 0
        for on in self.pulse_width > 0:
            run = run + 1 if on else 0
            longest = max(longest, run)
        return longest * SAMPLE_PERIOD


def _ticks(seconds: float) -> int:
    return round(seconds / SAMPLE_PERIOD)


def _irc_free(rng: np.random.Generator) -> list[np.ndarray]:
    ramp = np.concatenate([np.zeros(_ticks(1.0)),
                           np.linspace(0.0, 300.0, _ticks(4.0)), np.zeros(_ticks(2.0))])
    steps = [np.zeros(_ticks(1.0))]
    for level in rng.uniform(90.0, 280.0, 3):
        steps += [np.full(_ticks(1.5), level), np.zeros(_ticks(1.5))]
    return [ramp, np.concatenate(steps)]


def _probe(rng: np.random.Generator) -> list[np.ndarray]:
    return [np.concatenate([np.zeros(_ticks(2.0)), np.full(_ticks(1.0), 300.0),
                            np.zeros(_ticks(1.0))])]


_PLANS = {"irc_free": _irc_free, "probe": _probe}


def rig_trials(tests: Sequence[str] = RIG_TESTS, seed: int = 0) -> list[Trial]:
    """The trials of ``tests``, in order.

    Raises
    ------
    ValueError
        An unknown test, naming the known ones.
    """
    unknown = [t for t in tests if t not in _PLANS]
    if unknown or not tests:
        raise ValueError(f"unknown rig test(s) {', '.join(unknown) or '(none)'}; the orthosis "
                         f"can run {', '.join(RIG_TESTS)}")
    rng = np.random.default_rng(seed)
    trials = []
    for test in tests:
        for index, pulse in enumerate(_PLANS[test](rng)):
            trials.append(Trial(test, index, np.round(pulse, 3)))
    return trials


def write_rig_files(ticks: pd.DataFrame, folder: Path | str,
                    metadata: Mapping[str, object] | None = None) -> list[Path]:
    """Write each test's recording as ``<test>.csv`` (the formats of
    :mod:`dropfoot.identification.data`; ``probe.csv`` with time, pulse_width, theta).

    Parameters
    ----------
    ticks
        The run log's ticks of a protocol run (:func:`dropfoot.runtime.runlog.read_ticks`):
        ``trial_test``, ``trial_index``, ``trial_time``, ``cmd_pulse_width`` (what reached
        the stimulator, after the supervisor) and ``theta`` (measured) per tick.
    folder
        Where to write (created).
    metadata
        ``# key: value`` header lines (patient, limits file, log).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    played = ticks.dropna(subset=["trial_test", "theta"])
    written = []
    for test, rows in played.groupby("trial_test", sort=False):
        columns = list(FORMATS[test].names) if test in FORMATS else \
            ["time", "pulse_width", "theta"]
        lines = [f"# test: {test}", f"# protocol: {RIG_PROTOCOLS.get(str(test), '')}",
                 "# recorded by: dropfoot runtime --protocol identification (the orthosis: "
                 "IMU angle, the pulse width the supervisor let through)"]
        lines += [f"# {k}: {v}" for k, v in (metadata or {}).items()]
        lines.append(",".join([TRIAL] + columns))
        values = {"time": rows["trial_time"], "pulse_width": rows["cmd_pulse_width"],
                  "theta": rows["theta"]}
        for trial, time, pulse, theta in zip(rows["trial_index"].astype(int), values["time"],
                                             values["pulse_width"], values["theta"]):
            row = {"time": time, "pulse_width": pulse, "theta": theta}
            lines.append(",".join([str(trial)] + [f"{row[c]:.9g}" for c in columns]))
        path = folder / f"{test}.csv"
        path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        written.append(path)
    return written
