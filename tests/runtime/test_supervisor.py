"""The safety supervisor: its states, each rule against a closed form, and, fuzzed, that no
controller output and no observation can make it send a command outside the limits or leave
SAFE_STOP."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dropfoot.control.pid import fes_active
from dropfoot.runtime.limits import DEVICE_PULSE_WIDTH_US, PatientLimits
from dropfoot.runtime.supervisor import (
    SAFE_COMMANDS,
    Commands,
    Fault,
    Observation,
    State,
    Supervisor,
)

T, T_SWING, H = 1.1, 0.66, 0.025
SENSORS = dict(theta=0.0, theta_dot=0.0, pressure=1e5, sensor_age=0.01)


def outputs(pulse=100.0, inflate=0.0, exhaust=1.0, theta_ref=0.0) -> dict[str, float]:
    return {"pulse_width": pulse, "valve_inflate": inflate, "valve_exhaust": exhaust,
            "theta_ref": theta_ref}


def running(limits: PatientLimits | None = None, **timing) -> Supervisor:
    """A supervisor in RUN after one INIT tick, arm() and one tick with a cycle."""
    sup = Supervisor(limits or PatientLimits(), timing.get("cycle_period", T),
                     timing.get("t_swing", T_SWING), H)
    sup.tick(Observation(now=0.0, **SENSORS))
    assert sup.arm()
    sup.tick(Observation(now=H, cycle_time=0.0, outputs=outputs(0.0), **SENSORS))
    assert sup.state is State.RUN
    return sup


def tick(sup: Supervisor, k: int, cycle_time: float | None = 0.7, **changes):
    values = {**SENSORS, "outputs": outputs(), **changes}
    return sup.tick(Observation(now=k * H, cycle_time=cycle_time, **values))


# -- states -----------------------------------------------------------------------------------
def test_the_states_in_order_and_safe_commands_until_run():
    sup = Supervisor(PatientLimits(), T, T_SWING, H)
    first = sup.tick(Observation(now=0.0))  # nothing received yet: no fault, no arming
    assert first.state is State.INIT and first.commands == SAFE_COMMANDS and not sup.arm()
    sup.tick(Observation(now=H, **SENSORS))
    assert sup.arm() and sup.state is State.ARMED
    armed = sup.tick(Observation(now=2 * H, outputs=outputs(200.0, 1.0, 0.0), **SENSORS))
    assert armed.state is State.ARMED and armed.commands == SAFE_COMMANDS  # no cycle yet
    run = sup.tick(Observation(now=3 * H, cycle_time=0.7, outputs=outputs(200.0, 1.0, 0.0),
                               **SENSORS))
    assert (run.previous_state, run.state) == (State.ARMED, State.RUN)
    assert run.commands == Commands(200.0, 20.0, 1.0, 0.0) and run.clamps == ()


def test_arm_needs_a_healthy_tick_and_a_fault_in_init_stops():
    sup = Supervisor(PatientLimits(), T, T_SWING, H)
    stale = sup.tick(Observation(now=0.0, **{**SENSORS, "sensor_age": 1.0}))
    assert stale.state is State.SAFE_STOP and not sup.arm()
    assert sup.reasons == ["sensors: data 1.0 s old (allowed <= 0.05 s)"]


def test_safe_stop_is_latched():
    sup = running()
    stop = tick(sup, 2, faults=[Fault("stimulator", "no acknowledgement")])
    assert stop.reasons == ("stimulator: no acknowledgement",)
    assert stop.commands == SAFE_COMMANDS and stop.previous_state is State.RUN
    for k in range(3, 10):
        after = tick(sup, k)
        assert after.state is State.SAFE_STOP and after.commands == SAFE_COMMANDS
    assert not sup.arm() and sup.reasons == ["stimulator: no acknowledgement"]


def test_stop_latches_from_outside_a_tick():
    sup = running()
    assert sup.stop("signal: SIGTERM") == SAFE_COMMANDS
    assert tick(sup, 2).commands == SAFE_COMMANDS and sup.reasons == ["signal: SIGTERM"]


# -- the rules of a RUN tick ------------------------------------------------------------------
def test_eq18_clamps_the_pulse_width_and_the_valve_duties():
    sup = running()
    high = tick(sup, 2, outputs=outputs(1e9, 7.0, -3.0))
    assert high.commands == Commands(300.0, 20.0, 1.0, 0.0)
    assert high.clamps == ("pulse_width_range", "valve_range")
    low = tick(sup, 3, outputs=outputs(-50.0, -1.0, 0.5))
    assert low.commands == Commands(0.0, 0.0, 0.0, 0.5) and "pulse_width_range" in low.clamps


@pytest.mark.parametrize("cycle_period", [1.1, 1.5])
def test_the_fes_window_is_the_controllers(cycle_period):
    """Stimulation is allowed exactly where the controllers' own rule stimulates
    (control.pid.fes_active, [t_swing, min(t_swing + 0.5, T))): at the default timing the
    window ends with the cycle, with a 1.5 s cycle 0.5 s after toe-off (0.66 + 0.5 rounds to
    1.1600000000000001, so 1.16 is in: the same for both)."""
    sup = running(cycle_period=cycle_period)
    times = [round(0.01 * i, 2) for i in range(0, int(cycle_period * 100) + 1)]
    allowed = [t for t in times if sup.in_fes_window(t)]
    assert allowed == [t for t in times if fes_active(t, T_SWING, 0.5, cycle_period)]
    assert allowed[0] == 0.66 and allowed[-1] == (1.09 if cycle_period == 1.1 else 1.16)


def test_the_fes_window_from_the_cycle_start_is_eq21_as_printed():
    sup = running(PatientLimits(fes_window_from="cycle_start"), cycle_period=1.5)
    assert sup.in_fes_window(0.0) and sup.in_fes_window(1.15) and not sup.in_fes_window(1.17)


def test_no_pulse_outside_the_window_or_before_a_cycle():
    sup = running()
    out = tick(sup, 2, cycle_time=0.3)
    assert out.commands.pulse_width_us == 0.0 and out.commands.current_mA == 0.0
    assert out.clamps == ("fes_window",)
    assert tick(sup, 3, cycle_time=None).clamps == ("no_cycle",)


def test_the_per_cycle_cap_counts_ticks_and_resets_at_a_new_cycle():
    """0.1 s per cycle at 25 ms: four stimulated ticks, the fifth is cut; a new cycle (cycle
    time going back) allows four more."""
    sup = running(PatientLimits(per_cycle_max_s=0.1))
    pulses = [tick(sup, k, cycle_time=0.7 + 0.025 * k).commands.pulse_width_us
              for k in range(2, 8)]
    assert pulses == [100.0] * 4 + [0.0, 0.0]
    assert tick(sup, 8, cycle_time=0.9).clamps == ("per_cycle_cap",)
    again = [tick(sup, k, cycle_time=0.66 + 0.025 * k).commands.pulse_width_us
             for k in range(0, 6)]  # the cycle time went back from 0.9 to 0.66: a new cycle
    assert again == [100.0] * 4 + [0.0, 0.0]


def test_the_continuous_cap_needs_a_tick_of_rest():
    """With 0.075 s of continuous stimulation allowed: three ticks on, one cut, then a rest
    tick restarts the count."""
    sup = running(PatientLimits(continuous_max_s=0.075, per_cycle_max_s=5.0))
    pulses = [tick(sup, k, outputs=outputs(0.0 if k == 6 else 100.0)).commands.pulse_width_us
              for k in range(2, 10)]
    assert pulses == [100.0, 100.0, 100.0, 0.0, 0.0, 100.0, 100.0, 100.0]


def test_the_slew_limit_slows_rises_but_never_falls():
    sup = running(PatientLimits(pulse_width_slew_us=50.0))
    rising = [tick(sup, k, outputs=outputs(180.0)).commands.pulse_width_us for k in range(2, 7)]
    assert rising == [50.0, 100.0, 150.0, 180.0, 180.0]
    assert tick(sup, 7, outputs=outputs(0.0)).commands.pulse_width_us == 0.0


def test_a_pulse_below_the_device_minimum_is_not_sent():
    """The RehaStim2 would deliver 20 us for a 10 us command: the supervisor sends 0."""
    sup = running()
    out = tick(sup, 2, outputs=outputs(10.0))
    assert out.commands.pulse_width_us == 0.0 and out.clamps == ("device_minimum",)
    assert tick(sup, 3, outputs=outputs(20.0)).commands.pulse_width_us == 20.0


def test_never_both_valves_and_the_exhaust_wins():
    sup = running()
    both = tick(sup, 2, outputs=outputs(0.0, 1.0, 1.0))
    assert (both.commands.inflate, both.commands.exhaust) == (0.0, 1.0)
    assert both.clamps == ("both_valves",)
    part = tick(sup, 3, outputs=outputs(0.0, 0.7, 0.5)).commands
    assert (part.inflate, part.exhaust) == (0.5, 0.5)


def test_the_inflate_slew_limit_when_set():
    sup = running(PatientLimits(inflate_slew=0.25))
    duties = [tick(sup, k, outputs=outputs(0.0, 1.0, 0.0)).commands.inflate for k in range(2, 7)]
    assert duties == [0.25, 0.5, 0.75, 1.0, 1.0]


def test_over_pressure_vents_then_stops_if_it_persists():
    """At or above the limit the PAM vents at once; below it again the timer restarts; 0.5 s
    (20 ticks) over the limit is a fault."""
    sup = running()
    over = dict(pressure=6e5, outputs=outputs(0.0, 1.0, 0.0))
    vent = tick(sup, 2, **over)
    assert (vent.commands.inflate, vent.commands.exhaust) == (0.0, 1.0)
    assert vent.clamps == ("pressure_vent",)
    assert tick(sup, 3, pressure=5.9e5, outputs=outputs(0.0, 1.0, 0.0)).commands.inflate == 1.0
    states = [tick(sup, k, **over).state for k in range(4, 25)]
    assert states == [State.RUN] * 20 + [State.SAFE_STOP]
    assert sup.reasons[0].startswith("pam: pressure 600000 Pa at or above the limit")


# -- faults -----------------------------------------------------------------------------------
@pytest.mark.parametrize("changes, reason", [
    (dict(sensor_age=0.06), "sensors: data 0.06 s old"),
    (dict(sensor_age=None), "sensors: no data"),
    (dict(theta=-1.2), "sensors: implausible angle theta = -1.2 rad"),
    (dict(theta=math.nan), "sensors: implausible angle theta = nan rad"),
    (dict(theta_dot=25.0), "sensors: implausible angular speed"),
    (dict(pressure=math.inf), "sensors: pressure = inf Pa"),
    (dict(cycle_time=math.nan), "gait: cycle_time = nan s"),
    (dict(outputs=None), "controller: no outputs"),
    (dict(outputs=outputs(math.nan)), "controller: output 'pulse_width' = nan (not finite)"),
    (dict(outputs=outputs(theta_ref=-math.inf)), "controller: output 'theta_ref' = -inf"),
    (dict(outputs={"pulse_width": 1.0}), "controller: output 'valve_inflate' missing"),
    (dict(faults=[Fault("signal", "SIGINT")]), "signal: SIGINT"),
    (dict(faults=[Fault("controller", "overrun: no answer within 20 ms")]),
     "controller: overrun"),
])
def test_each_fault_stops_on_the_tick_it_is_seen(changes, reason):
    sup = running()
    out = tick(sup, 2, **changes)
    assert out.state is State.SAFE_STOP and out.commands == SAFE_COMMANDS
    assert any(r.startswith(reason) for r in out.reasons), out.reasons


def test_link_errors_stop_only_past_the_threshold_within_the_window():
    """Three CRC/sequence errors within 1 s are tolerated, a fourth stops; errors further apart
    than the window never add up."""
    sup = running()
    crc = [Fault("crc", "bad frame")]
    spread = [tick(sup, k, faults=crc).state for k in range(2, 200, 15)]  # one per 0.375 s
    assert set(spread) == {State.RUN}
    burst = [tick(sup, k, faults=crc if k % 2 else [Fault("sequence", "gap")]).state
             for k in range(200, 206)]
    assert State.SAFE_STOP in burst and sup.reasons[0].startswith(
        "links: 4 CRC/sequence errors within 1 s (allowed 3)")


# -- fuzzing ----------------------------------------------------------------------------------
ANY_FLOAT = st.one_of(st.floats(), st.sampled_from([math.nan, math.inf, -math.inf, 1e308,
                                                    -1e308, 5e-324, 19.999, 20.0]))
TICKS = st.lists(st.tuples(
    st.one_of(st.none(), st.floats(0.0, T)),  # cycle time
    st.fixed_dictionaries({k: ANY_FLOAT for k in outputs()}),
    st.floats(0.0, 7e5),  # pressure
), min_size=1, max_size=60)


@settings(max_examples=300, deadline=None)
@given(TICKS, st.sampled_from([20.0, 55.0, 300.0]), st.sampled_from([None, 0.3]),
       st.sampled_from(["swing", "cycle_start"]))
def test_whatever_the_controller_outputs_the_commands_are_within_the_limits(
        ticks, slew, inflate_slew, origin):
    limits = PatientLimits(current_mA=30.0, pulse_width_max_us=250.0, pulse_width_slew_us=slew,
                           per_cycle_max_s=0.2, continuous_max_s=0.15, inflate_slew=inflate_slew,
                           pressure_max_Pa=5e5, fes_window_from=origin)
    sup = running(limits)
    last, cycle_stim, continuous, last_ct = SAFE_COMMANDS, 0, 0, 0.0
    for k, (cycle_time, raw, pressure) in enumerate(ticks, start=2):
        out = sup.tick(Observation(now=k * H, cycle_time=cycle_time, outputs=raw,
                                   **{**SENSORS, "pressure": pressure}))
        c = out.commands
        if not all(math.isfinite(v) for v in raw.values()):
            assert out.state is State.SAFE_STOP
        if out.state is State.SAFE_STOP:
            assert c == SAFE_COMMANDS
            break
        assert 0.0 <= c.pulse_width_us <= 250.0
        assert c.pulse_width_us == 0.0 or c.pulse_width_us >= DEVICE_PULSE_WIDTH_US[0]
        assert c.pulse_width_us <= last.pulse_width_us + slew
        assert c.current_mA == (30.0 if c.pulse_width_us > 0 else 0.0)
        if c.pulse_width_us > 0:
            assert sup.in_fes_window(cycle_time)
        assert 0.0 <= c.inflate <= 1.0 and 0.0 <= c.exhaust <= 1.0
        assert c.inflate + c.exhaust <= 1.0
        if inflate_slew is not None:
            assert c.inflate <= last.inflate + inflate_slew + 1e-12
        if pressure >= 5e5:
            assert (c.inflate, c.exhaust) == (0.0, 1.0)
        if cycle_time is not None and cycle_time < last_ct:
            cycle_stim = 0
        stimulated = c.pulse_width_us > 0
        cycle_stim, continuous = cycle_stim + stimulated, (continuous + 1) * stimulated
        assert cycle_stim * H <= 0.2 + 1e-9 and continuous * H <= 0.15 + 1e-9
        last, last_ct = c, (cycle_time if cycle_time is not None else last_ct)


OBSERVATIONS = st.lists(st.builds(
    lambda ct, theta, rate, p, age, raw, faults: (ct, theta, rate, p, age, raw, faults),
    st.one_of(st.none(), ANY_FLOAT), st.one_of(st.none(), ANY_FLOAT), ANY_FLOAT, ANY_FLOAT,
    st.one_of(st.none(), st.floats(0.0, 0.1)),
    st.one_of(st.none(), st.fixed_dictionaries({k: ANY_FLOAT for k in outputs()})),
    st.lists(st.builds(Fault, st.sampled_from(["crc", "sequence", "stimulator", "signal"])),
             max_size=2)), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None)
@given(OBSERVATIONS)
def test_once_safe_stop_always_safe_commands(observations):
    """Arbitrary observations (None, NaN, infinities, faults): every command is within the
    eq. (18) ranges, and from the first SAFE_STOP on every tick is SAFE_STOP with the safe
    commands."""
    sup = running()
    stopped = False
    for k, (ct, theta, rate, p, age, raw, faults) in enumerate(observations, start=2):
        out = sup.tick(Observation(k * H, ct, theta, rate, p, age, raw, faults))
        assert 0.0 <= out.commands.pulse_width_us <= 300.0
        assert out.commands.inflate + out.commands.exhaust <= 1.0
        stopped = stopped or out.state is State.SAFE_STOP
        if stopped:
            assert out.state is State.SAFE_STOP and out.commands == SAFE_COMMANDS
    if stopped:
        assert sup.reasons and not sup.arm()


def test_ticks_skipped_while_stimulating_count_against_the_continuous_cap():
    """The stimulator keeps pulsing through skipped deadlines: they count. With a 1 s cap, 10
    stimulated ticks and a 30-tick gap leave no room for more than the rest of the second."""
    from dropfoot.runtime.limits import PatientLimits
    from dropfoot.runtime.supervisor import Observation, Supervisor

    limits = PatientLimits(current_mA=20.0, continuous_max_s=1.0, per_cycle_max_s=5.0,
                           fes_window_s=5.0, fes_window_from="cycle_start")
    sup = Supervisor(limits, cycle_period=10.0, t_swing=5.0)
    ok = dict(theta=0.0, theta_dot=0.0, pressure=0.0, sensor_age=0.0)
    out = {"pulse_width": 200.0, "valve_inflate": 0.0, "valve_exhaust": 1.0, "theta_ref": 0.0}
    sup.tick(Observation(now=0.0, **ok))
    assert sup.arm()
    sent = []
    times = [0.025 * k for k in range(1, 11)] + [0.025 * k for k in range(41, 45)]
    for t in times:
        sent.append(sup.tick(Observation(now=t, cycle_time=t, outputs=out, **ok)))
    # ticks 1-10 stimulate; after the gap (ticks 11-40 skipped: 30 more), 40 ticks = 1.0 s:
    # tick 41 would pass the cap (counting only the ticks that ran, it was the 11th)
    assert all(r.commands.pulse_width_us == 200.0 for r in sent[:10])
    assert sent[10].commands.pulse_width_us == 0.0 and "continuous_cap" in sent[10].clamps
    assert sent[11].commands.pulse_width_us == 200.0   # a tick of rest restarts the count
