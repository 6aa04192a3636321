"""The master stepped by its caller (:meth:`cosim.Master.session`): the same rows as
:meth:`cosim.Master.run`, bit for bit, with inputs changed between steps."""
from __future__ import annotations

import math
import signal
from collections import defaultdict

import numpy as np
import pandas as pd
import pytest

from cosim import ALGORITHMS, CosimError, Master, WiringError
from cosim.ssp import Component, System
from dropfoot.system.orthosis import controller_multiple, orthosis_system
from dropfoot.system.plant import plant_system

_EDGE = 1e-9


def pulse_width(t: float) -> float:
    return 250.0 if 0.02 - _EDGE <= t < 0.15 - _EDGE else 0.0


def valve_inflate(t: float) -> float:
    return 1.0 if 0.05 - _EDGE <= t < 0.12 - _EDGE else 0.0


def valve_exhaust(t: float) -> float:
    return 1.0 - valve_inflate(t)


INPUTS = {"muscle.pulse_width": pulse_width, "pam_valve.valve_inflate": valve_inflate,
          "pam_valve.valve_exhaust": valve_exhaust, "ankle.torque_ext": 0.0}
CONSTANT = {"muscle.pulse_width": 0.0, "pam_valve.valve_inflate": 0.0,
            "pam_valve.valve_exhaust": 1.0, "ankle.torque_ext": 0.0}


def stepped(session, n_steps: int, every: int = 1, at_step=None) -> pd.DataFrame:
    """The rows :meth:`Master.run` records, collected from ``session`` stepped ``n_steps``;
    ``at_step(session)`` is called at each time before its row is read and its step made."""
    rows, times = [], []
    for k in range(n_steps + 1):
        if at_step is not None:
            at_step(session)
        if k % every == 0:
            rows.append(session.values())
            times.append(session.t)
        if k < n_steps:
            session.step()
    df = pd.DataFrame(rows)
    df.insert(0, "time", times)
    return df


def assert_same(run: pd.DataFrame, session: pd.DataFrame) -> None:
    assert list(run.columns) == list(session.columns)
    assert np.array_equal(run.to_numpy(), session.to_numpy()), \
        np.abs(run.to_numpy() - session.to_numpy()).max()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("multiples", [{}, {"muscle": 5}], ids=["single-rate", "multi-rate"])
def test_a_session_stepped_to_t_end_is_run_bit_for_bit(fmu_dir, algorithm, multiples):
    """The plant with time-varying inputs (FES and inflation pulses), every row equal."""
    with Master(plant_system(fmu_dir), 1e-3, multiples=multiples, algorithm=algorithm,
                inputs=INPUTS, record_interval=2e-3) as master:
        run = master.run(0.2)
        with master.session() as session:
            assert session.t == 0.0 and session.inputs == tuple(INPUTS)
            mine = stepped(session, 200, every=2)
    assert len(run) == 101 and run["muscle.torque"].max() > 0.1
    assert run["pam_valve.pressure"].max() > 1e4  # the inputs did act
    assert_same(run, mine)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_orthosis_with_a_sampled_controller_matches_run(fmu_dir, algorithm):
    """Gait, a 40 Hz hybrid controller with direct feedthrough and the plant: the feedthrough
    pass and the held samples of a session are run's."""
    system = orthosis_system(fmu_dir, fmu_dir / "controller_hybrid.fmu")
    multiple = controller_multiple(0.025, 1e-3)
    with Master(system, 1e-3, multiples={"controller": multiple}, algorithm=algorithm,
                inputs={"ankle.torque_ext": 0.0}) as master:
        run = master.run(0.8)
        with master.session() as session:
            mine = stepped(session, 800)
    assert run["controller.pulse_width"].max() > 0.0  # the controller acted within 0.8 s
    assert_same(run, mine)


