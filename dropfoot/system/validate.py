"""Check any FMU, ours or another tool's, before it goes into the system: ``dropfoot validate``.

:func:`validate` runs every check and collects every problem (it never stops at the first):

* ``fmpy``: fmpy's own validation (XML schema, variable names, model structure, start values,
  causality/variability combinations), its messages kept verbatim;
* the FMI rules the master relies on: FMI 2.0, a co-simulation interface, a binary for this
  platform, a ``version``, a ``DefaultExperiment`` with a ``stepSize``;
* the project's documentation rules: every variable has a description, every Real variable a
  unit that ``UnitDefinitions`` defines (display units too);
* the contract of the FMU's role (:data:`dropfoot.system.contracts.CONTRACTS`): given with ``--as``, else
  read from our build annotation, from the file name (the system loads ``muscle.fmu`` into the
  muscle slot) or from the variables (the one role whose required names are all there). When no
  role can be told, only the rules above are checked and the report says so.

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

__all__ = ["Problem", "Report", "validate", "validate_fmu", "infer_role"]

_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
# fmpy reports undefined units too, but only when the XML schema holds; ours run always and name
# the expected fix, so fmpy's versions would only repeat them. (If fmpy rewords them, the
# worst case is a repeated line.)
_SUPERSEDED_BY_OURS = re.compile(r'^The (display )?unit "[^"]*" of (the )?variable')


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an FMU.

    Attributes
    ----------
    fmu
        File name of the FMU.
    check
        Which check found it: ``archive``, ``fmpy``, ``fmi_version``, ``cosimulation``,
        ``binary``, ``version``, ``default_experiment``, ``description``, ``unit`` or
        ``contract``.
    message
        What is wrong and what is expected, naming the variable concerned.
    """

    fmu: str
    check: str
    message: str

    def __str__(self) -> str:
        return f"{self.fmu}: {self.message}"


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
    def ok(self) -> bool:
        return not self.problems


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


# -- the checks: each returns (check, message) pairs ---------------------------------------------
Found = list[tuple[str, str]]


def _fmi_rules(fmu: _Fmu) -> Found:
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


def _documentation_rules(fmu: _Fmu, contract: Contract | None) -> Found:
    defined = {u.get("name"): {d.get("name") for d in u.findall("DisplayUnit")}
               for u in fmu.root.findall("UnitDefinitions/Unit")}
    found = []
    for name, sv, typed in fmu.variables():
        if not (sv.get("description") or "").strip():
            found.append(("description", f"variable '{name}' has no description: expected a "
                                         f"description attribute saying what it is"))
        if typed is None or typed.tag != "Real":
            continue
        inherited = fmu.declared_type(typed)
        unit, display = (typed.get(key) or (inherited.get(key) if inherited is not None else None)
                         for key in ("unit", "displayUnit"))
        expected = contract.expected(name) if contract else None
        if not unit:
            hint = f" ('{expected[1]}' in the {contract.role} contract)" if expected else ""
            found.append(("unit", f"variable '{name}' has no unit: expected a unit attribute"
                                  f"{hint} defined in UnitDefinitions"))
        elif unit not in defined:
            found.append(("unit", f"variable '{name}' has unit '{unit}', which UnitDefinitions "
                                  f"does not define: expected <Unit name=\"{unit}\"> there"))
        elif display and display not in defined[unit]:
            found.append(("unit", f"variable '{name}' has display unit '{display}', which unit "
                                  f"'{unit}' does not define: expected <DisplayUnit "
                                  f"name=\"{display}\"> in <Unit name=\"{unit}\">"))
    return found


def _contract_rules(fmu: _Fmu, contract: Contract) -> Found:
    """The contract as the master sees the FMU (through :func:`cosim.interface.read_interface`)."""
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


def validate(path: Path | str, role: str | None = None) -> Report:
    """Check one FMU against the FMI rules and, when its role is known, that role's contract.

    Parameters
    ----------
    path
        The ``.fmu`` file.
    role
        A key of :data:`dropfoot.system.contracts.CONTRACTS`; ``None`` infers it (:func:`infer_role`).

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a file.
    ValueError
        If ``role`` is not a known role.
    """
    from fmpy.validation import validate_fmu as fmpy_validate

    from dropfoot.system.contracts import CONTRACTS

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such FMU file: {path}")
    if role is not None and role not in CONTRACTS:
        raise ValueError(f"unknown role '{role}': expected one of {', '.join(CONTRACTS)}")
    fmu, unreadable = _open(path)
    if fmu is None:
        origin = "given with --as" if role else "unknown: the FMU cannot be read"
        return Report(path, role, origin,
                      [Problem(path.name, "archive", msg) for msg in unreadable])
    origin = "given with --as"
    if role is None:
        role, origin = infer_role(path, {name for name, _, _ in fmu.variables()},
                                  _annotated_role(fmu.root))
    contract = CONTRACTS.get(role) if role else None
    found: Found = [("fmpy", f"fmpy: {msg}") for msg in fmpy_validate(str(path))
                    if not _SUPERSEDED_BY_OURS.match(msg)]
    found += _fmi_rules(fmu) + _documentation_rules(fmu, contract)
    if contract is not None:
        found += _contract_rules(fmu, contract)
    return Report(path, role, origin, [Problem(path.name, check, msg) for check, msg in found])


def validate_fmu(path: Path | str, role: str | None = None) -> list[Problem]:
    """Every problem :func:`validate` finds in one FMU (empty: it passes)."""
    return validate(path, role).problems
