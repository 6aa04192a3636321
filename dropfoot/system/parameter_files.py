"""Parameter sets as SSP 1.0 ``.ssv`` files, and the built-in sets by name.

The file format (used by ``--params``, ``--gains``, ``dropfoot optimize``, and by the
calibration and identification that fill ``paper-fit``)::

    <ssv:ParameterSet version="1.0" name="physiological" description="..."
                      generationTool="dropfoot 0.x" xmlns:dropfoot="urn:dropfoot:ssp" ...>
      <ssv:Parameters>
        <ssv:Parameter name="muscle.tau_fat">
          <ssv:Real value="30.0" unit="s"/>
          <ssv:Annotations>
            <ssc:Annotation type="dropfoot.provenance">
              <dropfoot:Provenance>Riener &amp; Fuhr 1998 ...</dropfoot:Provenance>
            </ssc:Annotation>
          </ssv:Annotations>
        </ssv:Parameter>
        ...
      </ssv:Parameters>
      <ssv:Units><ssc:Unit name="s"><ssc:BaseUnit s="1"/></ssc:Unit> ...</ssv:Units>
      <ssv:Annotations>   (optional)
        <ssc:Annotation type="dropfoot.controller">
          <dropfoot:Controller>hybrid</dropfoot:Controller></ssc:Annotation>
        <ssc:Annotation type="dropfoot.placeholder">
          <dropfoot:Placeholder>why not to run it</dropfoot:Placeholder></ssc:Annotation>
      </ssv:Annotations>
    </ssv:ParameterSet>

(SSP 1.0 annotations hold one element, not text: hence the ``dropfoot:`` elements.)

* Names are ``<component>.<name>``, the components and names of the SSP export
  (``gait``, ``controller``, ``muscle``, ``pam_valve``, ``ankle``); each value is an
  ``ssv:Real`` in the parameter's SI unit, exactly as ``dropfoot params`` lists it (no
  conversion: a value in another unit is refused), the units declared in ``ssv:Units``.
* Each parameter's provenance is the text of its ``dropfoot.provenance`` annotation
  (``not stated`` when there is none).
* The gait timing is given once, ``gait.cycle_period`` and ``gait.t_swing``; the controller
  inherits it (``controller.cycle_period``/``t_swing`` are refused).
* ``controller.*`` values are optional and need the set's ``dropfoot.controller``
  annotation: one file then carries a tuned controller (``dropfoot optimize`` writes one).

Reading checks everything a run would (:class:`~dropfoot.model.parameter_sets.ParameterSet`
and :func:`~dropfoot.system.parameter_checks.validate_parameters`) and raises one
:class:`~dropfoot.errors.ParameterSetError` naming the file and listing every problem; writing
is atomic (:func:`cosim.ssv.write_ssv`).
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping, Union

from cosim.errors import ParameterValuesError
from cosim.ssv import (
    BASE_UNIT_FIELDS,
    Annotation,
    ParameterValues,
    SsvParameter,
    read_ssv,
    write_ssv,
)
from dropfoot._version import __version__
from dropfoot.errors import ParameterError, ParameterSetError
from dropfoot.model.parameter_sets import (
    NOT_STATED,
    Entry,
    ParameterSet,
    physiological,
    require_usable,
)
from dropfoot.model.units import UNITS
from dropfoot.system.parameter_checks import validate_parameters

__all__ = ["DROPFOOT_NS", "PROVENANCE", "CONTROLLER", "PLACEHOLDER", "PARAMETER_SET",
           "BUILTIN_SETS", "PAPER_FIT_FILE", "ParamsSpec", "annotation", "read_parameter_set",
           "write_parameter_set", "load_parameter_set", "describe_choices",
           "system_annotation", "NOT_CALIBRATED", "paper_fit_placeholder",
           "write_paper_fit_placeholder"]

DROPFOOT_NS = "urn:dropfoot:ssp"
"""The namespace of the one element each of our annotations holds (SSP 1.0 annotations hold
an element, not text)."""
PROVENANCE = "dropfoot.provenance"
"""Annotation type of a parameter's provenance (``<dropfoot:Provenance>`` text)."""
CONTROLLER = "dropfoot.controller"
"""Annotation type of the set's controller, the one its ``controller.*`` values are for
(``<dropfoot:Controller>`` text)."""
PLACEHOLDER = "dropfoot.placeholder"
"""Annotation type marking a placeholder set (``<dropfoot:Placeholder>``: why it must not be
run)."""
PARAMETER_SET = "dropfoot.parameter-set"
"""Annotation type of a system's parameter set (``<dropfoot:ParameterSet>``: its provenance
as JSON), in the ``.ssd`` of a run and of an SSP export."""


