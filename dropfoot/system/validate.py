"""Check any FMU, ours or another tool's, before it goes into the system: ``dropfoot validate``.

:func:`validate` runs every check and collects every problem (it never stops at the first). Each
:class:`Problem` has a severity, decided by what the problem means:

* ``error``: the FMI 2.0 standard requires it, or the master cannot run the FMU without it. A
  zip archive with a ``modelDescription.xml``; fmpy's own validation (XML schema, variable
  names, model structure, start values, causality/variability combinations), its messages kept
  verbatim; FMI 2.0; a co-simulation interface; a binary for this platform; every unit and
  display unit a variable names defined in ``UnitDefinitions``;
* ``warning``: what the standard leaves optional and this project asks of its own FMUs: a
  ``version``, a ``DefaultExperiment`` with a ``stepSize``, a description on every variable, a
  unit on every Real variable; and a role that can be told;
* the contract of the FMU's role (:data:`dropfoot.system.contracts.CONTRACTS`): its problems are
  errors when the role is given with ``--as``, warnings when the role is only inferred: from our
  build annotation, from the file name (the system loads ``muscle.fmu`` into the muscle slot) or
  from the variables (the one role whose required names are all there). When no role can be
  told, the contract is not checked and a warning says so.

Every :class:`Problem` names the FMU file and, where there is one, the variable, and says what is
expected. See ``docs/validation.md``.
"""
from __future__ import annotations

import re
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING
from xml.etree import ElementTree as ET

if TYPE_CHECKING:
    from dropfoot.system.contracts import Contract

__all__ = ["ERROR", "WARNING", "SEVERITY", "Problem", "Report", "validate", "validate_fmu",
           "infer_role", "path_problem"]

ERROR = "error"
"""The FMU breaks a rule of the FMI 2.0 standard, or the master cannot run it."""
WARNING = "warning"
"""The FMU lacks what the standard recommends or leaves optional and this project asks for."""

# Section numbers are those of the FMI 2.0 standard (2.0.x editions).
SEVERITY: dict[str, str] = {
    "archive": ERROR,             # 2.3: an FMU is a zip file with modelDescription.xml at its top
    "fmpy": ERROR,                # 2.2: the schema; 2.2.7 names, start values, causality/
                                  # variability/initial; 2.2.8 Outputs and InitialUnknowns
    "fmi_version": ERROR,         # 2.2.1: fmiVersion="2.0"; the master runs FMI 2.0 only
    "cosimulation": ERROR,        # 4.3.1: model exchange alone cannot be stepped by the master
    "binary": ERROR,              # 2.3 allows sources only; the master needs this platform's binary
    "unit_definition": ERROR,     # 2.2.3: unit/displayUnit name a UnitDefinitions entry (2.2.2)
    "version": WARNING,           # 2.2.1: version is optional
    "default_experiment": WARNING,  # 2.2.5: DefaultExperiment and its stepSize are optional
    "description": WARNING,       # 2.2.7: description is optional
    "unit": WARNING,              # 2.2.3: unit is optional; many tools omit it
    "role": WARNING,              # ours: no role could be told, so no contract was checked
    "contract": WARNING,          # ours, role inferred; an error when the role is given (--as)
}
"""Severity of each check's problems (``contract``: see :func:`_severity`)."""

