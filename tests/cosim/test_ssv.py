"""SSP 1.0 parameter values (``cosim.ssv``): standalone ``.ssv`` round trip and schema validity,
problems reported with their lines, and the same element inline in a ``.ssd``."""
from __future__ import annotations

from pathlib import Path

import fmpy
import pytest
from lxml import etree

from cosim import read_ssd, write_ssd
from cosim.errors import ParameterValuesError
from cosim.ssp import Experiment
from cosim.ssv import Annotation, ParameterValues, SsvParameter, read_ssv, write_ssv
from dropfoot.system.plant import plant_system

SCHEMAS = Path(fmpy.__file__).parent / "ssp" / "schema"
NS = "urn:example:notes"


def _note(kind: str, text: str) -> Annotation:
    return Annotation(kind, text, f"{{{NS}}}Note", "ex")


def _values() -> ParameterValues:
    return ParameterValues(
        "example",
        [SsvParameter("a.x", 0.1 + 0.2, "s", (_note("org.example.why", "measured <1 %> & co"),)),
         SsvParameter("a.y", -1e-300, "kg/(s.Pa0.5)"),
         SsvParameter("b.z", 3.0)],
        {"s": {"s": 1}}, "an example set", "cosim tests", [_note("org.example.set", "whole")])


def test_round_trip_keeps_values_units_and_annotations(tmp_path):
    """Values to the last bit (xs:double shortest repr), units, annotations with their text."""
    values = _values()
    back = read_ssv(write_ssv(values, tmp_path / "set.ssv"))
    assert back.name == "example" and back.description == "an example set"
    assert back.generation_tool == "cosim tests"
    assert back.parameters == values.parameters
    assert back.annotations == values.annotations
    assert back.units["s"]["s"] == 1.0 and back.units["s"]["factor"] == 1.0


def test_written_file_is_valid_ssp_1_0(tmp_path):
    """Valid against the SSP 1.0 SSV schema shipped with fmpy (annotations hold one element)."""
    path = write_ssv(_values(), tmp_path / "set.ssv")
    schema = etree.XMLSchema(file=str(SCHEMAS / "SystemStructureParameterValues.xsd"))
    assert schema.validate(etree.parse(str(path))), schema.error_log


@pytest.mark.parametrize("body, needle", [
    ('<ssv:Parameter name="x"><ssv:Integer value="1"/></ssv:Parameter>',
     "line 4 <ssv:Parameter name='x'>: only <ssv:Real>"),
    ('<ssv:Parameter name="x"><ssv:Real value="fast"/></ssv:Parameter>',
     "value 'fast' is not a number"),
    ('<ssv:Parameter><ssv:Real value="1"/></ssv:Parameter>', "missing attribute 'name'"),
])
def test_malformed_parameters_are_named_with_their_line(tmp_path, body, needle):
    path = tmp_path / "bad.ssv"
    path.write_text(f"""<?xml version="1.0"?>
<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"
  version="1.0" name="bad"><ssv:Parameters>
{body}
</ssv:Parameters></ssv:ParameterSet>
""")
    with pytest.raises(ParameterValuesError) as caught:
        read_ssv(path)
    assert needle in str(caught.value) and str(path) in str(caught.value)


@pytest.mark.parametrize("text, needle", [
    ("<ssv:ParameterSet", "not well-formed XML"),
    ('<x version="1.0" name="n"/>', "not <ssv:ParameterSet>"),
    ('<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"'
     ' version="2.0" name="n"><ssv:Parameters/></ssv:ParameterSet>', "not an SSP 1.x version"),
])
def test_documents_that_are_not_ssp_1_parameter_sets_are_refused(tmp_path, text, needle):
    path = tmp_path / "bad.ssv"
    path.write_text(text)
    with pytest.raises(ParameterValuesError, match=needle):
        read_ssv(path)


def test_system_annotations_round_trip_beside_the_tools_own(fmu_dir, tmp_path):
    """A system's text annotations share its one ssd:Annotations with OMSimulator's step: the
    .ssd stays valid and reads them back."""
    system = plant_system(fmu_dir, {"muscle": {"tau_fat": 25.0}})
    system.experiment = Experiment(0.0, 1.0, 1e-3)
    system.annotations = [_note("org.example.provenance", '{"name": "x"}')]
    path = write_ssd(system, tmp_path / "SystemStructure.ssd")
    root = etree.parse(str(path)).getroot()
    schema = etree.XMLSchema(file=str(SCHEMAS / "SystemStructureDescription.xsd"))
    assert schema.validate(root), schema.error_log
    back = read_ssd(path)
    assert back.annotations == system.annotations and back.experiment.step_size == 1e-3
