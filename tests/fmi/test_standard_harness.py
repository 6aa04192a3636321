"""One standard harness for every FMU we build (``dropfoot.fmi.build.ALL_FMUS``).

Each FMU is driven from its spec (the ``Subsystem``, ``GaitSpec`` or ``ControllerSpec`` that
``FmuSource.subsystem`` names) and gets the same five checks:

1. **build**: its variables are exactly the spec's parameters, inputs, outputs and ``state.*``
   locals (the ODE states and any ``memory``), with the spec's causality, units, display units,
   start values and feedthrough;
2. **validate**: ``dropfoot validate`` finds no problem of any severity, for the role of its
   build annotation;
3. **state rollback**: get the FMU state mid-run, go on, set it back, replay: outputs and states
   identical bit for bit;
4. **non-finite input discarded**: every input set to NaN or +inf makes ``fmi2DoStep`` return
   fmi2Discard with a log line naming the input, the state untouched; after the master's
   rollback the valid step gives exactly what it gives without the bad one;
5. **parity with the reference**: :data:`REFERENCE_CHECKS` maps the FMU's role to the check
   against the code it adapts (plants: the reference simulator; gait: the gait environment's
   functions; controllers: the shared law, sample by sample).

The inputs come from :data:`EXCITATIONS`, chosen by each input's name or else its unit, so a new
FMU spec gets every check by being added to ``ALL_FMUS`` (and, for a new unit or role, one row
here).
"""
from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmu_harness import Driven

from dropfoot.control.pid import PidState
from dropfoot.fmi.build import ALL_FMUS, FmuSource
from dropfoot.model.parameters import make_params

H = 0.005
"""The harness's communication step [s]: 5 steps per controller sample (40 Hz)."""
DISCARD = 2
"""fmi2Discard."""
CYCLE = 1.1
"""Period of the gait-cycle clock fed to ``cycle_time`` inputs [s] (the default gait cycle)."""


# -- the input table: a plausible sequence per signal name or unit ----------------------------
def _sine(t: np.ndarray, k: int, hz: float) -> np.ndarray:
    """A sine of ``hz``, shifted by 0.37 s for the k-th input of the same kind (so two duties
    or three torques of one FMU differ)."""
    return np.sin(2 * math.pi * hz * (t + 0.37 * k))


def _angle(t, k):
    return 0.3 * _sine(t, k, 0.9) - 0.1


def _rate(t, k):  # d/dt of _angle: an angle and its rate stay consistent
    return 0.3 * 2 * math.pi * 0.9 * np.cos(2 * math.pi * 0.9 * (t + 0.37 * k))


@dataclass(frozen=True)
class Excitation:
    """A plausible input sequence ``wave(t, k)`` for the k-th input of one kind of signal."""

    wave: Callable[[np.ndarray, int], np.ndarray]
    what: str


EXCITATIONS: dict[str, Excitation] = {
    # by name (looked up first)
    "cycle_time": Excitation(lambda t, k: np.round(np.mod(t, CYCLE), 9),
                             "gait-cycle clock t mod 1.1 s: stance, swing, wrap-around"),
    # by unit
    "rad": Excitation(_angle, "ankle angle -0.4..0.2 rad at 0.9 Hz (crosses the trigger)"),
    "rad/s": Excitation(_rate, "the rate of that angle"),
    "us": Excitation(lambda t, k: np.clip(150 + 200 * _sine(t, k, 0.8), 0.0, 300.0),
                     "pulse width 0..300 us, saturated at both ends"),
    "1": Excitation(lambda t, k: np.clip(0.5 + 0.8 * _sine(t, k, 0.83), 0.0, 1.0),
                    "duty 0..1: closed, fractional, open"),
    "N.m": Excitation(lambda t, k: 3.0 * _sine(t, k, 0.7) + 1.0, "torque -2..4 N.m"),
    "N.m/rad": Excitation(lambda t, k: np.where(_sine(t, k, 0.45) > 0.0, 150.0, 0.0),
                          "contact stiffness: 150 N.m/rad (stance) or 0 (swing)"),
    "N.m.s/rad": Excitation(lambda t, k: np.where(_sine(t, k, 0.45) > 0.0, 2.0, 0.0),
                            "contact damping: 2 N.m.s/rad (stance) or 0 (swing)"),
    "Pa": Excitation(lambda t, k: 1.5e5 * (1 + _sine(t, k, 0.6)), "gauge pressure 0..300 kPa"),
}