_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
# fmpy reports undefined units too, but only when the XML schema holds; ours run always and name
# the expected fix, so fmpy's versions would only repeat them. (If fmpy rewords them, the
# worst case is a repeated line.)
_SUPERSEDED_BY_OURS = re.compile(r'^The (display )?unit "[^"]*" of (the )?variable')
_GIVEN = "given with --as"


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an FMU.

    Attributes
    ----------
    fmu
        File name of the FMU.
    check
        Which check found it: a key of :data:`SEVERITY` (``archive``, ``fmpy``, ``unit``,
        ``contract``, ...).
    message
        What is wrong and what is expected, naming the variable concerned.
    severity
        :data:`ERROR` or :data:`WARNING`.
    """

    fmu: str
    check: str
    message: str
    severity: str = ERROR

    def __str__(self) -> str:
        return f"{self.fmu}: {self.severity}: {self.message}"


@dataclass
class Report:
    """Outcome of :func:`validate`: the role checked, why that role, and every problem."""

    path: Path
    role: str | None
    role_origin: str
    """Why ``role``: ``given with --as``, ``from its dropfoot build annotation``, ...; or why no
    role could be told."""
    problems: list[Problem] = field(default_factory=list)

    @property
    def errors(self) -> list[Problem]:
        """The problems of severity :data:`ERROR`."""
        return [p for p in self.problems if p.severity == ERROR]

    @property
    def warnings(self) -> list[Problem]:
        """The problems of severity :data:`WARNING`."""
        return [p for p in self.problems if p.severity == WARNING]

    @property
    def ok(self) -> bool:
        """No errors (warnings allowed)."""
        return not self.errors

    def passes(self, strict: bool = False) -> bool:
        """No errors; with ``strict``, no warnings either."""
        return not (self.problems if strict else self.errors)


@dataclass
class _Fmu:
    """What the checks read: the archive's member names and the model description's XML.

    The rules below read the XML itself rather than fmpy's model: fmpy refuses to build one from
    a description with some errors (a parameter of continuous variability, ...), and every other
    problem should still be listed.
    """

    path: Path
    names: set[str]
    root: ET.Element

    def variables(self) -> list[tuple[str, ET.Element, ET.Element | None]]:
        """``(name, ScalarVariable, type element)`` of every variable."""
        found = []
        for sv in self.root.findall("ModelVariables/ScalarVariable"):
            typed = next((child for child in sv if child.tag in _TYPES), None)
            found.append((sv.get("name", "?"), sv, typed))
        return found

    def declared_type(self, typed: ET.Element) -> ET.Element | None:
        """The SimpleType's element a variable inherits attributes from, if any."""
        name = typed.get("declaredType")
        for simple in self.root.findall("TypeDefinitions/SimpleType") if name else ():
            if simple.get("name") == name:
                return simple.find(typed.tag)
        return None

    def units(self, typed: ET.Element) -> tuple[str | None, str | None]:
        """``(unit, displayUnit)`` of a variable: its own, else its declared type's."""
        inherited = self.declared_type(typed)

        def attribute(key: str) -> str | None:
            return typed.get(key) or (inherited.get(key) if inherited is not None else None)

        return attribute("unit"), attribute("displayUnit")


# -- the checks: each returns (check, message) pairs ---------------------------------------------
Found = list[tuple[str, str]]


def _interface_rules(fmu: _Fmu) -> Found:
    """FMI 2.0, a co-simulation interface and a binary for this platform: what the master needs."""
    root, found = fmu.root, []
    version = root.get("fmiVersion")
    if version != "2.0":
        found.append(("fmi_version", f"fmiVersion is '{version}': expected '2.0' (the master runs "
                                     f"FMI 2.0 co-simulation FMUs)"))
    cosim = root.find("CoSimulation")
    if cosim is None:
        found.append(("cosimulation", "no CoSimulation element: expected an FMI 2.0 "
                                      "co-simulation interface (model exchange alone cannot be "
                                      "stepped by the master)"))
    elif version == "2.0":
        import fmpy

        binary = (f"binaries/{fmpy.platform}/{cosim.get('modelIdentifier')}"
                  f"{fmpy.sharedLibraryExtension}")
        if binary not in fmu.names:
            found.append(("binary", f"no binary for this platform ({fmpy.platform}): expected "
                                    f"{binary} in the archive"))
    return found


def _recommended_rules(fmu: _Fmu) -> Found:
    """A version and a DefaultExperiment with a stepSize: optional in FMI 2.0, asked for here."""
    root, found = fmu.root, []
    if not (root.get("version") or "").strip():
        found.append(("version", "the model description has no version attribute: expected the "
                                 "model's version (fmiModelDescription/@version)"))
    experiment = root.find("DefaultExperiment")
    if experiment is None:
        found.append(("default_experiment", "no DefaultExperiment: expected one with startTime, "
                                            "stopTime and the stepSize the FMU is meant to run "
                                            "at"))
    elif experiment.get("stepSize") is None:
        found.append(("default_experiment", "DefaultExperiment has no stepSize: expected the "
                                            "communication step the FMU is meant to run at"))
    return found


def _contract_unit(name: str, contract: Contract | None) -> str:
    """`` ('N.m' in the muscle contract)`` when the contract names the variable, else ``""``."""
    expected = contract.expected(name) if contract is not None else None
    if contract is None or expected is None:
        return ""
    return f" ('{expected[1]}' in the {contract.role} contract)"


