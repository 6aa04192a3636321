"""SSP 1.0 parameter values (``.ssv``): one writer and one reader of ``ssv:ParameterSet``.

The same element serves a standalone ``.ssv`` file (:func:`write_ssv`, :func:`read_ssv`) and the
parameter bindings inline in a ``.ssd`` (:mod:`cosim.ssp` builds and reads its
``ssd:ParameterValues`` with :func:`parameter_set_element` and :func:`read_parameter_set`)::

    ssv:ParameterSet version="1.0" name=... [description=...] [generationTool=...]
      ssv:Parameters
        ssv:Parameter name="muscle.tau_fat"
          ssv:Real value="30.0" unit="s"
          ssv:Annotations > ssc:Annotation type=... > one element holding text
      ssv:Units > ssc:Unit name="s" > ssc:BaseUnit s="1"
      ssv:Annotations > ssc:Annotation type=... > one element holding text

Supported subset
    Real values only, each with an optional unit; annotations whose one element holds text
    (:class:`Annotation`; other annotations are skipped on reading, as the standard allows).
    A unit is declared in ``ssv:Units`` when its SI base-unit exponents are given; a unit that
    has none (half-integer exponents, which ``ssc:BaseUnit`` cannot express) is named by the
    values only, as :mod:`cosim.ssp` does in ``ssd:Units``.

Problems are collected, each naming its line and element, so that a wrong file reports all of
them at once (:class:`~cosim.errors.ParameterValuesError`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

from lxml import etree

from cosim.errors import ParameterValuesError
from cosim.files import replaced_atomically

__all__ = ["SSC_NS", "SSV_NS", "Annotation", "SsvParameter", "ParameterValues",
           "parameter_set_element", "read_parameter_set", "annotation_element",
           "read_annotations", "write_units", "read_units",
           "write_ssv", "read_ssv", "xs_double", "where"]

SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
PREFIXES = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS}
_NS = {"ssc": SSC_NS, "ssv": SSV_NS}
BASE_UNIT_FIELDS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")
"""The attributes of ``ssc:BaseUnit``: SI exponents, then factor and offset to SI."""

Problem = Callable[[object, str], None]
"""``problem(element, text)``: how a reader reports one problem at an element."""


# -- data model -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Annotation:
    """An ``ssc:Annotation`` whose one element holds text.

    SSP 1.0 allows one element in an annotation, not text: ``<ssc:Annotation type=...>
    <prefix:Local xmlns:prefix=namespace>text</prefix:Local></ssc:Annotation>``.

    Parameters
    ----------
    type
        The annotation's type (by the standard's convention, reverse domain notation).
    text
        The element's text.
    element
        The element's tag in Clark notation, ``{namespace}Local``.
    prefix
        The namespace prefix to write (None: lxml picks one).
    """

    type: str
    text: str
    element: str
    prefix: str | None = field(default=None, compare=False)


@dataclass(frozen=True)
class SsvParameter:
    """One ``ssv:Parameter`` with a Real value, its unit and its annotations."""

    name: str
    value: float
    unit: str | None = None
    annotations: tuple[Annotation, ...] = ()
    line: int | None = field(default=None, compare=False)
    """The line it was read from (None when built in memory)."""


@dataclass
class ParameterValues:
    """An ``ssv:ParameterSet``: named Real values with units, unit definitions, annotations.

    Parameters
    ----------
    name
        The set's name (required by the standard).
    parameters
        In file order.
    units
        ``{unit: {"kg": 1, "m": 2, "s": -2, ...}}`` of :data:`BASE_UNIT_FIELDS` (missing keys
        take the defaults: exponent 0, factor 1, offset 0).
    description, generation_tool
        The ``description`` and ``generationTool`` attributes, if any.
    annotations
        The set's own annotations.
    """

    name: str
    parameters: list[SsvParameter] = field(default_factory=list)
    units: dict[str, dict[str, float]] = field(default_factory=dict)
    description: str | None = None
    generation_tool: str | None = None
    annotations: list[Annotation] = field(default_factory=list)


# -- helpers shared with cosim.ssp ------------------------------------------------------------
def q(prefix: str, local: str) -> str:
    """The qualified tag ``{namespace}local`` of ``ssd``/``ssc``/``ssv`` ``prefix``."""
    return f"{{{PREFIXES[prefix]}}}{local}"


def xs_double(value: float) -> str:
    """A float in xs:double lexical form (``NaN``, ``INF``, ``-INF`` or the shortest repr)."""
    value = float(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "INF" if value > 0 else "-INF"
    return repr(value)


_PREFIX = {ns: prefix for prefix, ns in PREFIXES.items()}


def tag(el) -> str:
    """``ssd:Component``: an element's tag with its conventional prefix."""
    qname = etree.QName(el)
    prefix = _PREFIX.get(qname.namespace)
    return f"{prefix}:{qname.localname}" if prefix else qname.localname


