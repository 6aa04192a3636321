"""The pythonfmu controller of docs/validation.md ("Making a pythonfmu controller pass"), built
with pythonfmu as its author would: it passes `dropfoot validate --as controller` with unit
warnings only, and with no problem at all once its `to_xml` declares the units."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from dropfoot.system.validate import WARNING, validate

ROOT = Path(__file__).resolve().parents[2]
SECTION = "## Making a pythonfmu controller pass"


def _examples() -> tuple[str, str]:
    """The section's two Python blocks: the controller module, and the method to add."""
    text = (ROOT / "docs" / "validation.md").read_text()
    section = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    module, method = re.findall(r"```python\n(.*?)```", section, re.S)
    assert module.rstrip().splitlines()[-1].startswith("        ")  # ends inside the class
    return module, method


def _build(folder: Path, source: str) -> Path:
    """``pythonfmu build -f their_controller.py`` in ``folder``; the FMU's path."""
    pytest.importorskip("pythonfmu")
    folder.mkdir()
    script = folder / "their_controller.py"
    script.write_text(source)
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d",
                    str(folder)], check=True, capture_output=True, cwd=folder, timeout=120)
    return folder / "TheirController.fmu"


def test_the_example_passes_with_one_unit_warning_per_variable(tmp_path):
    module, _ = _examples()
    report = validate(_build(tmp_path / "stock", module), role="controller")
    assert report.ok
    assert {(p.check, p.severity) for p in report.problems} == {("unit", WARNING)}
    assert len(report.problems) == module.count('": (')  # one per variable
    assert ("variable 'theta' has no unit: expected a unit attribute ('rad' in the controller "
            "contract) defined in UnitDefinitions") in [p.message for p in report.problems]


def test_with_its_to_xml_the_example_has_no_problem(tmp_path):
    module, method = _examples()
    fmu = _build(tmp_path / "units", module.rstrip() + "\n\n" + method)
    for role in ("controller", None):  # given, and inferred from its variables
        report = validate(fmu, role=role)
        assert [str(p) for p in report.problems] == []
        assert report.role == "controller"


def test_outputs_left_calculated_are_an_fmi_error(tmp_path):
    """Why the example declares its outputs initial="exact": pythonfmu 0.7 writes no
    InitialUnknowns, which FMI 2.0 requires for calculated outputs."""
    module, _ = _examples()
    calculated = module.replace("initial=Fmi2Initial.exact", "")
    assert calculated != module
    report = validate(_build(tmp_path / "calculated", calculated), role="controller")
    errors = [(p.check, p.message) for p in report.errors]
    assert len(errors) == 1 and errors[0][0] == "fmpy"
    assert "ModelStructure/InitialUnknowns does not contain the expected set" in errors[0][1]
    assert not report.ok
