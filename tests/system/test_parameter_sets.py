"""Parameter sets as first-class objects: the built-in sets, the ``.ssv`` file format (round
trip, SSP 1.0 schema, every refusal naming file, parameter and range), and how a scenario
starts from a set (precedence ``--set`` > ``--params`` > defaults, picklable, hashable)."""
from __future__ import annotations

import hashlib
import json
import pickle
from dataclasses import FrozenInstanceError, replace
from pathlib import Path

import fmpy
import pytest
from lxml import etree

import cosim.ssv
from dropfoot.errors import ParameterError, ParameterSetError
from dropfoot.model.parameter_sets import (
    PLANT_AND_GAIT,
    Entry,
    ParameterSet,
    controller_entries,
    physiological,
)
from dropfoot.model.parameters import CONTROLLERS
from dropfoot.system.parameter_files import (
    PLACEHOLDER,
    PROVENANCE,
    load_parameter_set,
    paper_fit_placeholder,
    read_parameter_set,
    write_paper_fit_placeholder,
    write_parameter_set,
)
from dropfoot.system.scenario import Scenario

ROOT = Path(__file__).resolve().parents[2]
SCHEMA = Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureParameterValues.xsd"
NS = {"ssv": cosim.ssv.SSV_NS, "ssc": cosim.ssv.SSC_NS}


def _patient(**changes: float) -> ParameterSet:
    """Physiological with some values changed (``muscle__tau_fat=20.0``), each so stated."""
    entries = []
    for key, value in changes.items():
        component, name = key.split("__")
        base = physiological().entry(component, name)
        entries.append(replace(base, value=value, provenance=f"test patient: {name}"))
    return physiological().with_entries(entries, name="patient", description="a test patient")


def _tuned_hybrid() -> ParameterSet:
    gains = controller_entries("hybrid", {"kp": 20.0, "t_pc": 0.1, "t_pr": 0.5},
                               {"kp": "tuned", "t_pc": "tuned", "t_pr": "tuned"})
    return _patient(muscle__tau_fat=20.0).with_entries(gains, name="tuned", controller="hybrid")


# ------------------------------------------------------------------------------ built-ins
def test_physiological_is_every_table_default_with_its_source():
    params = load_parameter_set("physiological")
    assert params is physiological() and params.controller is None and not params.placeholder
    expected = {(c, p.name): (p.default, p.unit, p.source)
                for c, table in PLANT_AND_GAIT.items() for p in table}
    assert {(e.component, e.name): (e.value, e.unit, e.provenance)
            for e in params.entries} == expected
    assert Scenario("hybrid", cycles=1).overrides() == {}  # nothing differs from the FMUs


def test_a_placeholder_holds_the_physiological_values_and_says_so(tmp_path):
    """What paper-fit.ssv held until the calibration filled it (and what
    write_paper_fit_placeholder writes): the physiological values, each saying that it is not
    calibrated, and the set marked a placeholder."""
    path = write_paper_fit_placeholder(tmp_path / "placeholder.ssv")
    written = read_parameter_set(path)
    phys = {e.qualified: (e.value, e.unit) for e in physiological().entries}
    assert {e.qualified: (e.value, e.unit) for e in written.entries} == phys
    assert all(e.provenance.startswith("not calibrated yet: equals physiological")
               for e in written.entries)
    assert written.entries == paper_fit_placeholder().entries and written.placeholder
    root = etree.parse(str(path)).getroot()
    assert root.find(f"ssv:Annotations/ssc:Annotation[@type='{PLACEHOLDER}']", NS) is not None