def where(el) -> str:
    """``line 12 <ssd:Component name='muscle'>``: the element named for a problem report."""
    name = el.get("name")
    label = f"<{tag(el)} name='{name}'>" if name is not None else f"<{tag(el)}>"
    return f"line {el.sourceline} {label}"


# -- writing ----------------------------------------------------------------------------------
def _write_annotations(parent, annotations, box_prefix: str = "ssv") -> None:
    if not annotations:
        return
    box = etree.SubElement(parent, q(box_prefix, "Annotations"))
    for note in annotations:
        annotation_element(box, note)


def annotation_element(parent, note: Annotation):
    """Append ``note`` to ``parent`` (an ``Annotations`` element) as an ``ssc:Annotation``."""
    el = etree.SubElement(parent, q("ssc", "Annotation"), type=note.type)
    namespace = etree.QName(note.element).namespace
    nsmap = {note.prefix: namespace} if note.prefix and namespace else None
    etree.SubElement(el, note.element, nsmap=nsmap).text = note.text
    return el


def write_units(parent, units: Mapping[str, Mapping[str, float]], box_prefix: str) -> None:
    """``<{box_prefix}:Units>`` of ``ssc:Unit`` with their ``ssc:BaseUnit`` (nothing if empty)."""
    if not units:
        return
    box = etree.SubElement(parent, q(box_prefix, "Units"))
    for name in sorted(units):
        unit = etree.SubElement(box, q("ssc", "Unit"), name=name)
        base = etree.SubElement(unit, q("ssc", "BaseUnit"))
        for key, value in units[name].items():
            default = 1.0 if key == "factor" else 0.0
            if value != default:
                base.set(key, str(int(value)) if key not in ("factor", "offset")
                         else xs_double(value))


def parameter_set_element(parent, values: ParameterValues):
    """Append ``values`` as an ``ssv:ParameterSet`` to ``parent`` (None: a root element with
    the ``ssv``/``ssc`` prefixes); returns the element."""
    attrs = {"version": "1.0", "name": values.name}
    if values.description:
        attrs["description"] = values.description
    if values.generation_tool:
        attrs["generationTool"] = values.generation_tool
    if parent is None:  # the annotations' namespaces declared once, at the root
        notes = [*values.annotations, *(n for p in values.parameters for n in p.annotations)]
        extra = {n.prefix: etree.QName(n.element).namespace for n in notes if n.prefix}
        pset = etree.Element(q("ssv", "ParameterSet"), attrs, nsmap={**extra, **_NS})
    else:
        pset = etree.SubElement(parent, q("ssv", "ParameterSet"), attrs)
    box = etree.SubElement(pset, q("ssv", "Parameters"))
    for p in values.parameters:
        par = etree.SubElement(box, q("ssv", "Parameter"), name=p.name)
        real = etree.SubElement(par, q("ssv", "Real"), value=xs_double(p.value))
        if p.unit:
            real.set("unit", p.unit)
        _write_annotations(par, p.annotations)
    write_units(pset, values.units, "ssv")  # schema order: Parameters, Units, Annotations
    _write_annotations(pset, values.annotations)
    return pset


def write_ssv(values: ParameterValues, path: Path | str) -> Path:
    """Write ``values`` as a standalone SSP 1.0 ``.ssv`` file, atomically (a failure leaves
    ``path`` as it was); returns ``path``."""
    path = Path(path)
    root = parameter_set_element(None, values)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replaced_atomically(path) as staged:
        etree.ElementTree(root).write(str(staged), xml_declaration=True, encoding="UTF-8",
                                      pretty_print=True)
    return path