def test_inputs_set_between_steps_are_run_with_those_inputs(fmu_dir):
    """Setting u = f(t) before each step equals run with the input f; reading the values
    before each change (so the feedthrough pass is made twice) changes nothing."""
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS) as master:
        run = master.run(0.2)
    with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT) as master:
        with master.session() as session:
            def command(s):
                s.values()  # the pass with the old inputs, made again after the change
                for name in ("muscle.pulse_width", "pam_valve.valve_inflate",
                             "pam_valve.valve_exhaust"):
                    s.set_input(name, INPUTS[name](s.t))

            mine = stepped(session, 200, at_step=command)
    assert_same(run, mine)


def muscle_alone(fmu_dir) -> System:
    """The muscle FMU with every input unconnected, its force-length factor on so that its
    torque depends directly on theta in value too (the default leaves it out, §4.2)."""
    muscle = Component("muscle", str(fmu_dir / "muscle.fmu"), {"fl_weight": 0.5})
    return System("muscle", {"muscle": muscle}, [])


def test_feedthrough_values_follow_an_input_set_now(fmu_dir):
    """The muscle's torque depends directly on theta: after set_input at t the value at t is
    the torque for the new theta, as run with theta(t) records it; the state-only outputs are
    unchanged until the next step."""
    theta = lambda t: 0.0 if t < 0.05 - _EDGE else -0.3  # noqa: E731
    inputs = {"muscle.pulse_width": 300.0, "muscle.theta": theta, "muscle.theta_dot": 0.0}
    with Master(muscle_alone(fmu_dir), 1e-3, inputs=inputs) as master:
        run = master.run(0.05)
        with master.session(inputs={"muscle.theta": 0.0}) as session:
            session.advance_to(0.05)
            before = session.values()
            session.set_input("muscle.theta", -0.3)
            after = session.values()
    assert after["muscle.activation"] == before["muscle.activation"] > 0.0
    assert after["muscle.torque"] != before["muscle.torque"]
    assert after["muscle.torque"] == run["muscle.torque"].iloc[-1]


def test_an_input_takes_effect_at_the_next_step(fmu_dir):
    """Stimulation set at t = 0.03 s: the muscle's activation (a state) is 0 at 0.03 s and
    positive one step later; without the change it stays 0."""
    with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT) as master:
        with master.session() as session:
            session.advance_to(0.03)
            session.set_input("muscle.pulse_width", 300.0)
            at_change = session.value("muscle.activation")
            session.step()
            after = session.value("muscle.activation")
        with master.session() as quiet:
            quiet.advance_to(0.031)
            unstimulated = quiet.value("muscle.activation")
    assert at_change == 0.0 and unstimulated == 0.0
    assert after > 0.0


@pytest.mark.parametrize("name,value,start", [
    ("ankle.torque_ext", 0.4, 0.0),  # no direct feedthrough
    ("muscle.theta", -0.3, 0.0),  # makes the muscle's torque a feedthrough output
])
def test_an_input_the_master_did_not_drive_can_be_added(fmu_dir, name, value, start):
    """An undriven input set at t = 0.04 s: run with that input at its start value before
    and ``value`` after, bit for bit (the batched calls are bound again, the feedthrough
    order recomputed)."""
    system = muscle_alone(fmu_dir) if name.startswith("muscle") else plant_system(fmu_dir)
    base = ({"muscle.pulse_width": 300.0, "muscle.theta_dot": 0.0} if name.startswith("muscle")
            else dict(CONSTANT, **{"muscle.pulse_width": 250.0}))
    base.pop(name, None)
    step_input = lambda t: start if t < 0.04 - _EDGE else value  # noqa: E731
    with Master(system, 1e-3, inputs=dict(base, **{name: step_input})) as master:
        run = master.run(0.1)
    with Master(system, 1e-3, inputs=base) as master:
        with master.session() as session:
            def add(s):
                if abs(s.t - 0.04) < _EDGE:
                    s.set_input(name, value)

            mine = stepped(session, 100, at_step=add)
            assert name in session.inputs
    assert_same(run, mine)


def test_time_steps_and_advance_never_go_back(fmu_dir):
    """advance_to stops at the last grid time <= t and never steps backwards."""
    with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT) as master:
        with master.session() as session:
            assert session.advance_to(0.0055) == 5 and session.steps == 5
            assert session.t == 5 * 1e-3
            assert session.advance_to(0.003) == 0 and session.steps == 5
            assert session.advance_to(0.006) == 1  # a grid time within round-off counts
            assert session.step(3) == 9 * 1e-3
            with pytest.raises(ValueError, match="whole number"):
                session.step(-1)
            with pytest.raises(ValueError, match="finite"):
                session.advance_to(math.inf)


