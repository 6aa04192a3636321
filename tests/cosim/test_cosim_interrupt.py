"""Ctrl-C during a co-simulation: the KeyboardInterrupt reaches the caller, never a CosimError.

pythonfmu runs the FMUs' Python code in the master's interpreter, so the default SIGINT handler
used to raise KeyboardInterrupt inside an FMU, which failed the FMI call (about half of all
Ctrl-C were reported as a failure of the FMU ``muscle``).
"""
from __future__ import annotations

import math
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from fmpy.fmi1 import FMICallException
from fmu_harness import Driven

from cosim import CosimError, Master
from dropfoot.fmi.slave import SubsystemSlave
from dropfoot.system.plant import plant_system

INPUTS = {"muscle.pulse_width": 200.0, "pam_valve.valve_inflate": 1.0,
          "pam_valve.valve_exhaust": 0.0, "ankle.torque_ext": 0.0}
ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent('''
    import signal
    import sys

    # as in an interactive shell: a background job may have inherited SIG_IGN
    signal.signal(signal.SIGINT, signal.default_int_handler)

    from cosim import Master
    from dropfoot.system.plant import plant_system

    INPUTS = {INPUTS!r}


    def run_until_interrupted(master):
        started = []

        def progress(t):
            if not started:
                started.append(t)
                print("running", flush=True)

        master.run(60.0, progress=progress)
        print("finished", flush=True)  # not interrupted: the test fails on this line


    def main(fmu_dir, runs):
        with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS) as master:
            for _ in range(runs - 1):
                try:
                    run_until_interrupted(master)
                except KeyboardInterrupt:
                    restored = signal.getsignal(signal.SIGINT) is signal.default_int_handler
                    print(f"interrupted, handler restored: {{restored}}", flush=True)
            run_until_interrupted(master)  # the last interrupt goes to the caller


    try:
        main(sys.argv[1], int(sys.argv[2]))
    except KeyboardInterrupt:
        sys.exit(130)
''').format(INPUTS=INPUTS)

# seconds between the first recorded row and SIGINT: at t = 0, during the first steps, later
DELAYS = (0.0, 0.002, 0.007, 0.015, 0.03, 0.05, 0.08, 0.12, 0.17, 0.23)


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler in this process, as in an interactive session."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _expect(proc: subprocess.Popen, line: str) -> None:
    got = proc.stdout.readline()
    if got != line:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"expected {line!r} from the child, got {got!r}; stderr:\n{err}")


def test_ctrl_c_mid_run_raises_keyboard_interrupt_every_time(fmu_dir, tmp_path):
    """SIGINT at ten different moments of a plant run, in one process: every one ends the run
    with KeyboardInterrupt (the last one as exit code 130), the master restores the SIGINT
    handler and can run again; no CosimError."""
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    proc = subprocess.Popen([sys.executable, str(script), str(fmu_dir), str(len(DELAYS))],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    watchdog = threading.Timer(60.0, proc.kill)
    watchdog.start()
    try:
        for i, delay in enumerate(DELAYS):
            _expect(proc, "running\n")
            time.sleep(delay)
            proc.send_signal(signal.SIGINT)
            if i < len(DELAYS) - 1:
                _expect(proc, "interrupted, handler restored: True\n")
        out, err = proc.communicate(timeout=30)
    finally:
        watchdog.cancel()
        if proc.poll() is None:
            proc.kill()
    assert "CosimError" not in err and "failed in fmi2" not in err, err
    assert proc.returncode == 130, (out, err)


class _CallLog:
    def __init__(self) -> None:
        self.calls: dict[str, list[str]] = {}

    def __call__(self, instance: str, message: str) -> None:
        self.calls.setdefault(instance, []).append(message.split("(", 1)[0])


def _sigint_once_at(t0: float, value: float = 200.0):
    """An input function that raises SIGINT in this process when first called at ``t >= t0``
    (so that it arrives at a known step), returning ``value`` from then on."""
    sent: list[float] = []

    def pulse(t: float) -> float:
        if t >= t0 - 1e-9:
            if not sent:
                sent.append(t)
                signal.raise_signal(signal.SIGINT)
            return value
        return 200.0

    return pulse


def test_interrupt_is_raised_between_steps_after_a_normal_cleanup(fmu_dir, default_sigint):
    """A SIGINT noted during a step becomes KeyboardInterrupt raised by the master itself:
    every instance is terminated and freed, the handler is restored, the master runs again."""
    log = _CallLog()
    inputs = dict(INPUTS, **{"muscle.pulse_width": _sigint_once_at(0.05)})
    with Master(plant_system(fmu_dir), 1e-3, inputs=inputs, fmi_call_logger=log) as master:
        with pytest.raises(KeyboardInterrupt):
            master.run(0.1)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert {name: calls[-2:] for name, calls in log.calls.items()} == {
            name: ["fmi2Terminate", "fmi2FreeInstance"] for name in ("muscle", "pam_valve",
                                                                     "ankle")}
        assert log.calls["ankle"].count("fmi2DoStep") == 51  # t = 0 .. 0.05: the step under way
        master.inputs["muscle.pulse_width"] = lambda t: 200.0
        assert len(master.run(0.01)) == 11


def test_a_failure_while_an_interrupt_is_pending_gives_way_to_the_interrupt(fmu_dir,
                                                                            default_sigint):
    """SIGINT noted, then the muscle fails in the same step (a NaN input it discards): the
    caller gets KeyboardInterrupt, with the CosimError as its context."""
    inputs = dict(INPUTS, **{"muscle.pulse_width": _sigint_once_at(0.05, math.nan)})
    with Master(plant_system(fmu_dir), 1e-3, inputs=inputs) as master:
        with pytest.raises(KeyboardInterrupt) as info:
            master.run(0.1)
    assert isinstance(info.value.__context__, CosimError)
    assert info.value.__context__.instance == "muscle"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_outside_the_main_thread_the_sigint_handler_is_left_alone(fmu_dir, default_sigint):
    """Python lets only the main thread set signal handlers: a run in another thread works
    and touches none."""
    result = []
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS) as master:
        worker = threading.Thread(target=lambda: result.append(master.run(0.01)))
        worker.start()
        worker.join()
    assert len(result) == 1 and len(result[0]) == 11
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_keyboard_interrupt_inside_a_step_is_a_discard_not_a_model_failure(fmu_dir,
                                                                             monkeypatch):
    """Under a host that does not hold SIGINT back, KeyboardInterrupt can be raised in the
    FMU's step: the step is discarded with a warning saying so, no error is logged, and the
    instance can still be terminated and freed."""
    fmu = Driven(fmu_dir / "muscle.fmu", "muscle").initialize()

    def interrupted(self, current_time, step_size):
        raise KeyboardInterrupt

    fmu.set({"pulse_width": 200.0})
    fmu.step(1e-3)
    monkeypatch.setattr(SubsystemSlave, "_advance", interrupted)
    with pytest.raises(FMICallException) as info:
        fmu.step(1e-3)
    assert info.value.status == 2  # fmi2Discard
    logged = [(status, text) for status, text in fmu.messages if status > 0]  # not fmi2OK info
    assert [status for status, _ in logged] == [1]  # one warning
    assert "interrupted (KeyboardInterrupt in the host); step not taken" in logged[0][1]
    fmu.close()
