"""The controller FMU in its own process: the same commands as in co-simulation, and every way
a controller can fail (raise, NaN, hang, abort) reported as a fault while the runtime lives
on."""
from __future__ import annotations

import hashlib
import math
import signal

import numpy as np
import pytest
from fmpy import read_model_description
from fmu_harness import build_foreign_controller

from cosim import Master
from cosim.errors import WiringError
from cosim.ssp import Component, System
from dropfoot.runtime.controller_host import (
    INPUTS,
    OUTPUTS,
    ControllerHost,
    ControllerHostError,
)
from dropfoot.runtime.limits import EXAMPLE_LIMITS, PatientLimits, load_limits
from dropfoot.runtime.loop import RuntimeSettings, controller_parameters
from dropfoot.runtime.supervisor import (
    SAFE_COMMANDS,
    Fault,
    Observation,
    State,
    Supervisor,
)

H = 0.025
RELAXED = 10.0
"""A budget no healthy call reaches on a loaded machine: these tests are about semantics."""
LIMITS = load_limits(EXAMPLE_LIMITS)


def _trajectory(n: int) -> np.ndarray:
    """Rows ``theta, theta_dot, cycle_time, pressure`` at the samples: two cycles of a measured
    ankle that drops at toe-off and is lifted in swing, with a wobble the PID acts on."""
    t = np.arange(n) * H
    cycle_time = np.round(np.mod(t, 1.1), 9)
    swing = np.clip((cycle_time - 0.6) / 0.5, 0, 1)
    theta = -0.25 * np.sin(math.pi * swing) + 0.02 * np.sin(9 * t)
    pressure = 3e5 * (1 + np.sin(2 * t))
    return np.column_stack([theta, np.gradient(theta, H), cycle_time, pressure])


def _master_commands(fmu, rows: np.ndarray, multiple: int) -> np.ndarray:
    """The controller's outputs at every sample under cosim.Master (base step H / multiple),
    its inputs the sample's row held until the next sample."""
    base = H / multiple
    system = System("controller_alone", {"controller": Component("controller", str(fmu))}, [])

    def held(column: int):
        return lambda t: float(rows[min(int(round(t / H - 0.5 / multiple + 1e-9)), len(rows) - 1),
                                    column])

    inputs = {f"controller.{name}": held(i) for i, name in enumerate(INPUTS)}
    with Master(system, base, multiples={"controller": multiple}, inputs=inputs,
                record=[f"controller.{n}" for n in OUTPUTS], record_interval=H) as master:
        frame = master.run((len(rows) - 1) * H)
    return frame[[f"controller.{n}" for n in OUTPUTS]].to_numpy()


def _host_commands(host: ControllerHost, rows: np.ndarray, skip: set[int] = frozenset()):
    out = np.full((len(rows), len(OUTPUTS)), np.nan)
    for k, row in enumerate(rows):
        if k in skip:
            continue
        result = host.step(k * H, dict(zip(INPUTS, row)))
        assert result.fault is None, result.fault
        out[k] = [result.outputs[n] for n in OUTPUTS]
    return out


@pytest.mark.parametrize("multiple", [1, 5])
def test_the_host_gives_the_masters_commands(hybrid_fmu, multiple):
    """Our hybrid controller over two cycles (88 samples): the host's commands are cosim.Master's
    bit for bit, with the controller stepped at its sample period or every 5 ms (multiple 5:
    as in the orthosis system), so the FES pulses and the valve duties both act."""
    rows = _trajectory(88)
    expected = _master_commands(hybrid_fmu, rows, multiple)
    with ControllerHost(hybrid_fmu, budget=RELAXED) as host:
        got = _host_commands(host, rows)
    assert np.array_equal(got, expected)
    assert (got[:, 0] > 0).sum() >= 10 and (got[:, 1] > 0).sum() >= 10  # FES and PAM acted


def test_the_fmus_time_counts_from_the_first_call(faulty_fmus):
    """A run's first call comes after the IMUs' calibration (here at 1 s): the FMU's time
    starts there. The raising controller fails at its own t = 0.2 s, on the 9th call, not on
    the first, which would have stepped it over the second before with the first inputs held
    (an MPC took 90-160 ms for those 40 samples in HIL, and the next call passed its budget)."""
    with ControllerHost(faulty_fmus["raising"], {"fault_time": 0.2}, budget=RELAXED) as host:
        faults = [host.step(1.0 + k * H, dict.fromkeys(INPUTS, 0.0)).fault for k in range(10)]
    assert faults[:8] == [None] * 8
    assert "controller bug at t = 0.2 s" in faults[8]