def excitation_key(signal) -> str:
    """The row of :data:`EXCITATIONS` that drives an input: its name's, else its unit's."""
    for key in (signal.name, signal.unit):
        if key in EXCITATIONS:
            return key
    raise KeyError(f"input '{signal.name}' [{signal.unit}]: no excitation for this name or unit;"
                   f" add a row to EXCITATIONS in {Path(__file__).name}")


# -- one case per FMU -----------------------------------------------------------------------------
def _load_spec(source: FmuSource) -> Any:
    module, attribute = source.subsystem.split(":")
    return getattr(importlib.import_module(module), attribute)


@dataclass(frozen=True)
class FmuCase:
    """One FMU of ``ALL_FMUS`` and the spec it was built from."""

    source: FmuSource
    spec: Any

    @property
    def name(self) -> str:
        return self.source.name

    @property
    def inputs(self) -> list[str]:
        return [s.name for s in self.spec.inputs]

    @property
    def outputs(self) -> list[str]:
        return [s.name for s in self.spec.outputs]

    @property
    def ode_states(self) -> list[str]:
        """The ``state.*`` locals of the ODE (what the reference simulator integrates)."""
        return ["state." + s.name for s in self.spec.states]

    @property
    def states(self) -> list[str]:
        """Every ``state.*`` local: the ODE's and the FMU's memory (the ankle's previous
        torques)."""
        return self.ode_states + ["state." + s.name for s in getattr(self.spec, "memory", ())]

    @property
    def probe(self) -> list[str]:
        """What a replay must reproduce: every output and every state."""
        return self.outputs + self.states

    def driven(self, fmu_dir: Path, params: dict | None = None) -> Driven:
        return Driven(fmu_dir / f"{self.name}.fmu", self.name, params).initialize()

    def excitation(self, n: int, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Times ``k h`` and inputs ``(n, n_inputs)`` from :data:`EXCITATIONS`."""
        t = np.arange(n) * h
        keys = [excitation_key(s) for s in self.spec.inputs]
        columns = [EXCITATIONS[key].wave(t, keys[:i].count(key)) for i, key in enumerate(keys)]
        return t, np.column_stack(columns)


CASES = [FmuCase(source, _load_spec(source)) for source in ALL_FMUS]
each_fmu = pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])


def _drive(fmu: Driven, case: FmuCase, inputs: np.ndarray, h: float) -> np.ndarray:
    """Set each row, read (feedthrough), step, read again: two rows of outputs+states per step."""
    rows = []
    for row in inputs:
        fmu.set(dict(zip(case.inputs, row)))
        rows.append(fmu.get(case.probe))
        fmu.step(h)
        rows.append(fmu.get(case.probe))
    return np.array(rows)


def _assert_bitwise(got, expected, what: str) -> None:
    got, expected = np.asarray(got, dtype=float), np.asarray(expected, dtype=float)
    np.testing.assert_array_equal(got, expected, err_msg=what)
    assert got.tobytes() == expected.tobytes(), f"{what}: equal, but not bit for bit"


# -- 1. build -----------------------------------------------------------------------------------
@each_fmu
def test_build_declares_exactly_the_spec(fmu_dir, case):
    """The FMU exists; its variables are the spec's, with its causality, units and starts."""
    path = fmu_dir / f"{case.name}.fmu"
    assert path.is_file(), f"{path} was not built"
    md = read_model_description(str(path))
    found = {v.name: v for v in md.modelVariables}
    assert len(found) == len(md.modelVariables), "duplicate variable names"
    expected = {p.name: ("parameter", p, p.default) for p in case.spec.parameters}
    expected.update({s.name: ("input", s, s.start) for s in case.spec.inputs})
    expected.update({s.name: ("output", s, None) for s in case.spec.outputs})
    expected.update({"state." + s.name: ("local", s, None)
                     for s in case.spec.states + getattr(case.spec, "memory", ())})
    assert sorted(found) == sorted(expected)
    for name, (causality, declared, start) in expected.items():
        v = found[name]
        assert (v.causality, v.unit, v.displayUnit) == (causality, declared.unit,
                                                        declared.display_unit), name
        if start is not None:
            assert float(v.start) == start, name  # exactly: no digit lost in the XML
    deps = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.outputs}
    assert deps == {k: sorted(v) for k, v in case.spec.direct_dependencies().items()}


