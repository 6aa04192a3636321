"""`dropfoot validate`: our FMUs pass for their roles with no problem at all, broken copies get the
expected message with the expected severity (error: FMI 2.0 or the master; warning: recommended,
or the contract of an inferred role), and every FMU carries the requirements its bundled code
needs."""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path
from typing import Callable
from xml.etree import ElementTree as ET

import pytest

from dropfoot.cli.validate import add_parser
from dropfoot.fmi.build import ALL_FMUS, FMU_RUNTIME_PACKAGES, PLANT_FMUS, REQUIREMENTS_FILE
from dropfoot.system.contracts import CONTRACTS
from dropfoot.system.validate import ERROR, WARNING, validate, validate_fmu

ROOT = Path(__file__).resolve().parents[2]
NAMES = [s.name for s in ALL_FMUS]
PLANT_NAMES = [s.name for s in PLANT_FMUS]
ROLE = {s.name: s.role for s in ALL_FMUS}


# -- broken copies of our FMUs ----------------------------------------------------------------
def _variable(root: ET.Element, name: str) -> ET.Element:
    return next(sv for sv in root.iter("ScalarVariable") if sv.get("name") == name)


def _remove_variable(root: ET.Element, name: str) -> None:
    """Drop a variable and renumber ModelStructure, so that only the missing variable is wrong."""
    variables = root.find("ModelVariables")
    listed = variables.findall("ScalarVariable")
    index = next(i for i, sv in enumerate(listed, start=1) if sv.get("name") == name)
    variables.remove(listed[index - 1])

    def shifted(i: int) -> str:
        return str(i - 1 if i > index else i)

    for group in root.find("ModelStructure"):
        for unknown in group.findall("Unknown"):
            if int(unknown.get("index")) == index:
                group.remove(unknown)
                continue
            unknown.set("index", shifted(int(unknown.get("index"))))
            if unknown.get("dependencies"):
                deps = [int(d) for d in unknown.get("dependencies").split()]
                kinds = unknown.get("dependenciesKind").split()
                kept = [(d, k) for d, k in zip(deps, kinds) if d != index]
                unknown.set("dependencies", " ".join(shifted(d) for d, _ in kept))
                unknown.set("dependenciesKind", " ".join(k for _, k in kept))