# -- reading ----------------------------------------------------------------------------------
def _attr(el, name: str, problem: Problem) -> str | None:
    value = el.get(name)
    if value is None or value == "":
        problem(el, f"missing attribute '{name}'")
        return None
    return value


def read_annotations(el) -> list[Annotation]:
    """The text annotations (:class:`Annotation`) in ``el``'s ``Annotations`` child (of any
    SSP namespace); others (a tool's nested elements, such as OMSimulator's) are left out."""
    found = []
    for box in el:
        if not (isinstance(box.tag, str) and etree.QName(box).localname == "Annotations"):
            continue
        for note in box.findall("ssc:Annotation", _NS):
            inner = [c for c in note if isinstance(c.tag, str)]
            text = (inner[0].text or "").strip() if len(inner) == 1 else ""
            if note.get("type") and text and not len(inner[0]):
                found.append(Annotation(note.get("type"), text, inner[0].tag, inner[0].prefix))
    return found


def read_units(el) -> dict[str, dict[str, float]]:
    """``{unit: base-unit fields}`` of the ``ssc:Unit`` elements in ``el``'s ``Units`` child;
    a malformed unit is skipped (units are informative here)."""
    units: dict[str, dict[str, float]] = {}
    for box in el:
        if not (isinstance(box.tag, str) and etree.QName(box).localname == "Units"):
            continue
        for unit in box.findall("ssc:Unit", _NS):
            base = unit.find("ssc:BaseUnit", _NS)
            if not unit.get("name") or base is None:
                continue
            try:
                units[unit.get("name")] = {
                    k: float(base.get(k, 1.0 if k == "factor" else 0.0))
                    for k in BASE_UNIT_FIELDS}
            except ValueError:
                continue
    return units


def _parameter(par, problem: Problem) -> SsvParameter | None:
    name = _attr(par, "name", problem)
    real = par.find("ssv:Real", _NS)
    if real is None:
        problem(par, "only <ssv:Real> parameter values are supported")
        return None
    text = _attr(real, "value", problem)
    if name is None or text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        problem(real, f"value '{text}' is not a number")
        return None
    return SsvParameter(name, value, real.get("unit") or None, tuple(read_annotations(par)),
                        par.sourceline)


def read_parameter_set(el, problem: Problem) -> ParameterValues:
    """The :class:`ParameterValues` of an ``ssv:ParameterSet`` element; every problem (a
    missing attribute, a value that is not a number, a type other than Real) is reported
    through ``problem`` and the offending parameter left out."""
    values = ParameterValues(el.get("name") or "", description=el.get("description"),
                             generation_tool=el.get("generationTool"))
    params = el.find("ssv:Parameters", _NS)
    if params is None:
        problem(el, "missing <ssv:Parameters>")
        return values
    values.parameters = [p for p in (_parameter(par, problem)
                                     for par in params.findall("ssv:Parameter", _NS))
                         if p is not None]
    values.units = read_units(el)
    values.annotations = read_annotations(el)
    return values


def read_ssv(path: Path | str) -> ParameterValues:
    """Read a standalone SSP 1.x ``.ssv`` file.

    Raises
    ------
    ParameterValuesError
        The file cannot be read, is not well-formed XML, is not an ``ssv:ParameterSet`` of
        version 1.x, or has malformed parameters (every problem listed, with its line).
    """
    path = Path(path)
    try:
        tree = etree.parse(str(path), etree.XMLParser(resolve_entities=False, no_network=True))
    except OSError as exc:
        raise ParameterValuesError([f"cannot read the file: {exc}"], origin=str(path)) from exc
    except etree.XMLSyntaxError as exc:
        raise ParameterValuesError([f"not well-formed XML: {exc}"], origin=str(path)) from exc
    root = tree.getroot()
    problems: list[str] = []

    def problem(el, text: str) -> None:
        problems.append(f"{where(el)}: {text}")

    if root.tag != q("ssv", "ParameterSet"):
        raise ParameterValuesError([f"the root element is <{tag(root)}>, not <ssv:ParameterSet> "
                                    f"in namespace {SSV_NS}"], origin=str(path))
    if not root.get("version", "").startswith("1."):
        problem(root, f"version '{root.get('version', '')}' is not an SSP 1.x version")
    _attr(root, "name", problem)
    values = read_parameter_set(root, problem)
    if problems:
        raise ParameterValuesError(problems, origin=str(path))
    return values