def test_shipped_paper_fit_is_the_calibration_and_says_so():
    """The built-in paper-fit is the reviewed output of dropfoot calibrate: it runs, every value
    it changes from physiological says it was fitted, every other value keeps physiological's
    provenance, and its fitted values are those of the calibration's report."""
    shipped = load_parameter_set("paper-fit")
    assert not shipped.placeholder
    phys = {e.qualified: e for e in physiological().entries}
    fitted = {e.qualified: e.value for e in shipped.entries
              if e.provenance.startswith("fitted to paper targets by dropfoot calibrate")}
    assert fitted
    for e in shipped.entries:
        if e.qualified not in fitted:
            assert (e.value, e.provenance) == (phys[e.qualified].value,
                                               phys[e.qualified].provenance), e.qualified
    report = json.loads((ROOT / "docs" / "paper-fit-calibration.json").read_text())
    in_report = {p["name"]: p["fitted"] for p in report["parameters"] if p["name"] in fitted}
    assert in_report and all(fitted[k] == pytest.approx(v, rel=1e-12)
                             for k, v in in_report.items())


def test_a_placeholder_is_refused_for_a_run_with_a_clear_message(tmp_path):
    path = write_paper_fit_placeholder(tmp_path / "placeholder.ssv")
    with pytest.raises(ParameterSetError) as caught:
        load_parameter_set(path)
    assert "not calibrated" in str(caught.value) and "physiological" in str(caught.value)
    with pytest.raises(ParameterSetError, match="not calibrated"):
        Scenario("hybrid", cycles=1, params=read_parameter_set(path))


@pytest.mark.parametrize("spec, needle", [
    ("physiologic", "expected physiological, paper-fit or an .ssv file"),
    ("optimum_fes.csv", "not a parameter set"),
    ("missing.ssv", "no such file"),
])
def test_what_is_not_a_set_is_named(spec, needle, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterSetError) as caught:
        load_parameter_set(spec)
    assert needle in str(caught.value) and spec in str(caught.value)


# ---------------------------------------------------------------------------- the file format
def test_round_trip_keeps_values_units_provenance_and_controller(tmp_path):
    params = _tuned_hybrid()
    path = write_parameter_set(params, tmp_path / "tuned.ssv")
    back = read_parameter_set(path)
    assert back.entries == params.entries
    assert (back.name, back.description, back.controller) == ("tuned", "a test patient",
                                                              "hybrid")
    assert back.path == str(path)
    assert back.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert back.provenance() == {"name": "tuned", "path": str(path), "sha256": back.sha256,
                                 "description": "a test patient", "controller": "hybrid"}


def test_written_file_has_the_ssp_1_0_shape(tmp_path):
    """Valid SSV 1.0; ssv:Parameter name=component.parameter with ssv:Real value and unit;
    every unit with SI exponents declared in ssv:Units; provenance in an ssc:Annotation; the
    controller's timing never written (it is the gait's)."""
    path = write_parameter_set(_tuned_hybrid(), tmp_path / "tuned.ssv")
    root = etree.parse(str(path)).getroot()
    schema = etree.XMLSchema(file=str(SCHEMA))
    assert schema.validate(root), schema.error_log
    assert root.tag == f"{{{cosim.ssv.SSV_NS}}}ParameterSet" and root.get("version") == "1.0"
    tau = root.find("ssv:Parameters/ssv:Parameter[@name='muscle.tau_fat']", NS)
    assert tau.find("ssv:Real", NS).attrib == {"value": "20.0", "unit": "s"}
    note = tau.find(f"ssv:Annotations/ssc:Annotation[@type='{PROVENANCE}']", NS)
    assert "".join(note.itertext()).strip() == "test patient: tau_fat"
    used = {r.get("unit") for r in root.iter(f"{{{cosim.ssv.SSV_NS}}}Real")}
    declared = {u.get("name") for u in root.findall("ssv:Units/ssc:Unit", NS)}
    assert declared == used - {"kg/(s.Pa0.5)"}  # half-integer SI exponents: not expressible
    names = {p.get("name") for p in root.findall("ssv:Parameters/ssv:Parameter", NS)}
    assert "gait.cycle_period" in names and "controller.cycle_period" not in names
    assert "controller.kp" in names


def test_writing_is_atomic(tmp_path, monkeypatch):
    """A failure while writing leaves the previous file as it was and no staging file."""
    path = write_parameter_set(physiological(), tmp_path / "set.ssv")
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(cosim.ssv.etree, "ElementTree", broken)
    with pytest.raises(OSError, match="disk full"):
        write_parameter_set(_patient(muscle__tau_fat=20.0), path)
    assert path.read_bytes() == before and sorted(tmp_path.iterdir()) == [path]