def annotation(kind: str, text: str) -> Annotation:
    """One of our annotations: ``kind`` (e.g. :data:`PROVENANCE`) holding ``text``."""
    local = "".join(part.capitalize() for part in kind.split(".")[-1].split("-"))
    return Annotation(kind, text, f"{{{DROPFOOT_NS}}}{local}", "dropfoot")

PAPER_FIT_FILE = Path(__file__).resolve().parents[1] / "model" / "data" / "paper-fit.ssv"
"""The built-in set ``paper-fit``: the fit to the paper, filled by the calibration."""

ParamsSpec = Union[ParameterSet, str, Path]
"""What selects a set: a :class:`ParameterSet`, a built-in name, or an ``.ssv`` path."""


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# -- writing ----------------------------------------------------------------------------------
def _units(params: ParameterSet) -> dict[str, dict[str, float]]:
    """The unit definitions of the set's units that have SI base-unit exponents."""
    found: dict[str, dict[str, float]] = {}
    for unit in sorted({e.unit for e in params.entries}):
        definition = UNITS.get(unit)
        if definition is not None and definition.exponents is not None:
            found[unit] = {**definition.exponents, "factor": definition.factor}
    return found


def _values(params: ParameterSet) -> ParameterValues:
    notes = []
    if params.controller:
        notes.append(annotation(CONTROLLER, params.controller))
    if params.placeholder:
        notes.append(annotation(PLACEHOLDER, params.placeholder))
    return ParameterValues(
        params.name,
        [SsvParameter(e.qualified, e.value, e.unit, (annotation(PROVENANCE, e.provenance),))
         for e in params.entries],
        _units(params), params.description or None, f"dropfoot {__version__}", notes)


def write_parameter_set(params: ParameterSet, path: Path | str) -> Path:
    """Write ``params`` as an SSP 1.0 ``.ssv`` file (the format of the module doc),
    atomically: a failure leaves ``path`` as it was. Returns ``path``."""
    return write_ssv(_values(params), path)


# -- reading ----------------------------------------------------------------------------------
def system_annotation(provenance: Mapping[str, object]) -> Annotation:
    """The annotation a system's ``.ssd`` carries of the parameter set it was wired from:
    its :meth:`~dropfoot.model.parameter_sets.ParameterSet.provenance` as JSON."""
    return annotation(PARAMETER_SET, json.dumps(dict(provenance), sort_keys=True))


def _note(values: ParameterValues, kind: str) -> str | None:
    return next((n.text for n in values.annotations if n.type == kind), None)


def _entry(p: SsvParameter, problems: list[str]) -> Entry | None:
    component, dot, name = p.name.partition(".")
    if not dot or not component or not name:
        problems.append(f"line {p.line}: parameter name '{p.name}' is not "
                        f"component.parameter (e.g. muscle.tau_fat)")
        return None
    if p.unit is None:
        problems.append(f"{p.name}: no unit given (ssv:Real needs the parameter's unit, as "
                        f"'dropfoot params' lists it)")
        return None
    provenance = next((n.text for n in p.annotations if n.type == PROVENANCE), NOT_STATED)
    return Entry(component, name, p.value, p.unit, provenance)


def _unit_problems(values: ParameterValues) -> list[str]:
    """Units the file declares with other SI exponents, factor or offset than ours."""
    problems = []
    for unit, declared in values.units.items():
        ours = UNITS.get(unit)
        if ours is None or ours.exponents is None:
            continue  # not a unit of ours: the parameters' own unit check names it
        expected = {k: float(ours.exponents.get(k, 0)) for k in BASE_UNIT_FIELDS}
        expected.update(factor=ours.factor, offset=0.0)
        wrong = [k for k, v in expected.items()
                 if not math.isclose(declared.get(k, v), v, rel_tol=1e-9, abs_tol=1e-12)]
        if wrong:
            problems.append(f"unit '{unit}' is declared in ssv:Units with another "
                            f"{', '.join(wrong)} than the SI unit of that name")
    return problems


