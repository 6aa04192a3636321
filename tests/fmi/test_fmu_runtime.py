"""The plant FMUs at run time: many instances, bad parameters, substep accuracy, feedthrough
(rollback, non-finite inputs and parity with the reference: tests/fmi/test_standard_harness.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmu_harness import Driven, scenario

from dropfoot.model.parameters import defaults
from dropfoot.model.subsystems import SUBSYSTEMS
from dropfoot.sim.reference import simulate_subsystem

NAMES = ["muscle", "pam_valve", "ankle"]
HOLD = {"ankle": {"extrapolate_torques": 0.0}}
"""Inputs held over each step, as the reference simulator holds them (the ankle's extrapolation:
tests/fmi/test_ankle_fmu.py)."""


def _io(name):
    sub = SUBSYSTEMS[name]
    return [s.name for s in sub.inputs], [s.name for s in sub.outputs]


def _states(name):
    return ["state." + s.name for s in SUBSYSTEMS[name].states]


def test_all_fmus_two_instances_each_in_one_process(fmu_dir):
    """Two instances of every FMU coexist; each follows its own inputs independently.

    Independent: the second instance gives bit for bit what one instance alone gives with its
    inputs. Following its inputs: it agrees with the reference to 1e-4 of the output's range.
    The FMU's RK4 error at its default substep is an absolute error, ~2e-5 of the range for the
    ankle's angle where the regularised friction flips with the velocity within one substep; it
    does not shrink where the output crosses zero, so a tolerance relative to each value (rtol
    1e-4, floor 1e-6 of the range) failed there: at four samples where the knee-flexed ankle's
    angle passes near 0 (the same FMU alone too), and for the knee-extended ankle at scale 1.0.
    The range is the scale of tests/fmi/test_standard_harness.py's parity check as well.
    """
    alone = {}
    for name in NAMES:
        inputs, outputs = _io(name)
        t, u = scenario(name, 1.5, 0.01)
        fmu = Driven(fmu_dir / f"{name}.fmu", "alone", HOLD.get(name)).initialize()
        alone[name] = fmu.run(u * 0.5, inputs, outputs, 0.01)
        fmu.close()
    runs = {}
    live = []
    for name in NAMES:
        for k, scale in enumerate((1.0, 0.5)):
            live.append((name, scale, Driven(fmu_dir / f"{name}.fmu", f"{name}{k}",
                                             HOLD.get(name)).initialize()))
    for name, scale, fmu in live:
        inputs, outputs = _io(name)
        t, u = scenario(name, 1.5, 0.01)
        runs[(name, scale)] = fmu.run(u * scale, inputs, outputs, 0.01)
    for name in NAMES:
        inputs, _ = _io(name)
        t, u = scenario(name, 1.5, 0.01)
        ref = simulate_subsystem(SUBSYSTEMS[name], t, u * 0.5, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(runs[(name, 0.5)], alone[name])
        first_output = f"{name}.{SUBSYSTEMS[name].outputs[0].name}"
        np.testing.assert_allclose(runs[(name, 0.5)][:, 0], ref[first_output], rtol=0.0,
                                   atol=1e-4 * np.abs(ref[first_output]).max())
        assert not np.allclose(runs[(name, 1.0)][:, 0], runs[(name, 0.5)][:, 0])
    for *_, fmu in live:
        fmu.close()


BAD = [
    ("muscle", "tau_fat", -1.0),
    ("muscle", "tau_rec", 0.0),
    ("muscle", "f_min", math.nan),
    ("pam_valve", "r0", 0.0),
    ("pam_valve", "r0", -0.004),
    ("pam_valve", "alpha0", math.radians(60.0)),
    ("pam_valve", "v0", math.nan),
    ("ankle", "inertia", -0.02),
    ("ankle", "damping", math.inf),
]


@pytest.mark.parametrize("name,param,value", BAD)
def test_bad_parameter_refused_at_initialisation(fmu_dir, name, param, value):
    """A bad parameter makes exitInitializationMode fail; the log names it and its range."""
    fmu = Driven(fmu_dir / f"{name}.fmu", params={param: value})
    with pytest.raises(FMICallException):
        fmu.initialize()
    errors = [msg for status, msg in fmu.messages if status >= 3]  # fmi2Error or fmi2Fatal
    assert any(f"'{param}'" in m and "allowed" in m for m in errors), fmu.messages


@pytest.mark.parametrize("name", NAMES)
def test_good_parameters_initialise_without_error(fmu_dir, name):
    """Defaults pass the same checks (the refusal above is specific)."""
    fmu = Driven(fmu_dir / f"{name}.fmu", params=defaults(SUBSYSTEMS[name].parameters))
    fmu.initialize()
    assert not [m for s, m in fmu.messages if s >= 3]
    fmu.close()


@pytest.mark.parametrize("name", NAMES)
def test_halving_the_substep_changes_outputs_by_less_than_0_1_percent(fmu_dir, name):
    """The default internal substep is converged: halving it moves every output < 0.1 %."""
    inputs, outputs = _io(name)
    h = 0.01  # a coarse communication step, so that several substeps are taken
    t, u = scenario(name, 3.0, h)
    default = SUBSYSTEMS[name].parameters
    max_substep = {p.name: p.default for p in default}["max_substep"]
    coarse = Driven(fmu_dir / f"{name}.fmu").initialize().run(u, inputs, outputs, h)
    fine = Driven(fmu_dir / f"{name}.fmu", params={"max_substep": max_substep / 2}
                  ).initialize().run(u, inputs, outputs, h)
    for j, out in enumerate(outputs):
        scale = np.abs(fine[:, j]).max()
        if scale == 0:
            continue
        change = np.abs(coarse[:, j] - fine[:, j]).max() / scale
        assert change < 1e-3, f"{name}.{out}: {change:.2e}"


def test_outputs_follow_inputs_without_a_step(fmu_dir):
    """Direct feedthrough: PAM strain reflects a new theta as soon as it is set (no stale
    output)."""
    from dropfoot.model.backend import MATH
    from dropfoot.model.equations.pam import strain
    from dropfoot.model.parameters import PAM_VALVE, make_params

    fmu = Driven(fmu_dir / "pam_valve.fmu").initialize()
    p = make_params(PAM_VALVE)
    for theta in (-0.3, 0.0, 0.08):
        fmu.set({"theta": theta})
        assert fmu.get(["strain"])[0] == pytest.approx(strain(theta, p, MATH), rel=1e-14)
    fmu.close()


@pytest.mark.parametrize("name", NAMES)
def test_declared_feedthrough_is_sound(fmu_dir, name):
    """An output not declared to depend on an input does not move when only that input moves."""
    inputs, outputs = _io(name)
    t, u = scenario(name, 0.6, 0.01)
    fmu = Driven(fmu_dir / f"{name}.fmu").initialize()
    fmu.run(u, inputs, outputs, 0.01)  # leave the initial state
    deps = SUBSYSTEMS[name].direct_dependencies()
    for inp in inputs:
        before = dict(zip(outputs, fmu.get(outputs)))
        old = fmu.get([inp])[0]
        fmu.set({inp: old + 0.37})
        after = dict(zip(outputs, fmu.get(outputs)))
        fmu.set({inp: old})
        for out in outputs:
            if inp not in deps[out]:
                assert after[out] == before[out], f"{out} moved with {inp}"
    fmu.close()