# -- 2. validate --------------------------------------------------------------------------------
@each_fmu
def test_validate_finds_no_problem_for_its_role(fmu_dir, case):
    """No error and no warning, checked as the role of the build annotation."""
    from dropfoot.system.validate import validate

    report = validate(fmu_dir / f"{case.name}.fmu")
    assert [str(p) for p in report.problems] == []
    assert (report.role, report.role_origin) == (case.source.role,
                                                 "from its dropfoot build annotation")


# -- 3. state rollback --------------------------------------------------------------------------
ROLLBACK_STEPS, SAVE_AT = 300, 101
"""1.5 s of steps; saved at 0.505 s (between two controller samples, before swing)."""


@each_fmu
def test_rollback_replays_outputs_and_states_bit_for_bit(fmu_dir, case):
    """getFMUstate mid-run, go on, setFMUstate, replay the same inputs: identical."""
    _, u = case.excitation(ROLLBACK_STEPS, H)
    fmu = case.driven(fmu_dir)
    _drive(fmu, case, u[:SAVE_AT], H)
    saved, at_save = fmu.save(), fmu.get(case.states)
    first = _drive(fmu, case, u[SAVE_AT:], H)
    fmu.restore(saved)
    _assert_bitwise(fmu.get(case.states), at_save, "states right after setFMUstate")
    _assert_bitwise(_drive(fmu, case, u[SAVE_AT:], H), first, "replay")
    n_out = len(case.outputs)
    assert np.ptp(first[:, :n_out], axis=0).max() > 0, "the inputs must move an output"
    assert np.ptp(first[:, n_out:], axis=0).max() > 0, "the inputs must move a state"
    fmu.close()


# -- 4. non-finite input discarded ----------------------------------------------------------------
WARM_UP = 150
"""0.75 s: inside the FES window, at a controller sample instant (the bad step would take it)."""


def _valid_step(fmu: Driven, case: FmuCase, inputs: dict) -> list[float]:
    fmu.set(inputs)
    fmu.step(H)
    return fmu.get(case.probe)


@each_fmu
def test_non_finite_input_is_discarded_state_untouched(fmu_dir, case):
    """NaN or +inf on any input: fmi2Discard naming it, state unchanged; after the master's
    rollback (setFMUstate, same time) the valid step is exactly the one without the bad step."""
    _, u = case.excitation(WARM_UP + 1, H)
    fmu = case.driven(fmu_dir)
    _drive(fmu, case, u[:WARM_UP], H)
    saved, before = fmu.save(), fmu.get(case.states)
    good = dict(zip(case.inputs, u[WARM_UP]))
    expected = _valid_step(fmu, case, good)
    for name in case.inputs:
        for bad in (math.nan, math.inf):
            what = f"{case.name}.{name} = {bad}"
            fmu.restore(saved)
            fmu.set({**good, name: bad})
            logged = len(fmu.messages)
            with pytest.raises(FMICallException) as info:
                fmu.step(H)
            assert info.value.status == DISCARD, what
            assert any(f"'{name}'" in m and "not finite" in m
                       for _, m in fmu.messages[logged:]), (what, fmu.messages[logged:])
            _assert_bitwise(fmu.get(case.states), before, f"states after the discard of {what}")
            fmu.restore(saved)  # the master rolls back and redoes the step
            _assert_bitwise(_valid_step(fmu, case, good), expected, f"step after {what}")
    fmu.close()


# -- 5. parity with the reference: one check per role ----------------------------------------------
HOLD = {"extrapolate_torques": 0.0}
"""Parameters that make an FMU hold its inputs as the reference simulator does (the ankle's
extrapolation has tests of its own, tests/fmi/test_ankle_fmu.py)."""


def _plant_parity(fmu_dir: Path, case: FmuCase) -> None:
    """Outputs and ODE states against the reference simulator's subsystem, same held inputs
    (and the same declared rates: the ankle's contact angle)."""
    from dropfoot.sim.reference import simulate_subsystem

    n = 500  # 2.5 s
    _, u = case.excitation(n, H)
    own = {p.name for p in case.spec.parameters}
    hold = {k: v for k, v in HOLD.items() if k in own}
    probe = case.outputs + case.ode_states
    got = case.driven(fmu_dir, hold).run(u, case.inputs, probe, H)
    ref = simulate_subsystem(case.spec, np.arange(n + 1) * H, u, hold)
    for j, name in enumerate(probe):
        expected = ref[f"{case.spec.name}.{name}"]
        scale = max(np.abs(expected).max(), 1e-12)
        err = np.abs(got[:, j] - expected).max() / scale
        assert err < 2e-4, f"{case.name}.{name}: relative error {err:.2e}"