class CallLog:
    def __init__(self):
        self.calls: dict[str, list[str]] = defaultdict(list)

    def __call__(self, instance: str, message: str) -> None:
        self.calls[instance].append(message.split("(", 1)[0])


def test_leaving_the_session_frees_the_instances_and_run_waits_for_it(fmu_dir):
    """Leaving ``with`` terminates and frees every instance; run and a second session are
    refused while a session is open, allowed after."""
    log = CallLog()
    with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT, fmi_call_logger=log) as master:
        with master.session() as session:
            session.step(2)
            with pytest.raises(RuntimeError, match="session of this master is open"):
                master.run(0.01)
            with pytest.raises(RuntimeError, match="session of this master is open"):
                master.session()
            assert all(log.calls[n][-1] != "fmi2FreeInstance" for n in log.calls)
        assert {n: log.calls[n][-2:] for n in log.calls} == {
            n: ["fmi2Terminate", "fmi2FreeInstance"] for n in ("muscle", "pam_valve", "ankle")}
        assert session.closed
        with pytest.raises(RuntimeError, match="closed"):
            session.step()
        assert len(master.run(0.002)) == 3


def test_bad_inputs_and_names_are_refused(fmu_dir):
    """A connected input, an unknown one, a bad value and an unrecorded variable: each a
    clear error, the session still usable."""
    with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT,
                record=["ankle.theta"]) as master:
        with pytest.raises(WiringError, match="muscle.theta"):
            master.session(inputs={"muscle.theta": 0.0})  # driven by the ankle
        with master.session() as session:
            with pytest.raises(WiringError, match="nope"):
                session.set_input("ankle.nope", 1.0)
            with pytest.raises(ValueError, match="number or a callable"):
                session.set_input("muscle.pulse_width", "300")
            with pytest.raises(ValueError, match="not recorded"):
                session.value("muscle.torque")
            session.step()
            assert list(session.values()) == ["ankle.theta"]


def test_a_failing_step_closes_the_session_after_freeing(fmu_dir):
    """A NaN pulse width makes the muscle discard its step: CosimError at that time, every
    instance freed, the session closed."""
    log = CallLog()
    with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT, fmi_call_logger=log) as master:
        with master.session() as session:
            session.step(3)
            session.set_input("muscle.pulse_width", math.nan)
            with pytest.raises(CosimError) as info:
                session.step(5)
            assert session.closed
    assert info.value.instance == "muscle" and info.value.time == pytest.approx(3e-3)
    assert all(log.calls[n][-1] == "fmi2FreeInstance" for n in ("muscle", "pam_valve", "ankle"))


def test_ctrl_c_during_a_session_step_is_raised_between_steps_after_freeing(fmu_dir):
    """SIGINT raised inside the step at t = 0.05 s (by an input function) is held back until
    that macro step is complete: KeyboardInterrupt, every instance terminated and freed, the
    session closed and Python's SIGINT handler restored."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    sent: list[float] = []

    def pulse(t: float) -> float:
        if t >= 0.05 - _EDGE and not sent:
            sent.append(t)
            signal.raise_signal(signal.SIGINT)
        return 200.0

    log = CallLog()
    try:
        with Master(plant_system(fmu_dir), 1e-3, inputs=CONSTANT,
                    fmi_call_logger=log) as master:
            with master.session() as session:
                session.set_input("muscle.pulse_width", pulse)
                with pytest.raises(KeyboardInterrupt):
                    session.step(100)
                assert session.closed
                assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, previous)
    assert log.calls["ankle"].count("fmi2DoStep") == 51  # t = 0 .. 0.05: the step under way
    assert all(log.calls[n][-2:] == ["fmi2Terminate", "fmi2FreeInstance"]
               for n in ("muscle", "pam_valve", "ankle"))
