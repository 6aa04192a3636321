"""The planned-sequence player of ``runtime --protocol identification`` and its supervisor
window: the plan is played in order, each trial from rest, and nothing it does not plan is
stimulated."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dropfoot.identification.rig import Trial
from dropfoot.runtime.limits import PatientLimits
from dropfoot.runtime.sequence import SequencePlayer
from dropfoot.runtime.supervisor import Observation, State, Supervisor

STILL = {"theta": -0.3, "theta_dot": 0.0, "cycle_time": 1.1, "pressure": 0.0}
MOVING = {**STILL, "theta_dot": 0.5}


def _player(settle_s: float = 0.05) -> SequencePlayer:
    trials = [Trial("probe", 0, np.array([0.0, 300.0, 300.0, 0.0])),
              Trial("irc_free", 0, np.array([100.0, 0.0]))]
    return SequencePlayer(trials, settle_s=settle_s)


def test_the_player_plays_each_trial_in_order_once_the_foot_is_still():
    player = _player(settle_s=0.05)   # two still ticks
    assert player.step(0.0, MOVING).outputs["pulse_width"] == 0.0 and player.played is None
    pulses = [player.step(0.0, STILL).outputs["pulse_width"] for _ in range(10)]
    # a still tick more (two in all), the probe's 4 ticks, a still tick, two more, the rest
    assert pulses == [0.0, 0.0, 300.0, 300.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0]
    assert player.done and player.step(0.0, STILL).outputs["pulse_width"] == 0.0


def test_a_moving_foot_holds_the_next_trial_back():
    player = _player(settle_s=0.05)
    for inputs in (STILL, MOVING, STILL):   # the stillness count restarts when it moves
        player.step(0.0, inputs)
    assert player.played is None
    player.step(0.0, STILL)
    assert player.played == ("probe", 0, 0.0)


def test_the_window_is_the_plan_and_the_supervisor_keeps_to_it():
    """A controller output above the plan's zero is stimulated nowhere: the window is the
    plan's own (the player's outputs are the plan, so this checks the supervisor's side)."""
    player = _player(settle_s=0.025)
    supervisor = Supervisor(PatientLimits(current_mA=20.0, per_cycle_max_s=5.0,
                                          continuous_max_s=4.5), 1.1, 0.66,
                            window=player.window)
    obs = dict(theta=-0.3, theta_dot=0.0, pressure=0.0, sensor_age=0.005)
    supervisor.tick(Observation(now=0.0, **obs))
    assert supervisor.arm()
    sent = []
    for k in range(1, 12):
        player.step(0.0, STILL)
        played = player.played
        forced = {"pulse_width": 250.0, "valve_inflate": 0.0, "valve_exhaust": 1.0,
                  "theta_ref": 0.0}   # a plan gone wrong: stimulate every tick
        result = supervisor.tick(Observation(now=0.025 * k, cycle_time=None if played is None
                                             else played[2], outputs=forced, **obs))
        sent.append(result.commands.pulse_width_us)
        assert result.state is not State.SAFE_STOP
    # settled at once (one still tick): the probe 0, 300, 300, 0, then irc_free 100, 0, done
    planned = [0.0, 250.0, 250.0, 0.0, 250.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert sent == planned   # only where the plan stimulates (at the forced level)
    assert not player.window(math.nan)


def test_a_player_needs_a_trial():
    with pytest.raises(ValueError, match="at least one trial"):
        SequencePlayer([])


def test_missed_ticks_are_skipped_in_the_plan_so_a_trial_keeps_its_timing():
    """Called at controller times with a gap (ticks 2 and 3 missed), the player plays the
    plan's tick for each time, not the next one in order."""
    trial = Trial("irc_free", 0, np.array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0]))
    player = SequencePlayer([trial], settle_s=0.025)
    times = [0.0, 0.025, 0.1, 0.125]   # 0.05 and 0.075 missed
    pulses = [player.step(t, STILL).outputs["pulse_width"] for t in times]
    assert pulses == [10.0, 20.0, 50.0, 60.0]
    assert player.done and player.played == ("irc_free", 0, 0.125)
