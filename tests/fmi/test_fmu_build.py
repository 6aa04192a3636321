"""The built FMUs: FMI validity, units, version, and the documented interface contract."""
from __future__ import annotations

import pytest
from fmpy import read_model_description

from dropfoot._version import __version__
from dropfoot.control.laws import CONTROLLER_SPECS
from dropfoot.model.gait_environment import GAIT_SPEC
from dropfoot.model.subsystems import SUBSYSTEMS

SPECS = {**SUBSYSTEMS, "gait": GAIT_SPEC, **{s.name: s for s in CONTROLLER_SPECS.values()}}

NAMES = ["muscle", "pam_valve", "ankle"]
ALL = NAMES + ["gait", "controller_hybrid", "controller_fes", "controller_pam", "controller_none"]

# The interface contract of issue 2 (docs/interface.md): name -> (causality, unit).
CONTRACT = {
    "muscle": {"pulse_width": ("input", "us"), "theta": ("input", "rad"),
               "theta_dot": ("input", "rad/s"), "torque": ("output", "N.m"),
               "activation": ("output", "1"), "fitness": ("output", "1"),
               "f_min": ("parameter", "1"), "lambda_f": ("parameter", "1"),
               "tau_fat": ("parameter", "s"), "tau_rec": ("parameter", "s"),
               "moment_arm": ("parameter", "m")},
    "pam_valve": {"valve_inflate": ("input", "1"), "valve_exhaust": ("input", "1"),
                  "theta": ("input", "rad"), "theta_dot": ("input", "rad/s"),
                  "pressure": ("output", "Pa"), "force": ("output", "N"),
                  "torque": ("output", "N.m"), "strain": ("output", "1"),
                  "r0": ("parameter", "m"), "l0": ("parameter", "m"),
                  "alpha0": ("parameter", "rad"), "k_shape": ("parameter", "1"),
                  "l_s": ("parameter", "m"), "l_f": ("parameter", "m"),
                  "theta0": ("parameter", "rad"), "p_supply": ("parameter", "Pa"),
                  "m1": ("parameter", "kg/(s.Pa0.5)"), "m2": ("parameter", "kg/(s.Pa0.5)"),
                  "m3": ("parameter", "kg/(s.Pa0.5)"), "m4": ("parameter", "kg/(s.Pa0.5)")},
    "ankle": {"torque_fes": ("input", "N.m"), "torque_pam": ("input", "N.m"),
              "torque_ext": ("input", "N.m"), "contact_angle": ("input", "rad"),
              "contact_rate": ("input", "rad/s"), "contact_stiffness": ("input", "N.m/rad"),
              "contact_damping": ("input", "N.m.s/rad"), "theta": ("output", "rad"),
              "theta_dot": ("output", "rad/s"), "torque_contact": ("output", "N.m"),
              "extrapolate_torques": ("parameter", "1")},
    "gait": {"theta": ("input", "rad"),
             "cycle_time": ("output", "s"), "theta_ref": ("output", "rad"),
             "theta_ref_rate": ("output", "rad/s"), "ground_stiffness": ("output", "N.m/rad"),
             "ground_damping": ("output", "N.m.s/rad"), "theta_measured": ("output", "rad"),
             "cycle_index": ("output", "1"), "in_swing": ("output", "1"),
             "cycle_period": ("parameter", "s"), "t_swing": ("parameter", "s")},
}
# The controller interface of issue 3, shared by every controller FMU.
CONTROLLER_CONTRACT = {
    "theta": ("input", "rad"), "theta_dot": ("input", "rad/s"), "cycle_time": ("input", "s"),
    "pressure": ("input", "Pa"), "pulse_width": ("output", "us"),
    "valve_inflate": ("output", "1"), "valve_exhaust": ("output", "1"),
    "theta_ref": ("output", "rad"), "cycle_period": ("parameter", "s"),
    "t_swing": ("parameter", "s"),
}
CONTRACT.update({f"controller_{n}": CONTROLLER_CONTRACT for n in ("hybrid", "fes", "pam", "none")})


