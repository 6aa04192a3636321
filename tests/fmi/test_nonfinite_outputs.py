"""A NaN output is blamed on the FMU that produced it, not on the FMU it would have reached."""
from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from cosim import CosimError, Master
from cosim.errors import NonFiniteError
from dropfoot.system.orthosis import orthosis_system

NAN_CONTROLLER = textwrap.dedent('''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


    class NanController(Fmi2Slave):
        """A controller from elsewhere: constant commands, a NaN pulse width from t = 0.1 s."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.theta = self.theta_dot = self.cycle_time = self.pressure = 0.0
            self.pulse_width, self.valve_inflate, self.valve_exhaust = 100.0, 0.0, 1.0
            self.theta_ref = 0.0
            self.cycle_period, self.t_swing = 1.1, 0.66
            for name in ("theta", "theta_dot", "cycle_time", "pressure"):
                self.register_variable(Real(name, causality=Fmi2Causality.input))
            for name in ("pulse_width", "valve_inflate", "valve_exhaust", "theta_ref"):
                self.register_variable(Real(name, causality=Fmi2Causality.output))
            for name in ("cycle_period", "t_swing"):
                self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                            variability=Fmi2Variability.tunable))

        def do_step(self, current_time, step_size):
            if current_time >= 0.1 - 1e-9:
                self.pulse_width = float("nan")
            return True
''')


@pytest.fixture(scope="module")
def nan_controller(tmp_path_factory) -> Path:
    from pythonfmu.builder import FmuBuilder

    folder = tmp_path_factory.mktemp("nan_controller")
    script = folder / "nan_controller.py"
    script.write_text(NAN_CONTROLLER)
    return Path(FmuBuilder.build_FMU(script, dest=folder))


def test_a_nan_command_names_the_controller_that_produced_it(fmu_dir, nan_controller):
    """The controller steps at 40 Hz; its NaN from the step at t = 0.1 s is published at
    t = 0.125 s: the run stops there, before the muscle receives it, naming the controller, its
    output and the input it was to drive. Every instance is healthy and terminated."""
    calls: dict[str, list[str]] = {}

    def log(instance: str, message: str) -> None:
        calls.setdefault(instance, []).append(message.split("(", 1)[0])

    system = orthosis_system(fmu_dir, nan_controller)
    with Master(system, 1e-3, multiples={"controller": 25}, fmi_call_logger=log) as master:
        with pytest.raises(CosimError) as info:
            master.run(0.5)
    err = info.value
    assert isinstance(err, NonFiniteError)
    assert (err.instance, err.variable, err.target) == ("controller", "pulse_width",
                                                        "muscle.pulse_width")
    assert np.isnan(err.value) and err.time == pytest.approx(0.125, abs=1e-12)
    assert str(err).splitlines()[0] == ("controller.pulse_width is NaN at t = 0.125 s (output of "
                                        "instance 'controller', input of muscle.pulse_width)")
    assert "FMU log of 'controller'" in str(err)
    assert all(c[-2:] == ["fmi2Terminate", "fmi2FreeInstance"] for c in calls.values()), calls
    assert calls["muscle"].count("fmi2DoStep") == 125  # t = 0 .. 0.124: nothing discarded


def test_the_direct_call_path_stops_at_the_same_value_with_the_same_error(fmu_dir,
                                                                         nan_controller):
    """Without a call logger the master calls the FMU libraries directly (cosim.fmi_calls):
    the same NonFiniteError, message and all, as through fmpy's wrappers."""
    system = orthosis_system(fmu_dir, nan_controller)
    errors = {}
    for calls in ("fmpy", "direct"):
        with Master(system, 1e-3, multiples={"controller": 25}, calls=calls) as master:
            with pytest.raises(NonFiniteError) as info:
                master.run(0.5)
        errors[calls] = info.value
    direct, fmpy = errors["direct"], errors["fmpy"]
    assert (direct.instance, direct.variable, direct.target) == ("controller", "pulse_width",
                                                                 "muscle.pulse_width")
    assert str(direct) == str(fmpy) and direct.time == fmpy.time == pytest.approx(0.125)


def test_an_infinite_value_is_named_with_its_sign():
    err = NonFiniteError("ankle", "theta", float("-inf"), 0.5, "muscle.theta")
    assert str(err).startswith("ankle.theta is -inf at t = 0.5 s (output of instance 'ankle'")