def _unit_rules(fmu: _Fmu, name: str, typed: ET.Element, contract: Contract | None) -> Found:
    """A unit on a Real variable (recommended), defined in UnitDefinitions (required)."""
    defined = {u.get("name"): {d.get("name") for d in u.findall("DisplayUnit")}
               for u in fmu.root.findall("UnitDefinitions/Unit")}
    unit, display = fmu.units(typed)
    if not unit:
        return [("unit", f"variable '{name}' has no unit: expected a unit attribute"
                         f"{_contract_unit(name, contract)} defined in UnitDefinitions")]
    if unit not in defined:
        return [("unit_definition", f"variable '{name}' has unit '{unit}', which "
                                    f"UnitDefinitions does not define: expected <Unit "
                                    f"name=\"{unit}\"> there")]
    if display and display not in defined[unit]:
        return [("unit_definition", f"variable '{name}' has display unit '{display}', which "
                                    f"unit '{unit}' does not define: expected <DisplayUnit "
                                    f"name=\"{display}\"> in <Unit name=\"{unit}\">")]
    return []


def _variable_rules(fmu: _Fmu, contract: Contract | None) -> Found:
    """A description on every variable; the unit rules on every Real one."""
    found = []
    for name, sv, typed in fmu.variables():
        if not (sv.get("description") or "").strip():
            found.append(("description", f"variable '{name}' has no description: expected a "
                                         f"description attribute saying what it is"))
        if typed is not None and typed.tag == "Real":
            found += _unit_rules(fmu, name, typed, contract)
    return found


def _contract_rules(fmu: _Fmu, contract: Contract) -> Found:
    """The contract as the master sees the FMU (through :func:`cosim.interface.read_interface`)."""
    # imported here, not at the top: the contracts load fmpy, which registering the validate
    # command (every dropfoot start) must not pay for
    from cosim.interface import read_interface
    from dropfoot.system.contracts import contract_problems

    if fmu.root.find("CoSimulation") is None:
        return []  # nothing the master could load; reported above
    try:
        variables = read_interface(fmu.path).variables
    except ValueError:  # fmpy cannot build its model; fmpy's message above says why
        return [("contract", f"{contract.role} contract not checked: fmpy cannot read the model "
                             f"description (see its message above)")]
    return [("contract", f"{contract.role} contract: {msg}")
            for msg in contract_problems(variables, contract)]


def _severity(check: str, role_origin: str) -> str:
    """:data:`SEVERITY` of ``check``; contract problems are errors when the role was given.

    A role given with ``--as`` is the user's claim that the FMU fills that slot, so a broken
    contract is a failure. An inferred role is a guess (a file name, a set of variable names):
    its contract problems are reported, as warnings (see ``docs/validation.md``).
    """
    if check == "contract" and role_origin == _GIVEN:
        return ERROR
    return SEVERITY[check]


# -- role -----------------------------------------------------------------------------------------
def _annotated_role(root: ET.Element) -> str | None:
    build = root.find("VendorAnnotations/Tool[@name='dropfoot']/Build")
    return None if build is None else build.get("role")


def infer_role(path: Path, variable_names: set[str], annotated: str | None = None
               ) -> tuple[str | None, str]:
    """The role to check an FMU as, and why; ``(None, reason)`` when it cannot be told.

    In order: our build annotation; the file name (``muscle.fmu``, ``controller_*.fmu``), since
    the system loads plant FMUs by file name; the one role whose required variables are all
    present.

    Parameters
    ----------
    path
        The FMU file (only its name is read).
    variable_names
        The names of the FMU's variables.
    annotated
        The role of our build annotation, if the FMU has one.
    """
    from dropfoot.system.contracts import CONTRACTS

    if annotated in CONTRACTS:
        return annotated, "from its dropfoot build annotation"
    stem = path.stem
    by_name = stem if stem in CONTRACTS else "controller" if stem.startswith("controller") else None
    if by_name:
        return by_name, "from its file name"
    matching = [r for r, c in CONTRACTS.items() if set(c.required) <= variable_names]
    if len(matching) == 1:
        return matching[0], "its variables match that contract"
    match = "match several contracts" if matching else "match no contract"
    return None, (f"unknown: no dropfoot build annotation, no role's file name, variables that "
                  f"{match}; pass --as {{{','.join(CONTRACTS)}}} to check a contract")