def broken_copy(fmu: Path, dest: Path, edit: Callable[[ET.Element], None] = lambda root: None,
                drop: Callable[[str], bool] = lambda member: False) -> Path:
    """Copy ``fmu`` to ``dest`` with ``edit`` applied to its model description and the members
    for which ``drop`` is true left out."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if drop(item.filename):
                continue
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                root = ET.fromstring(data)
                edit(root)
                data = ET.tostring(root, encoding="utf-8", xml_declaration=True)
            dst.writestr(item.filename, data)
    return dest


def _set(name: str, **attributes: str) -> Callable[[ET.Element], None]:
    def edit(root):
        sv = _variable(root, name)
        for key, value in attributes.items():
            sv.set(key, value)
    return edit


def _drop_attribute(path: str, attribute: str) -> Callable[[ET.Element], None]:
    def edit(root):
        element = root if path == "." else root.find(path)
        del element.attrib[attribute]
    return edit


def _remove_element(tag: str) -> Callable[[ET.Element], None]:
    return lambda root: root.remove(root.find(tag))


def _remove_unit(name: str) -> Callable[[ET.Element], None]:
    return lambda root: _variable(root, name).find("Real").attrib.pop("unit")


def _set_unit(name: str, unit: str) -> Callable[[ET.Element], None]:
    return lambda root: _variable(root, name).find("Real").set("unit", unit)


# (case, FMU, edit, dropped members, expected [(check, severity, words every message must contain)])
# The role is the one of the build annotation, so contract problems are warnings (inferred role).
BROKEN = [
    ("missing unit", "muscle", _remove_unit("torque"), None,
     [("unit", WARNING, ["variable 'torque' has no unit", "'N.m' in the muscle contract"])]),
    ("missing output", "muscle", lambda root: _remove_variable(root, "fitness"), None,
     [("contract", WARNING, ["muscle contract: missing output 'fitness' [1]"])]),
    ("input made a parameter", "muscle",
     _set("pulse_width", causality="parameter", variability="tunable"), None,
     [("contract", WARNING, ["variable 'pulse_width' has causality 'parameter'",
                             "the contract needs 'input'"])]),
    ("missing description", "ankle", _drop_attribute("ModelVariables/ScalarVariable",
                                                      "description"), None,
     [("description", WARNING, ["variable 'inertia' has no description"])]),
    ("no default experiment", "gait", _remove_element("DefaultExperiment"), None,
     [("default_experiment", WARNING, ["no DefaultExperiment", "stepSize"])]),
    ("no step size", "controller_hybrid", _drop_attribute("DefaultExperiment", "stepSize"), None,
     [("default_experiment", WARNING, ["DefaultExperiment has no stepSize"])]),
    ("no version", "pam_valve", _drop_attribute(".", "version"), None,
     [("version", WARNING, ["no version attribute"])]),
    ("undefined unit", "pam_valve", _set_unit("force", "newton"), None,
     [("unit_definition", ERROR, ["variable 'force' has unit 'newton'",
                                  "<Unit name=\"newton\">"]),
      ("contract", WARNING, ["variable 'force' has unit 'newton', the contract needs 'N'"])]),
    ("undefined display unit", "pam_valve",
     lambda root: _variable(root, "pressure").find("Real").set("displayUnit", "psi"), None,
     [("unit_definition", ERROR, ["variable 'pressure' has display unit 'psi'",
                                  "<DisplayUnit name=\"psi\"> in <Unit name=\"Pa\">"])]),
    ("no binary for this platform", "controller_fes", lambda root: None,
     lambda member: member.startswith("binaries/") and not member.startswith("binaries/win"),
     [("binary", ERROR, ["no binary for this platform", "DropfootControllerFes"])]),
    ("not co-simulation", "ankle", _remove_element("CoSimulation"), None,
     [("cosimulation", ERROR, ["no CoSimulation element"])]),
]


@pytest.mark.parametrize("name", NAMES)
def test_our_fmus_pass_for_their_role(fmu_dir, name):
    """Every FMU we build has no problem, checked as the role its build annotation names."""
    report = validate(fmu_dir / f"{name}.fmu")
    assert [str(p) for p in report.problems] == []  # no error, and no warning either
    assert report.ok and report.passes(strict=True)
    assert report.role == ROLE[name] and report.role in CONTRACTS
    assert report.role_origin == "from its dropfoot build annotation"


@pytest.mark.parametrize("case, name, edit, drop, expected", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_fmu_gets_exactly_the_expected_problem(fmu_dir, tmp_path, case, name, edit, drop,
                                                      expected):
    """One defect, exactly its message(s), each of the expected severity: naming the file, the
    variable and what is expected."""
    fmu = broken_copy(fmu_dir / f"{name}.fmu", tmp_path / "broken.fmu", edit,
                      drop or (lambda member: False))
    problems = validate_fmu(fmu)
    listed = [str(p) for p in problems]
    assert [(p.check, p.severity) for p in problems] == [e[:2] for e in expected], listed
    for problem, (_, severity, words) in zip(problems, expected):
        text = str(problem)
        assert text.startswith(f"broken.fmu: {severity}: ")
        for word in words:
            assert word in text
    assert validate(fmu).ok == all(severity == WARNING for _, severity, _ in expected)


def test_several_defects_are_all_listed(fmu_dir, tmp_path):
    """The validator does not stop at the first problem."""
    def edit(root):
        _remove_unit("torque")(root)
        _set("theta", description="")(root)
        root.remove(root.find("DefaultExperiment"))

    problems = validate_fmu(broken_copy(fmu_dir / "muscle.fmu", tmp_path / "m.fmu", edit))
    assert sorted(p.check for p in problems) == ["default_experiment", "description", "unit"]


def test_another_fmi_version_is_an_error(fmu_dir, tmp_path):
    """fmiVersion 1.0: fmpy reads the file against the FMI 1.0 schema (and reports its own
    errors); our check says the master runs FMI 2.0."""
    fmu = broken_copy(fmu_dir / "ankle.fmu", tmp_path / "old.fmu",
                      lambda root: root.set("fmiVersion", "1.0"))
    report = validate(fmu)
    assert not report.ok
    assert [p.message for p in report.errors if p.check == "fmi_version"] == [
        "fmiVersion is '1.0': expected '2.0' (the master runs FMI 2.0 co-simulation FMUs)"]


def test_a_description_fmpy_cannot_read_still_gets_every_other_check(fmu_dir, tmp_path):
    """An input turned parameter with its continuous variability kept: fmpy refuses the model
    (and says why, naming the variable); the rules that read the XML still run."""
    def edit(root):
        _set("pulse_width", causality="parameter")(root)
        _remove_unit("torque")(root)

    problems = validate_fmu(broken_copy(fmu_dir / "muscle.fmu", tmp_path / "m.fmu", edit))
    assert [p.check for p in problems] == ["fmpy", "unit", "contract"]
    assert [p.severity for p in problems] == [ERROR, WARNING, WARNING]
    assert 'Variable "pulse_width"' in problems[0].message
    assert "illegal combination" in problems[0].message
    assert "variable 'torque' has no unit" in problems[1].message
    assert problems[2].message.startswith("muscle contract not checked")


def test_controller_checked_as_muscle_fails_the_muscle_contract(fmu_dir):
    """`--as muscle` on a controller: the muscle's outputs are missing and its pulse width is an
    output, not an input; the FMI rules still hold. A role given is a claim: errors."""
    problems = validate_fmu(fmu_dir / "controller_hybrid.fmu", role="muscle")
    assert {(p.check, p.severity) for p in problems} == {("contract", ERROR)}
    text = [p.message for p in problems]
    for output, unit in (("torque", "N.m"), ("activation", "1"), ("fitness", "1")):
        assert f"muscle contract: missing output '{output}' [{unit}]" in text
    assert ("muscle contract: variable 'pulse_width' has causality 'output', the contract needs "
            "'input'") in text


def test_a_broken_archive_is_one_problem(tmp_path):
    """A file that is no zip archive cannot be checked further: one problem says so."""
    fake = tmp_path / "fake.fmu"
    fake.write_text("not a zip")
    assert [str(p) for p in validate_fmu(fake)] == [
        "fake.fmu: error: not an FMU: expected a zip archive"]


def test_a_damaged_archive_is_one_problem(fmu_dir, tmp_path):
    """A zip whose modelDescription.xml is corrupt: one problem, no traceback."""
    import zipfile

    data = bytearray((fmu_dir / "ankle.fmu").read_bytes())
    with zipfile.ZipFile(fmu_dir / "ankle.fmu") as zf:
        info = zf.getinfo("modelDescription.xml")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data[start:start + 64] = bytes(64)  # zero the start of the compressed stream
    damaged = tmp_path / "ankle.fmu"
    damaged.write_bytes(bytes(data))
    problems = [str(p) for p in validate_fmu(damaged)]
    assert len(problems) == 1 and "damaged" in problems[0], problems
    assert problems[0].startswith("ankle.fmu: error: ")


def test_an_archive_without_model_description_is_one_error(fmu_dir, tmp_path):
    fmu = broken_copy(fmu_dir / "ankle.fmu", tmp_path / "ankle.fmu",
                      drop=lambda member: member == "modelDescription.xml")
    assert [str(p) for p in validate_fmu(fmu)] == [
        "ankle.fmu: error: the archive has no modelDescription.xml: expected one at its top"]


# -- role inference ----------------------------------------------------------------------------
def _strip_annotation(root: ET.Element) -> None:
    root.remove(root.find("VendorAnnotations"))


@pytest.mark.parametrize("stem, source, role, origin", [
    ("muscle", "muscle", "muscle", "from its file name"),
    ("controller_mine", "controller_pam", "controller", "from its file name"),
    ("somebodys_plant", "pam_valve", "pam_valve", "its variables match that contract"),
    ("somebodys_controller", "controller_none", "controller", "its variables match that contract"),
])
def test_role_of_a_foreign_fmu_is_inferred(fmu_dir, tmp_path, stem, source, role, origin):
    """Without our build annotation: the file name, else the one contract the variables match."""
    fmu = broken_copy(fmu_dir / f"{source}.fmu", tmp_path / f"{stem}.fmu", _strip_annotation)
    report = validate(fmu)
    assert (report.role, report.role_origin) == (role, origin)
    assert report.problems == []


def test_unknown_role_checks_the_fmi_rules_only(fmu_dir, tmp_path):
    """An FMU that matches no contract is still checked against the FMI rules, and a warning
    says how to check a contract."""
    def edit(root):
        _strip_annotation(root)
        root.remove(root.find("DefaultExperiment"))
        _remove_variable(root, "torque")

    report = validate(broken_copy(fmu_dir / "muscle.fmu", tmp_path / "other.fmu", edit))
    assert report.role is None and "pass --as" in report.role_origin
    assert [p.check for p in report.problems] == ["default_experiment", "role"]
    assert report.ok and not report.errors
    assert "no contract checked" in report.warnings[1].message
    assert "pass --as" in report.warnings[1].message


def test_contract_of_an_inferred_role_warns_of_a_given_role_fails(fmu_dir, tmp_path):
    """The same wrong unit (one that UnitDefinitions defines, so only the contract objects): a
    warning while the role is inferred, an error once `--as` claims it."""
    fmu = broken_copy(fmu_dir / "pam_valve.fmu", tmp_path / "pam_valve.fmu",
                      _set_unit("force", "Pa"))
    inferred, given = validate(fmu), validate(fmu, role="pam_valve")
    message = "pam_valve contract: variable 'force' has unit 'Pa', the contract needs 'N'"
    assert [(p.severity, p.message) for p in inferred.problems] == [(WARNING, message)]
    assert [(p.severity, p.message) for p in given.problems] == [(ERROR, message)]
    assert inferred.ok and not inferred.passes(strict=True) and not given.ok


def test_validate_refuses_a_folder_and_a_missing_file(tmp_path):
    with pytest.raises(IsADirectoryError, match="is a folder, not an FMU file"):
        validate(tmp_path)
    with pytest.raises(FileNotFoundError, match="no such FMU file"):
        validate(tmp_path / "nowhere.fmu")


# -- the command -------------------------------------------------------------------------------
def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="dropfoot")
    add_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["validate", *argv])


def test_command_exit_codes_and_one_line_per_problem(fmu_dir, tmp_path, capsys):
    """0 when no FMU has an error (warnings printed); 1 when one has; one line per problem,
    errors first, then a summary line per FMU."""
    ours = [str(fmu_dir / f"{n}.fmu") for n in NAMES]
    args = _args(*ours)
    assert args.func(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == len(NAMES) and all(": OK: " in line for line in out)

    warned = broken_copy(fmu_dir / "muscle.fmu", tmp_path / "warned.fmu", _remove_unit("torque"))
    args = _args(str(warned), ours[0])
    assert args.func(args) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("warned.fmu: warning: variable 'torque' has no unit")
    assert out[1].startswith("warned.fmu: OK with 1 warning(s): checked the FMI rules and the "
                             "muscle contract")
    assert ": OK: " in out[2]

    def edit(root):
        _remove_unit("torque")(root)
        _set_unit("theta", "radian")(root)

    broken = broken_copy(fmu_dir / "muscle.fmu", tmp_path / "broken.fmu", edit)
    args = _args(str(broken))
    assert args.func(args) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("broken.fmu: error: variable 'theta' has unit 'radian'")
    assert out[1].startswith("broken.fmu: warning: variable 'torque' has no unit")
    assert out[2].startswith("broken.fmu: warning: muscle contract: variable 'theta' has unit")
    assert out[3].startswith("broken.fmu: FAILED, 1 error(s), 2 warning(s): checked the FMI "
                             "rules and the muscle contract")


def test_command_strict_fails_on_warnings(fmu_dir, tmp_path, capsys):
    """`--strict`: a warning fails too (exit 1); our own FMUs still pass."""
    warned = broken_copy(fmu_dir / "muscle.fmu", tmp_path / "warned.fmu", _remove_unit("torque"))
    args = _args(str(warned), "--strict")
    assert args.func(args) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("warned.fmu: FAILED, 0 error(s), 1 warning(s) (--strict): ")
    args = _args(*(str(fmu_dir / f"{n}.fmu") for n in NAMES), "--strict")
    assert args.func(args) == 0


def test_command_as_role(fmu_dir, capsys):
    """`--as muscle` on a controller exits 1 with the contract messages, as errors."""
    args = _args(str(fmu_dir / "controller_fes.fmu"), "--as", "muscle")
    assert args.func(args) == 1
    out = capsys.readouterr().out
    assert "controller_fes.fmu: error: muscle contract: missing output 'torque' [N.m]" in out
    assert "role muscle, given with --as" in out


def test_command_missing_file_is_a_user_error(tmp_path):
    """A path that is no file is the user's mistake (exit code 2 through the CLI)."""
    from dropfoot.errors import UserError

    args = _args(str(tmp_path / "nowhere.fmu"))
    with pytest.raises(UserError, match="no such FMU file: .*nowhere.fmu"):
        args.func(args)


