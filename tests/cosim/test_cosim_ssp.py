"""SSP system descriptions: write/read round trip, schema validity, and wiring checks."""
from __future__ import annotations

import os
from pathlib import Path

import fmpy
import pytest
from lxml import etree

from cosim import (
    Component,
    Connection,
    Master,
    System,
    WiringError,
    check,
    read_ssd,
    write_ssd,
)
from cosim.ssp import NSMAP
from dropfoot.system.plant import plant_system

SCHEMA = Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureDescription.xsd"


@pytest.fixture
def plant(fmu_dir) -> System:
    return plant_system(fmu_dir, {"muscle": {"tau_fat": 25.0, "fitness_start": 0.9},
                                  "pam_valve": {"r0": 4.0e-3}})


def test_round_trip_gives_the_same_system(plant, tmp_path):
    """write_ssd then read_ssd: same components, sources, parameter values and connections."""
    path = write_ssd(plant, tmp_path / "SystemStructure.ssd")
    back = read_ssd(path)
    assert back == plant
    assert list(back.components) == list(plant.components)  # the default Gauss-Seidel order
    assert back.origin == str(path)


def test_written_ssd_is_valid_ssp_1_0_with_connector_units(plant, tmp_path):
    """The file validates against the SSP 1.0 schema shipped with fmpy; connectors carry units."""
    path = write_ssd(plant, tmp_path / "SystemStructure.ssd")
    root = etree.parse(str(path)).getroot()
    schema = etree.XMLSchema(file=str(SCHEMA))
    assert schema.validate(root), schema.error_log
    theta = root.find("ssd:System/ssd:Elements/ssd:Component[@name='muscle']/ssd:Connectors/"
                      "ssd:Connector[@name='theta']", NSMAP)
    assert theta.get("kind") == "input"
    assert theta.find("ssc:Real", NSMAP).get("unit") == "rad"
    tau = root.find(".//ssd:Component[@name='muscle']//ssv:Parameter[@name='tau_fat']/ssv:Real",
                    NSMAP)
    assert tau.get("value") == "25.0" and tau.get("unit") == "s"
    units = {u.get("name") for u in root.findall("ssd:Units/ssc:Unit", NSMAP)}
    assert {"rad", "rad/s", "N.m", "us"} <= units
    back = read_ssd(path)
    assert {c.name: (c.kind, c.unit) for c in back.components["ankle"].connectors}["theta"] == \
        ("output", "rad")


def test_relative_sources_resolve_against_the_ssd_folder(fmu_dir, tmp_path):
    """A relative source in a .ssd is relative to the .ssd's folder, not the working directory."""
    rel = os.path.relpath(fmu_dir / "ankle.fmu", tmp_path)
    system = System("one", {"ankle": Component("ankle", rel, {"damping": 0.5})}, [])
    path = write_ssd(system, tmp_path / "SystemStructure.ssd")
    back = read_ssd(path)
    assert back.components["ankle"].source == rel
    assert back.source_path("ankle").resolve() == (fmu_dir / "ankle.fmu").resolve()
    assert back.components["ankle"].connectors, "connectors were read from the FMU"
    check(back)


def _broken(fmu_dir) -> System:
    system = plant_system(fmu_dir, {"pam_valve": {"r0_typo": 1.0}})
    system.connections += [
        Connection("ghost", "torque", "ankle", "torque_ext"),       # missing component
        Connection("ankle", "omega", "muscle", "pulse_width"),      # no such variable
        Connection("muscle", "torque", "pam_valve", "torque"),      # output -> output
        Connection("muscle", "activation", "pam_valve", "theta"),   # unit 1 -> rad, and theta
    ]                                                               # is then driven twice
    return system


EXPECTED = [
    "start component 'ghost' does not exist",
    "component 'ankle' has no variable 'omega'",
    "end 'pam_valve.torque' is output, not input",
    "unit mismatch, 'muscle.activation' is [1] but 'pam_valve.theta' is [rad]",
    "input 'pam_valve.theta' is driven 2 times",
    "parameter binding 'r0_typo' names no variable",
]


def test_broken_ssd_is_rejected_with_every_problem_listed(fmu_dir, tmp_path):
    """check() reports each problem of a broken .ssd, one line each, naming the file."""
    path = write_ssd(_broken(fmu_dir), tmp_path / "SystemStructure.ssd")
    with pytest.raises(WiringError) as info:
        check(read_ssd(path))
    message = str(info.value)
    lines = message.splitlines()
    assert str(path) in lines[0] and "6 wiring problem(s)" in lines[0], message
    for expected in EXPECTED:
        assert sum(expected in line for line in lines) == 1, f"{expected!r} not in\n{message}"
    assert len(info.value.problems) == len(EXPECTED) == len(lines) - 1


def test_master_refuses_a_broken_system_before_instantiating(fmu_dir):
    """The Master checks first: no FMI call is made and no FMU is extracted."""
    calls = []
    with pytest.raises(WiringError) as info:
        Master(_broken(fmu_dir), 1e-3, fmi_call_logger=lambda name, msg: calls.append(msg),
               inputs={"ankle.theta": 0.0, "nobody.x": 1.0}, record=["ankle.nothing"])
    assert calls == []
    text = str(info.value)
    assert "inputs 'ankle.theta' is output, not input" in text
    assert "inputs 'nobody.x': component 'nobody' does not exist" in text
    assert "record 'ankle.nothing': component 'ankle' has no variable 'nothing'" in text


def test_declared_connector_disagreeing_with_the_fmu_is_reported(plant, tmp_path):
    """A hand-edited .ssd declaring theta in deg (the FMU says rad) fails the check."""
    path = write_ssd(plant, tmp_path / "SystemStructure.ssd")
    text = path.read_text()
    old = '<ssd:Connector name="theta" kind="input">\n            <ssc:Real unit="rad"/>'
    assert text.count(old) == 2, text  # muscle and pam_valve
    path.write_text(text.replace(old, old.replace('"rad"', '"deg"'), 1))
    with pytest.raises(WiringError) as info:
        check(read_ssd(path))
    assert info.value.problems == [
        "component 'muscle': declared connector 'theta' has unit [deg] but the FMU declares "
        "[rad]"]


def test_malformed_ssd_names_the_file_line_and_element(tmp_path):
    """Structural errors are WiringErrors naming the file, the line and the element."""
    path = tmp_path / "bad.ssd"
    path.write_text(
        '<?xml version="1.0"?>\n'
        f'<ssd:SystemStructureDescription xmlns:ssd="{NSMAP["ssd"]}" version="1.0" name="s">\n'
        '  <ssd:System name="s">\n'
        '    <ssd:Elements>\n'
        '      <ssd:Component name="a"/>\n'
        '    </ssd:Elements>\n'
        '    <ssd:Connections>\n'
        '      <ssd:Connection startElement="a" startConnector="y" endConnector="u"/>\n'
        '    </ssd:Connections>\n'
        '  </ssd:System>\n'
        '</ssd:SystemStructureDescription>\n')
    with pytest.raises(WiringError) as info:
        read_ssd(path)
    assert str(path) in str(info.value)
    assert info.value.problems == [
        "line 5 <ssd:Component name='a'>: missing attribute 'source'",
        "line 8 <ssd:Connection>: missing attribute 'endElement' (connections to the system's "
        "own connectors are not supported)"]
    path.write_text("<ssd:SystemStructureDescription")
    with pytest.raises(WiringError, match="not well-formed XML"):
        read_ssd(path)