# -- entry points ---------------------------------------------------------------------------------
def path_problem(path: Path) -> str | None:
    """Why ``path`` cannot be checked at all (a usage mistake), ``None`` when it is a file.

    Parameters
    ----------
    path
        What the user gave as the FMU.
    """
    if path.is_dir():
        hint = ("; it holds a modelDescription.xml: zip its contents (modelDescription.xml at the "
                "top) into an .fmu file" if (path / "modelDescription.xml").is_file() else "")
        return f"{path} is a folder, not an FMU file (an .fmu is a zip archive){hint}"
    if not path.is_file():
        return f"no such FMU file: {path}"
    return None


def _open(path: Path) -> tuple[_Fmu | None, list[str]]:
    """Read the archive and its model description, or say why it cannot be read."""
    if not zipfile.is_zipfile(path):
        return None, ["not an FMU: expected a zip archive"]
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            if "modelDescription.xml" not in names:
                return None, ["the archive has no modelDescription.xml: expected one at its top"]
            xml = zf.read("modelDescription.xml")
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError) as exc:
        return None, [f"the archive is damaged: cannot read modelDescription.xml ({exc})"]
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        return None, [f"modelDescription.xml is not well-formed XML: {exc}"]
    return _Fmu(path, names, root), []


def _fmpy_rules(fmu: _Fmu) -> Found:
    """fmpy's validation, less what the unit rules report better.

    fmpy 0.3 stops with a ``KeyError`` on the display unit of a variable whose unit is not
    defined: its message is then the bare unit name in quotes, which ``unit_definition`` reports.
    """
    from fmpy.validation import validate_fmu as fmpy_validate

    defined = {u.get("name") for u in fmu.root.findall("UnitDefinitions/Unit")}
    used = {fmu.units(typed)[0] for _, _, typed in fmu.variables() if typed is not None}
    crashes = {f"'{unit}'" for unit in used - defined - {None}}
    return [("fmpy", f"fmpy: {msg}") for msg in fmpy_validate(str(fmu.path))
            if not _SUPERSEDED_BY_OURS.match(msg) and msg not in crashes]


def _check(fmu: _Fmu, contract: Contract | None, role_origin: str) -> Found:
    """Every check on a readable FMU, in the order they are reported."""
    found = _fmpy_rules(fmu) + _interface_rules(fmu) + _recommended_rules(fmu)
    found += _variable_rules(fmu, contract)
    if contract is not None:
        found += _contract_rules(fmu, contract)
    else:
        found.append(("role", f"no contract checked: role {role_origin}"))
    return found


def validate(path: Path | str, role: str | None = None) -> Report:
    """Check one FMU against the FMI rules and, when its role is known, that role's contract.

    Parameters
    ----------
    path
        The ``.fmu`` file.
    role
        A key of :data:`dropfoot.system.contracts.CONTRACTS`; ``None`` infers it
        (:func:`infer_role`).

    Returns
    -------
    Report
        Every problem, each with its severity; ``.ok`` when none is an error.

    Raises
    ------
    IsADirectoryError
        If ``path`` is a folder.
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``role`` is not a known role.
    """
    from dropfoot.system.contracts import CONTRACTS

    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(path_problem(path))
    if not path.is_file():
        raise FileNotFoundError(path_problem(path))
    if role is not None and role not in CONTRACTS:
        raise ValueError(f"unknown role '{role}': expected one of {', '.join(CONTRACTS)}")
    fmu, unreadable = _open(path)
    if fmu is None:
        origin = _GIVEN if role else "unknown: the FMU cannot be read"
        return Report(path, role, origin,
                      [Problem(path.name, "archive", msg, ERROR) for msg in unreadable])
    origin = _GIVEN
    if role is None:
        role, origin = infer_role(path, {name for name, _, _ in fmu.variables()},
                                  _annotated_role(fmu.root))
    found = _check(fmu, CONTRACTS.get(role) if role else None, origin)
    return Report(path, role, origin, [Problem(path.name, check, msg, _severity(check, origin))
                                       for check, msg in found])


def validate_fmu(path: Path | str, role: str | None = None) -> list[Problem]:
    """Every problem :func:`validate` finds in one FMU, errors and warnings (empty: it passes).

    Parameters
    ----------
    path
        The ``.fmu`` file.
    role
        As for :func:`validate`.
    """
    return validate(path, role).problems