def read_parameter_set(path: Path | str) -> ParameterSet:
    """Read and check a parameter set file (the format of the module doc).

    A placeholder is read as it is (see :func:`load_parameter_set` to select a set for a run).

    Raises
    ------
    dropfoot.errors.ParameterSetError
        Naming the file: unreadable or malformed XML, not an ``ssv:ParameterSet``, a value that
        is not a Real number, a name that is not ``component.parameter``, an unknown component
        or parameter, a missing or wrong unit, a value out of its allowed range (stated), a
        controller ``cycle_period``/``t_swing``, controller values without their controller,
        or values inconsistent with each other (every problem listed).
    """
    path = Path(path)
    try:
        values = read_ssv(path)
    except ParameterValuesError as exc:
        raise ParameterSetError(f"'{path}'", exc.problems) from None
    problems = _unit_problems(values)
    entries = [e for e in (_entry(p, problems) for p in values.parameters) if e is not None]
    try:
        params = ParameterSet(values.name, tuple(entries), values.description or "",
                              _note(values, CONTROLLER), _note(values, PLACEHOLDER) or "",
                              path=str(path), sha256=_sha256(path))
    except ParameterSetError as exc:
        raise ParameterSetError(f"'{path}'", problems + exc.problems) from None
    if problems:
        raise ParameterSetError(f"'{path}'", problems)
    try:  # the consistency rules between values, as a run would check them
        validate_parameters(params.overrides(), params.controller)
    except ParameterError as exc:
        raise ParameterSetError(f"'{path}'", exc.problems) from None
    return params


NOT_CALIBRATED = "not calibrated yet: equals physiological"
"""How each value of the ``paper-fit`` placeholder states its provenance."""


def paper_fit_placeholder() -> ParameterSet:
    """What ``paper-fit.ssv`` holds until the calibration fills it: every physiological value,
    each saying that it is not calibrated, and the set marked a placeholder (so a run on it is
    refused). Regenerate the file after a change of the tables with
    ``python -c "from dropfoot.system.parameter_files import *; write_paper_fit_placeholder()"``.
    """
    base = physiological()
    entries = tuple(replace(e, provenance=f"{NOT_CALIBRATED} ({e.provenance})")
                    for e in base.entries)
    return ParameterSet("paper-fit", entries,
                        f"the fit of the model to the paper's figures (issue 11); "
                        f"{NOT_CALIBRATED}",
                        placeholder="paper-fit is not calibrated yet (it equals physiological "
                                    "until the calibration of issue 11 writes it)")


def write_paper_fit_placeholder(path: Path | str = PAPER_FIT_FILE) -> Path:
    """Write :func:`paper_fit_placeholder` to ``path`` (the built-in file by default)."""
    return write_parameter_set(paper_fit_placeholder(), path)


def _paper_fit() -> ParameterSet:
    """The built-in ``paper-fit``, read from its data file (named by its name, not its path)."""
    params = read_parameter_set(PAPER_FIT_FILE)
    return ParameterSet(params.name, params.entries, params.description, params.controller,
                        params.placeholder, sha256=params.sha256)


BUILTIN_SETS: dict[str, Callable[[], ParameterSet]] = {
    "physiological": physiological,
    "paper-fit": _paper_fit,
}
"""The built-in sets, by name."""


def describe_choices() -> str:
    """``"physiological, paper-fit or an .ssv file"``: what ``--params`` takes."""
    return f"{', '.join(BUILTIN_SETS)} or an .ssv file"


def load_parameter_set(spec: ParamsSpec) -> ParameterSet:
    """The set ``spec`` selects, checked and fit to run.

    Parameters
    ----------
    spec
        A :class:`ParameterSet`; a built-in name (``physiological``, ``paper-fit``); or the path
        of an ``.ssv`` file (:func:`read_parameter_set`).

    Raises
    ------
    dropfoot.errors.ParameterSetError
        An unknown name, a file that is not ``.ssv`` or does not exist, a bad file, or a
        placeholder (such as ``paper-fit`` before the calibration fills it).
    """
    if isinstance(spec, ParameterSet):
        return require_usable(spec)
    text = str(spec)
    if isinstance(spec, str) and text in BUILTIN_SETS:
        return require_usable(BUILTIN_SETS[text]())
    path = Path(text).expanduser()
    if path.suffix.lower() != ".ssv":
        raise ParameterSetError(f"'{text}'", [f"not a parameter set: expected "
                                              f"{describe_choices()}"])
    if not path.is_file():
        raise ParameterSetError(f"'{text}'", ["no such file"])
    return require_usable(read_parameter_set(path))