def test_a_missed_tick_holds_the_inputs_over_it(hybrid_fmu):
    """A tick the loop missed (no call at sample 36, in swing, the PID active): the FMU is
    stepped over the gap with the inputs of sample 35, which is what the master does when the
    inputs are held over samples 35 and 36; every later command is the master's. Sample 37's
    pulse width (unsaturated) depends on it through the PID's derivative and integral."""
    rows = _trajectory(60)
    held = rows.copy()
    held[36] = rows[35]
    expected = _master_commands(hybrid_fmu, held, 1)
    with ControllerHost(hybrid_fmu, budget=RELAXED) as host:
        got = _host_commands(host, rows, skip={36})
    assert np.array_equal(got[37:], expected[37:]) and np.array_equal(got[:36], expected[:36])
    unheld = _master_commands(hybrid_fmu, rows, 1)
    assert 0 < unheld[37, 0] < 300 and got[37, 0] != unheld[37, 0]


def test_guid_sha256_and_parameters_reach_the_fmu(hybrid_fmu, faulty_fmus):
    """The GUID is the model description's, the sha256 the file's; a parameter set by name is
    the FMU's (the raising controller fails at its fault_time, 0.2 s, not the default 0.1 s)."""
    host = ControllerHost(hybrid_fmu)
    assert host.guid == read_model_description(str(hybrid_fmu)).guid
    assert host.sha256 == hashlib.sha256(hybrid_fmu.read_bytes()).hexdigest()
    with ControllerHost(faulty_fmus["raising"], {"fault_time": 0.2}, budget=RELAXED) as host:
        faults = [host.step(k * H, dict.fromkeys(INPUTS, 0.0)).fault for k in range(10)]
    assert faults[:8] == [None] * 8
    assert "controller bug at t = 0.2 s" in faults[8]


def test_the_fmus_other_outputs_are_read_as_reports_after_the_commands(faulty_fmus,
                                                                       hybrid_fmu):
    """A Real output beyond the interface (the foreign controller's do_step counter) comes
    back with each call, read before the step as the commands are; our hybrid has none."""
    with ControllerHost(faulty_fmus["raising"], {"fault_time": 10.0}, budget=RELAXED) as host:
        assert host.reports == ("steps",)
        reports = [host.step(k * H, dict.fromkeys(INPUTS, 0.0)).reports for k in range(3)]
    assert reports == [{"steps": 0.0}, {"steps": 1.0}, {"steps": 2.0}]
    with ControllerHost(hybrid_fmu, budget=RELAXED) as host:
        assert host.reports == () and host.step(0.0, dict.fromkeys(INPUTS, 0.0)).reports == {}


@pytest.mark.parametrize(("source", "given", "expected"), [
    ("angle", {}, 1.0), ("footswitch", {}, 0.0), ("angle", {"triggered": 0.0}, 0.0)])
def test_the_runtime_sets_the_gait_mode_of_a_controller_that_declares_it(
        faulty_fmus, hybrid_fmu, source, given, expected):
    """``triggered`` follows the cycle source (the seated trigger: 1) unless it is set; an FMU
    without the parameter gets nothing it does not declare."""
    settings = RuntimeSettings(controller=faulty_fmus["raising"], limits=LIMITS, cycles=1,
                               parameters=given, cycle_source=source)
    assert controller_parameters(settings)["triggered"] == expected
    plain = RuntimeSettings(controller=hybrid_fmu, limits=LIMITS, cycles=1)
    assert "triggered" not in controller_parameters(plain)


def test_bad_parameters_are_refused_before_anything_starts(hybrid_fmu):
    with pytest.raises(ControllerHostError, match="'kq' is unknown"):
        ControllerHost(hybrid_fmu, {"kq": 1.0})
    with pytest.raises(ControllerHostError, match="'theta' is an input, not a parameter"):
        ControllerHost(hybrid_fmu, {"theta": 1.0})
    with pytest.raises(ControllerHostError, match="'kp' = nan: allowed a finite number"):
        ControllerHost(hybrid_fmu, {"kp": math.nan})
    with pytest.raises(ControllerHostError, match="runtime samples every 0.02 s"):
        ControllerHost(hybrid_fmu, sample_period=0.02)


def test_an_fmu_that_is_not_a_controller_is_refused(tmp_path):
    """The controller contract is checked first: a controller without theta_ref."""
    fmu = build_foreign_controller(tmp_path, "runtime_partial",
                                   outputs=("pulse_width", "valve_inflate", "valve_exhaust"))
    with pytest.raises(WiringError, match="missing output 'theta_ref'"):
        ControllerHost(fmu)


def test_a_controller_refusing_its_parameters_does_not_start(hybrid_fmu):
    """t_swing past the cycle: the FMU fails its initialisation; start() says so with the
    FMU's own message naming the parameter."""
    host = ControllerHost(hybrid_fmu, {"t_swing": 2.0})
    with pytest.raises(ControllerHostError, match="did not start.*'t_swing'"):
        host.start()
    host.close()
    assert not host.alive