def _edited(tmp_path: Path, old: str, new: str) -> Path:
    """The physiological file with ``old`` (which must be there) replaced by ``new``."""
    text = write_parameter_set(physiological(), tmp_path / "base.ssv").read_text()
    assert old in text
    path = tmp_path / "edited.ssv"
    path.write_text(text.replace(old, new, 1))
    return path


TAU = '<ssv:Parameter name="muscle.tau_fat">\n      <ssv:Real value="30.0" unit="s"/>'


@pytest.mark.parametrize("old, new, needles", [
    (TAU, TAU.replace("muscle.tau_fat", "knee.tau_fat"),
     ["knee.tau_fat", "unknown component 'knee'"]),
    (TAU, TAU.replace("muscle.tau_fat", "muscle.tau_fatigue"),
     ["muscle.tau_fatigue", "unknown parameter 'tau_fatigue'", "tau_fat"]),
    (TAU, TAU.replace('unit="s"', 'unit="ms"'),
     ["muscle.tau_fat", "unit 'ms'", "unit 's'"]),
    (TAU, TAU.replace(' unit="s"', ""), ["muscle.tau_fat", "no unit"]),
    (TAU, TAU.replace('"30.0"', '"-3.0"'),
     ["tau_fat", "-3.0", "out of range", "allowed 0 < tau_fat [s]"]),
    (TAU, TAU.replace("muscle.tau_fat", "tau_fat"), ["tau_fat", "component.parameter"]),
    (TAU, TAU.replace('"30.0"', '"thirty"'), ["value 'thirty' is not a number"]),
    (TAU, TAU + "</ssv:Parameter>", ["not well-formed XML"]),
    ('<ssv:Parameter name="gait.cycle_period">', '<ssv:Parameter name="controller.cycle_period">',
     ["controller.cycle_period", "bound to the gait", "gait.cycle_period"]),
    (TAU, TAU.replace("muscle.tau_fat", "controller.kp").replace('unit="s"', 'unit="us/deg"'),
     ["controller.kp", "controller values need the controller they are for"]),
    ('<ssv:Parameter name="muscle.u_saturation">\n      <ssv:Real value="250.0"',
     '<ssv:Parameter name="muscle.u_saturation">\n      <ssv:Real value="40.0"',
     ["muscle", "u_saturation", "u_threshold"]),
    ('<ssc:Unit name="s">\n      <ssc:BaseUnit s="1"/>',
     '<ssc:Unit name="s">\n      <ssc:BaseUnit m="1"/>', ["unit 's' is declared", "m, s"]),
])
def test_each_bad_file_is_refused_naming_the_file_and_the_parameter(tmp_path, old, new, needles):
    path = _edited(tmp_path, old, new)
    with pytest.raises(ParameterSetError) as caught:
        read_parameter_set(path)
    message = str(caught.value)
    assert message.startswith(f"parameter set '{path}': "), message
    for needle in needles:
        assert needle in message, (needle, message)


def test_a_parameter_given_twice_is_refused(tmp_path):
    path = _edited(tmp_path, TAU, TAU + "</ssv:Parameter>\n    " + TAU)
    with pytest.raises(ParameterSetError, match="muscle.tau_fat is given twice"):
        read_parameter_set(path)


def test_a_set_made_in_python_is_checked_too():
    with pytest.raises(ParameterSetError, match="out of range"):
        ParameterSet("x", (Entry("ankle", "damping", -1.0, "N.m.s/rad"),))
    with pytest.raises(ParameterSetError, match="unknown controller 'mpc'"):
        ParameterSet("x", (), controller="mpc")


# --------------------------------------------------------------------------------- scenarios
@pytest.fixture
def patient_file(tmp_path) -> Path:
    params = _patient(muscle__tau_fat=20.0, gait__cycle_period=1.2, ankle__damping=0.9)
    return write_parameter_set(params, tmp_path / "patient.ssv")