@pytest.mark.parametrize("name", ALL)
def test_interface_contract(fmu_dir, name):
    """Names, causality and units are exactly the documented contract."""
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    variables = {v.name: v for v in md.modelVariables}
    for var, (causality, unit) in CONTRACT[name].items():
        assert var in variables, f"{name}.fmu lacks {var}"
        assert variables[var].causality == causality, var
        assert variables[var].unit == unit, var
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    outputs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert inputs == {k for k, (c, _) in CONTRACT[name].items() if c == "input"}
    assert outputs == {k for k, (c, _) in CONTRACT[name].items() if c == "output"}


@pytest.mark.parametrize("name", ALL)
def test_every_variable_has_a_defined_unit_and_description(fmu_dir, name):
    """Every Real variable declares a unit from UnitDefinitions and a description."""
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    defined = {u.name: u for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.unit in defined, v.name
        assert v.description, v.name
        if v.displayUnit:
            assert v.displayUnit in {d.name for d in defined[v.unit].displayUnits}


def test_display_units_for_angles_and_pressure(fmu_dir):
    """Angles display in degrees and pressure in kPa."""
    pam = {v.name: v for v in read_model_description(str(fmu_dir / "pam_valve.fmu")).modelVariables}
    ankle = {v.name: v for v in read_model_description(str(fmu_dir / "ankle.fmu")).modelVariables}
    assert pam["pressure"].displayUnit == "kPa"
    assert pam["p_supply"].displayUnit == "kPa"
    assert pam["theta"].displayUnit == "deg"
    assert ankle["theta"].displayUnit == "deg"
    assert ankle["contact_angle"].displayUnit == "deg"
    assert ankle["contact_stiffness"].displayUnit == "N.m/deg"
    assert ankle["state.previous_step"].displayUnit == "ms"


@pytest.mark.parametrize("name", ALL)
def test_version_and_state_capabilities(fmu_dir, name):
    """The project version is stamped and FMU state can be got, set and serialised."""
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    assert md.version == __version__
    assert md.coSimulation.canGetAndSetFMUstate
    assert md.coSimulation.canSerializeFMUstate
    assert md.defaultExperiment is not None


@pytest.mark.parametrize("name", ALL)
def test_default_experiment_is_one_gait_cycle_at_the_fmus_step(fmu_dir, name):
    """From t = 0 over one gait cycle; controllers at their sample period (40 Hz), the others at
    the master's default macro step."""
    from dropfoot.model.parameters import GAIT
    from dropfoot.sim.cosimulation import SimulationSettings

    experiment = read_model_description(str(fmu_dir / f"{name}.fmu")).defaultExperiment
    own = {p.name: p.default for p in SPECS[name].parameters}
    assert float(experiment.startTime) == 0.0
    assert float(experiment.stopTime) == next(p.default for p in GAIT if p.name == "cycle_period")
    assert float(experiment.stepSize) == own.get("sample_period", SimulationSettings.base_step)
    if name.startswith("controller_"):
        assert float(experiment.stepSize) == 1 / 40


def test_all_fmus_carry_the_same_build_commit(fmu_dir):
    """Built from one commit: every FMU's vendor annotation names the same source commit."""
    import zipfile
    from xml.etree import ElementTree as ET

    commits = set()
    for name in ALL:
        with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
        build = root.find("VendorAnnotations/Tool[@name='dropfoot']/Build")
        assert build is not None and build.get("version") == __version__
        commits.add(build.get("commit"))
    assert len(commits) == 1 and "" not in commits


@pytest.mark.parametrize("name", NAMES)
def test_output_dependencies_declare_direct_feedthrough(fmu_dir, name):
    """ModelStructure lists exactly the inputs each output depends on directly (ankle angle: none,
    so a master can break the actuator-ankle loop at the ankle)."""
    md = read_model_description(str(fmu_dir / f"{name}.fmu"))
    declared = {u.variable.name: sorted(d.name for d in (u.dependencies or []))
                for u in md.outputs}
    expected = {k: sorted(v) for k, v in SUBSYSTEMS[name].direct_dependencies().items()}
    assert declared == expected
    if name == "ankle":  # the angle: none; the contact moment: the contact inputs
        assert declared["theta"] == declared["theta_dot"] == []
        assert declared["torque_contact"] == sorted(["contact_angle", "contact_rate",
                                                     "contact_stiffness", "contact_damping"])