def _gait_parity(fmu_dir: Path, case: FmuCase) -> None:
    """Every step equals gait_outputs/gait_advance exactly, periodic and triggered with noise."""
    from dropfoot.model.gait_environment import gait_advance, gait_initial_state, gait_outputs

    _, u = case.excitation(600, H)  # 3 s
    for overrides in ({}, {"triggered": 1.0, "noise_amplitude": 0.03, "noise_seed": 3.0}):
        p = make_params(case.spec.parameters, overrides)
        fmu, x = case.driven(fmu_dir, overrides), gait_initial_state(p)
        for row in u:
            v = dict(zip(case.inputs, row))
            fmu.set(v)
            assert fmu.get(case.outputs) == gait_outputs(x, v["theta"], p)
            x = gait_advance(x, v["theta"], fmu.time, H, p)
            fmu.step(H)
            assert fmu.get(case.states) == x
        assert fmu.get(["cycle_index"])[0] >= 1, f"{overrides}: the run must start a 2nd cycle"
        fmu.close()


PID_STATES = ["state.pid_integral", "state.pid_previous_error", "state.pid_has_previous"]


def _pid_values(pid: PidState) -> list[float]:
    """A PidState as the controller FMU's ``state.pid_*`` locals hold it."""
    previous = pid.previous_error
    return [pid.integral, 0.0 if previous is None else previous, float(previous is not None)]


def _law_run(fmu_dir: Path, case: FmuCase, p, inputs: np.ndarray) -> list[float]:
    """Step the controller at its sample period; at every sample compare the commands and the
    PID state with controller_sample's, exactly. Returns the pulse widths."""
    from dropfoot.control.laws import controller_sample

    fmu, pid, pulses = case.driven(fmu_dir), PidState(), []
    for row in inputs:
        v = dict(zip(case.inputs, row))
        fmu.set(v)
        commands, pid = controller_sample(case.spec.law, p, pid, v["theta"], v["cycle_time"],
                                          p.sample_period)
        assert fmu.get(case.outputs) == [getattr(commands, name) for name in case.outputs]
        fmu.step(p.sample_period)
        assert fmu.get(PID_STATES) == _pid_values(pid)
        pulses.append(commands.pulse_width)
    fmu.close()
    return pulses


def _tracking(case: FmuCase, p, inputs: np.ndarray) -> np.ndarray:
    """The same inputs with the angle a constant offset below the reference: the offset that
    ``kp`` turns into a third of the stimulator's range, so the PID stays unsaturated."""
    from dropfoot.model.gait import reference_angle

    offset = math.radians(p.u_max / (3 * p.kp)) if case.spec.law.uses_fes else 0.03
    tracking = inputs.copy()
    cycle_times = inputs[:, case.inputs.index("cycle_time")]
    tracking[:, case.inputs.index("theta")] = [reference_angle(ct, p.cycle_period) - offset
                                               for ct in cycle_times]
    return tracking


def _controller_parity(fmu_dir: Path, case: FmuCase) -> None:
    """The shared law sample by sample, on the table's inputs (the PID saturates) and on an
    angle tracking the reference (the PID in its linear range)."""
    p = make_params(case.spec.parameters)
    _, table = case.excitation(100, p.sample_period)  # 2.5 s
    _law_run(fmu_dir, case, p, table)
    linear = [0.0 < u < p.u_max for u in _law_run(fmu_dir, case, p, _tracking(case, p, table))]
    assert any(linear) == case.spec.law.uses_fes, "the tracking run must leave the PID linear"


REFERENCE_CHECKS: dict[str, Callable[[Path, FmuCase], None]] = {
    "muscle": _plant_parity,
    "pam_valve": _plant_parity,
    "ankle": _plant_parity,
    "gait": _gait_parity,
    "controller": _controller_parity,
}
"""Role (``FmuSource.role``) -> the check of the FMU against the code it adapts."""


@each_fmu
def test_parity_with_the_reference_of_its_role(fmu_dir, case):
    assert case.source.role in REFERENCE_CHECKS, (
        f"{case.name}: no reference check for role '{case.source.role}' in REFERENCE_CHECKS")
    REFERENCE_CHECKS[case.source.role](fmu_dir, case)