def test_precedence_set_beats_defaults_and_overrides_beat_the_set(patient_file):
    """--set > --params > table defaults, in every view the engines read."""
    on_set = Scenario("fes", cycles=1, params=str(patient_file))
    assert on_set.overrides() == {"muscle": {"tau_fat": 20.0}, "gait": {"cycle_period": 1.2},
                                  "ankle": {"damping": 0.9}}
    both = Scenario("fes", {"muscle": {"tau_fat": 25.0}}, cycles=1, params=patient_file)
    assert both.component("muscle") == {"tau_fat": 25.0}
    assert both.gait.cycle_period == 1.2 and both.duration == pytest.approx(1.2)
    assert both.plant() == {"muscle": {"tau_fat": 25.0}, "ankle": {"damping": 0.9}}
    assert Scenario("fes", cycles=1).gait.cycle_period == 1.1
    assert both.parameter_set.path == str(patient_file)
    assert both.with_parameters(ankle={"damping": 1.5}).plant()["ankle"] == {"damping": 1.5}
    assert both.with_params("physiological").overrides() == {"muscle": {"tau_fat": 25.0}}


def test_overrides_are_checked_together_with_the_set(patient_file):
    """Consistency is judged on the values a run would use: swing onset after the cycle is
    refused against the set's 1.2 s cycle, accepted before it, refused on the defaults' 1.1 s."""
    with pytest.raises(ParameterError, match="t_swing"):
        Scenario("fes", {"gait": {"t_swing": 1.25}}, cycles=1, params=patient_file)
    assert Scenario("fes", {"gait": {"t_swing": 1.15}}, cycles=1,
                    params=patient_file).gait.t_swing == 1.15
    with pytest.raises(ParameterError, match="t_swing"):
        Scenario("fes", {"gait": {"t_swing": 1.15}}, cycles=1)


def test_a_scenario_on_a_file_is_frozen_hashable_and_picklable(patient_file):
    """It carries the set by value: a worker needs no access to the file."""
    scenario = Scenario("hybrid", {"controller": {"kp": 20.0}}, cycles=2, params=patient_file)
    patient_file.unlink()
    back = pickle.loads(pickle.dumps(scenario))
    assert back == scenario and hash(back) == hash(scenario)
    assert back.overrides() == scenario.overrides()
    assert scenario != Scenario("hybrid", {"controller": {"kp": 20.0}}, cycles=2)
    with pytest.raises(FrozenInstanceError):
        scenario.cycles = 3  # type: ignore[misc]


def test_controller_values_apply_to_their_controller_only(tmp_path):
    path = write_parameter_set(_tuned_hybrid(), tmp_path / "tuned.ssv")
    hybrid = Scenario("hybrid", cycles=1, params=path)
    kp_table3 = next(p.default for p in CONTROLLERS["hybrid"] if p.name == "kp")
    assert hybrid.component("controller") == {"kp": 20.0, "t_pc": 0.1, "t_pr": 0.5} != kp_table3
    assert Scenario("hybrid", {"controller": {"kp": 30.0}}, cycles=1,
                    params=path).component("controller")["kp"] == 30.0
    with pytest.raises(ParameterSetError, match="for 'hybrid', not for the scenario's "
                                                "controller 'fes'"):
        Scenario("fes", cycles=1, params=path)
    assert Scenario("fes", cycles=1, params=read_parameter_set(path).without_controller()
                    ).overrides() == {"muscle": {"tau_fat": 20.0}}


def test_the_documented_example_is_a_valid_set(tmp_path):
    """The example of docs/parameters.md is valid SSP 1.0 and reads as it says."""
    page = (Path(__file__).parents[2] / "docs" / "parameters.md").read_text()
    example = page.split("```xml\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "example.ssv"
    path.write_text(example)
    schema = etree.XMLSchema(file=str(SCHEMA))
    assert schema.validate(etree.parse(str(path))), schema.error_log
    params = read_parameter_set(path)
    assert params.controller == "fes" and params.values("controller") == {"kp": 1910.7}
    assert params.entry("muscle", "tau_fat").provenance.startswith("identified from")
    assert Scenario("fes", cycles=1, params=path).gait.cycle_period == 1.2