def test_a_raising_controller_is_a_fault_and_its_process_is_gone(faulty_fmus):
    """Before fault_time the outputs follow the inputs of the same call (direct feedthrough:
    pulse_width = 100 cycle_time); the exception is a fault with the FMU's message, the child is
    killed, and later calls return the fault at once."""
    with ControllerHost(faulty_fmus["raising"], budget=RELAXED) as host:
        first = [host.step(k * H, {**dict.fromkeys(INPUTS, 0.0), "cycle_time": 0.5 + k})
                 for k in range(4)]
        failed = host.step(4 * H, dict.fromkeys(INPUTS, 0.0))
        assert not host.alive and host.exitcode == -signal.SIGKILL
        again = host.step(5 * H, dict.fromkeys(INPUTS, 0.0))
    assert [r.outputs["pulse_width"] for r in first] == [50.0, 150.0, 250.0, 350.0]
    assert failed.outputs is None and "RuntimeError" in failed.fault
    assert "controller bug at t = 0.1 s" in failed.fault
    assert again.outputs is None and again.fault.startswith("controller stopped by an earlier")


def test_a_nan_output_is_a_fault_that_stops_the_supervisor_on_that_tick(faulty_fmus):
    """The NaN reaches the parent as a fault with the raw outputs; fed to the supervisor, that
    very tick's commands are the safe ones."""
    supervisor = Supervisor(PatientLimits(), cycle_period=1.1, t_swing=0.66)
    sensors = dict(theta=0.0, theta_dot=0.0, pressure=0.0, sensor_age=0.0)
    supervisor.tick(Observation(now=0.0, **sensors))
    assert supervisor.arm()
    results = []
    with ControllerHost(faulty_fmus["nan"], budget=RELAXED) as host:
        for k in range(8):
            inputs = {"theta": 0.0, "theta_dot": 0.0, "cycle_time": 0.7, "pressure": 0.0}
            call = host.step(k * H, inputs)
            faults = [Fault("controller", call.fault)] if call.fault else []
            results.append((call, supervisor.tick(Observation(
                now=k * H, cycle_time=0.7, outputs=call.outputs, faults=faults, **sensors))))
        assert host.alive  # a NaN is the supervisor's business, not a dead process
    calls, ticks = zip(*results)
    first_nan = next(k for k, c in enumerate(calls) if c.fault)
    assert first_nan == 4 and math.isnan(calls[4].outputs["pulse_width"])
    assert calls[4].fault == "non-finite output: pulse_width = nan"
    assert ticks[3].state is State.RUN and ticks[3].commands.pulse_width_us == 70.0
    assert all(t.state is State.SAFE_STOP and t.commands == SAFE_COMMANDS for t in ticks[4:])


def test_a_hanging_controller_is_an_overrun_and_is_killed(faulty_fmus):
    """A call that has not answered within the budget is an overrun; the child is killed
    (SIGKILL) rather than left to finish its 30 s sleep."""
    with ControllerHost(faulty_fmus["sleepy"], {"fault_time": 0.0, "sleep": 30.0},
                        budget=0.2) as host:
        result = host.step(0.0, dict.fromkeys(INPUTS, 0.0))
        assert host.exitcode == -signal.SIGKILL
    assert result.outputs is None and result.fault == "overrun: no answer within 200 ms"


def test_an_aborting_controller_is_a_fault_naming_the_signal(faulty_fmus):
    """os.abort() in the FMU ends the child with SIGABRT; the parent reports it and lives on."""
    with ControllerHost(faulty_fmus["aborting"], budget=RELAXED) as host:
        ok = [host.step(k * H, dict.fromkeys(INPUTS, 0.0)).fault for k in range(4)]
        died = host.step(4 * H, dict.fromkeys(INPUTS, 0.0))
    assert ok == [None] * 4
    assert died.outputs is None
    assert died.fault == "controller process died: killed by SIGABRT (exit code -6)"


def test_the_first_call_may_take_its_own_budget_the_next_may_not(faulty_fmus):
    """A setup in the first call (an MPC compiling its functions) fits ``first_call_budget``;
    the same slowness later is an overrun."""
    with ControllerHost(faulty_fmus["sleepy"], {"fault_time": 0.0, "sleep": 0.4},
                        budget=0.2, first_call_budget=5.0) as host:
        first = host.step(0.0, dict.fromkeys(INPUTS, 0.0))
        second = host.step(H, dict.fromkeys(INPUTS, 0.0))
    assert first.fault is None and first.outputs is not None
    assert second.fault == "overrun: no answer within 200 ms"