def test_command_folder_is_a_user_error(fmu_dir, tmp_path, capsys):
    """A folder (`validate DIR.fmu`, an extracted FMU) is named as a folder, not as missing;
    nothing is checked (exit code 2 through the CLI)."""
    from dropfoot.errors import UserError

    folder = tmp_path / "ankle.fmu"
    with zipfile.ZipFile(fmu_dir / "ankle.fmu") as zf:
        zf.extractall(folder)
    args = _args(str(fmu_dir / "muscle.fmu"), str(folder))
    with pytest.raises(UserError) as raised:
        args.func(args)
    message = str(raised.value)
    assert message.startswith(f"{folder} is a folder, not an FMU file (an .fmu is a zip archive)")
    assert "zip its contents (modelDescription.xml at the top)" in message
    assert capsys.readouterr().out == ""


def test_registering_the_command_loads_no_fmpy():
    """Every `dropfoot` command builds the whole parser: `validate` must not make them load fmpy."""
    code = ("import argparse, sys; from dropfoot.cli.validate import add_parser; "
            "add_parser(argparse.ArgumentParser().add_subparsers()); "
            "print(sorted({'cosim', 'fmpy'} & set(sys.modules)))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "[]", done.stderr


def test_unknown_role_is_refused():
    """`--as` accepts the roles of dropfoot.system.contracts only."""
    with pytest.raises(SystemExit):
        _args("x.fmu", "--as", "stimulator")


# -- requirements ------------------------------------------------------------------------------
def _requirements(fmu: Path) -> list[str]:
    with zipfile.ZipFile(fmu) as zf:
        text = zf.read(f"resources/{REQUIREMENTS_FILE}").decode()
    return [line.split("#")[0].strip() for line in text.splitlines()
            if line.split("#")[0].strip()]


def _pyproject_dependencies() -> dict[str, str]:
    """``{name: requirement}`` of pyproject.toml, spaces removed (pip ignores them)."""
    tomllib = pytest.importorskip("tomllib")
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return {re.match(r"[A-Za-z0-9._-]+", dep).group(0).lower(): dep.replace(" ", "")
            for dep in project["dependencies"]}


@pytest.mark.parametrize("name", NAMES)
def test_requirements_file_lists_the_runtime_packages_with_pyproject_ranges(fmu_dir, name):
    """resources/requirements.txt: numpy (and only what the FMU needs), as pyproject.toml has it."""
    declared = _pyproject_dependencies()
    lines = [line.replace(" ", "") for line in _requirements(fmu_dir / f"{name}.fmu")]
    assert lines == [declared[p] for p in FMU_RUNTIME_PACKAGES]
    assert any(line.startswith("numpy") for line in lines)


_PROBE = r"""
import importlib, json, sys, zipfile, tempfile, pathlib
fmu, site_packages = sys.argv[1:3]
folder = pathlib.Path(tempfile.mkdtemp())
zipfile.ZipFile(fmu).extractall(folder)
resources = folder / "resources"
sys.path[:0] = [str(resources)]   # as pythonfmu's loader does
sys.path.append(site_packages)    # the packages installed where the FMU runs
before = set(sys.modules)
module = importlib.import_module((resources / "slavemodule.txt").read_text().strip())
from pythonfmu import Fmi2Slave
cls = [c for c in vars(module).values() if isinstance(c, type) and issubclass(c, Fmi2Slave)
       and c.__module__ == module.__name__][0]
slave = cls(instance_name="probe", resources=str(resources))
slave.enter_initialization_mode()
slave.exit_initialization_mode()
for k in range(4):
    assert slave.do_step(k * 0.025, 0.025)
    [v.getter() for v in slave.vars.values()]
bundled = {p.stem for p in resources.iterdir()}
new = {n.split(".")[0] for n in set(sys.modules) - before}
print(json.dumps({"modules": sorted(new - set(sys.stdlib_module_names) - bundled),
                  "integrator": getattr(slave, "integrator", None),
                  "log": [m.msg for m in slave.log_queue]}))
"""


@pytest.mark.parametrize("name", NAMES)
def test_bundled_code_imports_only_the_listed_packages(fmu_dir, name):
    """Run the FMU's own resources/ in a bare interpreter (no site, no editable dropfoot): the
    third-party modules it imports are exactly those of FMU_RUNTIME_PACKAGES, and a plant FMU
    runs its substeps in its generated integrator (ctypes, no casadi)."""
    from importlib.metadata import packages_distributions

    site_packages = sysconfig.get_paths()["purelib"]
    done = subprocess.run([sys.executable, "-S", "-c", _PROBE, str(fmu_dir / f"{name}.fmu"),
                           site_packages], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    probe = json.loads(done.stdout)
    distributions = packages_distributions()
    used = {d.lower() for module in probe["modules"] for d in distributions[module]}
    assert used == set(FMU_RUNTIME_PACKAGES)
    if name in PLANT_NAMES and sys.platform.startswith("linux"):
        assert probe["integrator"] == "generated", probe["log"]


@pytest.mark.parametrize("name", NAMES)
def test_the_bundle_holds_only_the_fmu_layers(fmu_dir, name):
    """An FMU bundles the model, the control laws and the slaves: no simulator, study or CLI."""
    from dropfoot.fmi.build import FMU_PACKAGE_PARTS

    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as zf:
        parts = {n.split("/")[2] for n in zf.namelist()
                 if n.startswith("resources/dropfoot/") and n.count("/") >= 2 and n.split("/")[2]}
    assert parts == set(FMU_PACKAGE_PARTS)


def test_pip_accepts_the_requirements_file(fmu_dir, tmp_path):
    """`pip install -r` reads the file (and this environment already satisfies it: no index)."""
    path = tmp_path / REQUIREMENTS_FILE
    with zipfile.ZipFile(fmu_dir / "muscle.fmu") as zf:
        path.write_bytes(zf.read(f"resources/{REQUIREMENTS_FILE}"))
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--dry-run", "--no-index",
                           "--disable-pip-version-check", "-r", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "numpy" in done.stdout
