"""System descriptions: components (FMUs with parameter values) and the connections between them.

A :class:`System` is written to and read from an SSP 1.0 ``SystemStructure.ssd``
(System Structure and Parameterization, Modelica Association) so that other SSP tools can open
the same wiring::

    ssd:SystemStructureDescription version="1.0" name=...
      ssd:System name=...
        ssd:Elements
          ssd:Component name=... type="application/x-fmu-sharedlibrary" source="muscle.fmu"
            ssd:Connectors
              ssd:Connector name="theta" kind="input"   > ssc:Real unit="rad"
            ssd:ParameterBindings
              ssd:ParameterBinding > ssd:ParameterValues > ssv:ParameterSet version="1.0" name=...
                ssv:Parameters > ssv:Parameter name="tau_fat" > ssv:Real value="30.0"
        ssd:Connections
          ssd:Connection startElement startConnector endElement endConnector
      ssd:Units > ssc:Unit name="N.m" > ssc:BaseUnit kg="1" m="2" s="-2"

Sources
    ``Component.source`` is a path to the ``.fmu``, absolute or relative. In a ``.ssd`` a relative
    source is relative to the folder of the ``.ssd`` (the SSP rule): :func:`read_ssd` records the
    file in :attr:`System.origin` and :meth:`System.source_path` resolves against its folder; a
    system built in memory (no origin) resolves relative sources against the working directory.
    :func:`write_ssd` writes sources verbatim.

Connectors
    :func:`write_ssd` declares, for each component, the FMU's inputs and outputs and the bound
    parameters, with their units, read from the FMU's model description (resolved relative to the
    ``.ssd`` being written); when the FMU cannot be read it writes the connectors the component
    already carries (those read from a ``.ssd``). Connectors are informative: the FMU's model
    description is authoritative, and :func:`cosim.wiring.check` reports any declared connector
    that disagrees with it. They do not take part in ``==`` of components.

Supported subset
    One flat system of FMU components with inline parameter sets of Real values; connections
    between component connectors without transformations. Anything else (nested systems, signal
    dictionaries, external ``.ssv`` or parameter mappings, system-level connectors) is reported
    by :func:`read_ssd` as a :class:`~cosim.errors.WiringError` naming the file, line and element.
    ``ssd:Units`` are written for units the FMU defines with a base unit and ignored on reading.

Experiment
    :attr:`System.experiment` (an :class:`Experiment`) is written as ``ssd:DefaultExperiment``
    (start and stop time) with the fixed macro step in the two annotations other masters read:
    the Open Simulation Platform's ``osp:FixedStepAlgorithm baseStepSize`` in the
    DefaultExperiment (libcosim requires it) and OMSimulator's ``oms:FixedStepMaster stepSize``
    in the system's annotations. On reading, the OSP step is taken, else OMSimulator's; other
    annotations are ignored, as the standard allows, except the system's text annotations
    (:attr:`System.annotations`, e.g. the provenance of its parameter values), which are kept.

Parameter sets
    The inline ``ssv:ParameterSet`` elements are written and read by :mod:`cosim.ssv`, which
    also reads and writes standalone ``.ssv`` files: one implementation of the format.

Namespace prefixes are written as ``ssd``/``ssc``/``ssv``/``osp``/``oms``: libcosim 0.11
matches prefixes literally.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlparse

from lxml import etree

from cosim.errors import WiringError
from cosim.files import replaced_atomically
from cosim.interface import Interface, read_interface
from cosim.ssv import (
    SSC_NS,
    SSD_NS,
    SSV_NS,
    Annotation,
    ParameterValues,
    SsvParameter,
    annotation_element,
    parameter_set_element,
    read_annotations,
    read_parameter_set,
    tag,
    where,
    write_units,
    xs_double,
)

__all__ = ["Connector", "Component", "Connection", "Experiment", "System", "Annotation",
           "write_ssd", "read_ssd", "SSD_NS", "SSC_NS", "SSV_NS", "OSP_NS", "OMS_NS", "FMU_TYPE"]

NSMAP = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS}
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OMS_NS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
ANNOTATION_NS = {"osp": OSP_NS, "oms": OMS_NS}
OSP_ANNOTATION = "com.opensimulationplatform"
OMS_ANNOTATION = "org.openmodelica"
FMU_TYPE = "application/x-fmu-sharedlibrary"
PARAMETER_SET_TYPE = "application/x-ssp-parameter-set"
CONNECTOR_KINDS = ("input", "output", "parameter", "calculatedParameter")
_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


# -- data model -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Connector:
    """A connector declared in a ``.ssd``: variable name, kind, type and unit."""

    name: str
    kind: str
    unit: str | None = None
    type: str = "Real"


@dataclass
class Component:
    """One FMU in the system.

    Parameters
    ----------
    name
        Instance name, unique in the system (``muscle``); also the FMU instance name.
    source
        Path to the ``.fmu``: absolute, or relative to the ``.ssd``'s folder (see module doc).
    parameters
        Parameter values bound at initialisation, ``{variable: value}`` in the FMU's units.
    connectors
        Connectors declared in the ``.ssd`` (informative; not compared by ``==``).
    """

    name: str
    source: str
    parameters: dict[str, float] = field(default_factory=dict)
    connectors: list[Connector] = field(default_factory=list, compare=False)


@dataclass(frozen=True)
class Connection:
    """``start_component.start_connector`` (an output) drives ``end_component.end_connector``."""

    start_component: str
    start_connector: str
    end_component: str
    end_connector: str

    def __str__(self) -> str:
        return (f"{self.start_component}.{self.start_connector} -> "
                f"{self.end_component}.{self.end_connector}")


@dataclass(frozen=True)
class Experiment:
    """The run a system is meant for: its time span and fixed macro step [s]."""

    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None
    """The master's fixed communication step (None: not stated)."""


@dataclass
class System:
    """A flat system: components by name and the connections between them.

    Parameters
    ----------
    name
        System name.
    components
        ``{name: Component}``; the insertion order is the default Gauss-Seidel order.
    connections
        Signal connections, output to input.
    origin
        The ``.ssd`` the system was read from (None when built in memory); relative sources are
        resolved against its folder. Not compared by ``==``.
    experiment
        The default experiment (time span and macro step), or None.
    annotations
        :class:`~cosim.ssv.Annotation` s of the system (type and text).
    """

    name: str
    components: dict[str, Component] = field(default_factory=dict)
    connections: list[Connection] = field(default_factory=list)
    origin: str | None = field(default=None, compare=False)
    experiment: Experiment | None = None
    annotations: list[Annotation] = field(default_factory=list)
    """Text annotations of the system (e.g. where its parameter values came from), written in
    its ``ssd:Annotations`` beside the tools' own."""

    def source_path(self, component: str, base: Path | str | None = None) -> Path:
        """Path of a component's FMU.

        Parameters
        ----------
        component
            Component name.
        base
            Folder for relative sources; default the origin's folder, else the working directory.
        """
        source = _source_to_path(self.components[component].source)
        if source.is_absolute():
            return source
        if base is None:
            base = Path(self.origin).parent if self.origin else Path.cwd()
        return Path(base) / source


def _source_to_path(source: str) -> Path:
    """A source attribute (plain path or ``file:`` URI) as a path."""
    if source.startswith("file:"):
        parsed = urlparse(source)
        return Path(unquote(parsed.path))
    return Path(unquote(source))


# -- writing ----------------------------------------------------------------------------------
def _q(prefix: str, local: str) -> str:
    return f"{{{({**NSMAP, **ANNOTATION_NS})[prefix]}}}{local}"


def _kind(causality: str) -> str | None:
    return causality if causality in CONNECTOR_KINDS else None


def _connectors_from_interface(component: Component, interface: Interface) -> list[Connector]:
    chosen = [v for v in interface.variables.values() if v.causality in ("input", "output")]
    chosen += [interface.variables[p] for p in component.parameters
               if p in interface.variables and _kind(interface.variables[p].causality)]
    # every chosen causality is a connector kind, so it is its own _kind()
    return [Connector(v.name, v.causality, v.unit, v.type) for v in chosen]


def _try_interface(path: Path) -> Interface | None:
    try:
        return read_interface(path)
    except (OSError, ValueError):
        return None


def _write_type(parent, connector: Connector) -> None:
    if connector.type not in _TYPES or connector.type == "Enumeration":
        return  # enumerations need a name we do not carry: leave the type to the FMU
    el = etree.SubElement(parent, _q("ssc", connector.type))
    if connector.type == "Real" and connector.unit:
        el.set("unit", connector.unit)


def _write_connectors(parent, connectors: list[Connector]) -> None:
    if not connectors:
        return
    box = etree.SubElement(parent, _q("ssd", "Connectors"))
    for c in connectors:
        el = etree.SubElement(box, _q("ssd", "Connector"), name=c.name, kind=c.kind)
        _write_type(el, c)


def _write_parameters(parent, component: Component, interface: Interface | None) -> None:
    if not component.parameters:
        return
    binding = etree.SubElement(etree.SubElement(parent, _q("ssd", "ParameterBindings")),
                               _q("ssd", "ParameterBinding"))
    values = etree.SubElement(binding, _q("ssd", "ParameterValues"))
    parameters = []
    for name, value in component.parameters.items():
        var = interface.variables.get(name) if interface else None
        parameters.append(SsvParameter(name, value, var.unit if var is not None else None))
    parameter_set_element(values, ParameterValues(f"{component.name}_parameters", parameters))


def _write_units(root, used: dict[str, dict[str, float]]) -> None:
    write_units(root, used, "ssd")


def _annotations(parent):
    """``parent``'s ``<ssd:Annotations>``, made when it has none (the schema allows one)."""
    box = parent.find("ssd:Annotations", NSMAP)
    return box if box is not None else etree.SubElement(parent, _q("ssd", "Annotations"))


def _annotation(parent, tool: str):
    """A new ``<ssc:Annotation type=tool>`` in ``parent``'s ``<ssd:Annotations>``."""
    return etree.SubElement(_annotations(parent), _q("ssc", "Annotation"), type=tool)


def _write_experiment(root, sys_el, experiment: Experiment) -> None:
    attrs = {"startTime": xs_double(experiment.start_time)}
    if experiment.stop_time is not None:
        attrs["stopTime"] = xs_double(experiment.stop_time)
    if experiment.step_size is not None:
        step = xs_double(experiment.step_size)
        oms = etree.SubElement(etree.SubElement(_annotation(sys_el, OMS_ANNOTATION),
                                                _q("oms", "Annotations")),
                               _q("oms", "SimulationInformation"))
        etree.SubElement(oms, _q("oms", "FixedStepMaster"), description="oms-ma", stepSize=step)
    default = etree.SubElement(root, _q("ssd", "DefaultExperiment"), attrs)
    if experiment.step_size is not None:
        algorithm = etree.SubElement(_annotation(default, OSP_ANNOTATION), _q("osp", "Algorithm"))
        etree.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), baseStepSize=step)


def write_ssd(system: System, path: Path | str) -> Path:
    """Write ``system`` as an SSP 1.0 system structure description.

    Parameters
    ----------
    system
        The system; it is not validated here (see :func:`cosim.wiring.check`), so a broken
        system can be written and its problems reported when it is read back and checked.
    path
        Target file, conventionally ``SystemStructure.ssd``; relative sources should be relative
        to its folder.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    nsmap = {**NSMAP, **(ANNOTATION_NS if system.experiment else {})}
    root = etree.Element(_q("ssd", "SystemStructureDescription"), nsmap=nsmap, version="1.0",
                         name=system.name)
    sys_el = etree.SubElement(root, _q("ssd", "System"), name=system.name)
    elements = etree.SubElement(sys_el, _q("ssd", "Elements"))
    used_units: dict[str, dict[str, float]] = {}
    for comp in system.components.values():
        interface = _try_interface(system.source_path(comp.name, base=path.parent))
        connectors = (_connectors_from_interface(comp, interface) if interface
                      else list(comp.connectors))
        el = etree.SubElement(elements, _q("ssd", "Component"), name=comp.name, type=FMU_TYPE,
                              source=comp.source)
        _write_connectors(el, connectors)
        _write_parameters(el, comp, interface)
        if interface:
            for c in connectors:
                if c.unit in interface.base_units:
                    used_units[c.unit] = interface.base_units[c.unit]
    if system.connections:
        box = etree.SubElement(sys_el, _q("ssd", "Connections"))
        for conn in system.connections:
            etree.SubElement(box, _q("ssd", "Connection"), startElement=conn.start_component,
                             startConnector=conn.start_connector, endElement=conn.end_component,
                             endConnector=conn.end_connector)
    for note in system.annotations:  # the system's last child, as the schema wants
        annotation_element(_annotations(sys_el), note)
    _write_units(root, used_units)
    if system.experiment is not None:  # schema order: System, Units, DefaultExperiment
        _write_experiment(root, sys_el, system.experiment)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replaced_atomically(path) as staged:
        etree.ElementTree(root).write(str(staged), xml_declaration=True, encoding="UTF-8",
                                      pretty_print=True)
    return path


# -- reading ----------------------------------------------------------------------------------
_tag, _where = tag, where


class _Reader:
    """Collects every problem of one ``.ssd`` while building the :class:`System`."""

    def __init__(self, path: Path):
        self.path = path
        self.problems: list[str] = []

    def problem(self, el, text: str) -> None:
        self.problems.append(f"{_where(el)}: {text}")

    def attr(self, el, name: str) -> str | None:
        value = el.get(name)
        if value is None or value == "":
            self.problem(el, f"missing attribute '{name}'")
            return None
        return value

    def unsupported(self, el, what: str) -> None:
        self.problem(el, f"{what} is not supported by this master")

    # components ---------------------------------------------------------------------------
    def connector(self, el) -> Connector | None:
        name, kind = self.attr(el, "name"), self.attr(el, "kind")
        if kind is not None and kind not in CONNECTOR_KINDS:
            self.problem(el, f"kind '{kind}' is not one of {', '.join(CONNECTOR_KINDS)}")
            return None
        typ, unit = "Real", None
        for child in el:
            qn = etree.QName(child)
            if qn.namespace == SSC_NS and qn.localname in _TYPES:
                typ, unit = qn.localname, child.get("unit")
        if name is None or kind is None:
            return None
        return Connector(name, kind, unit, typ)

    def parameter_set(self, el, into: dict[str, float]) -> None:
        values = read_parameter_set(el, self.problem)
        into.update({p.name: p.value for p in values.parameters})

    def binding(self, el, into: dict[str, float]) -> None:
        if el.get("source"):
            self.unsupported(el, "a parameter binding to an external file (source=)")
            return
        if el.get("type", PARAMETER_SET_TYPE) != PARAMETER_SET_TYPE:
            self.unsupported(el, f"parameter binding type '{el.get('type')}'")
            return
        if el.get("prefix"):
            self.unsupported(el, "a parameter binding prefix")
            return
        if el.find("ssd:ParameterMapping", NSMAP) is not None:
            self.unsupported(el, "a parameter mapping")
        values = el.find("ssd:ParameterValues", NSMAP)
        pset = None if values is None else values.find("ssv:ParameterSet", NSMAP)
        if pset is None:
            self.problem(el, "missing <ssd:ParameterValues><ssv:ParameterSet>")
            return
        self.parameter_set(pset, into)

    def component(self, el) -> Component | None:
        name, source = self.attr(el, "name"), self.attr(el, "source")
        ctype = el.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            self.unsupported(el, f"component type '{ctype}' (only {FMU_TYPE})")
        if el.get("implementation", "any") not in ("any", "CoSimulation"):
            self.unsupported(el, f"implementation '{el.get('implementation')}'")
        connectors = [c for c in map(self.connector, el.findall("ssd:Connectors/ssd:Connector",
                                                                NSMAP)) if c is not None]
        parameters: dict[str, float] = {}
        for binding in el.findall("ssd:ParameterBindings/ssd:ParameterBinding", NSMAP):
            self.binding(binding, parameters)
        if name is None or source is None:
            return None
        return Component(name, source, parameters, connectors)

    def elements(self, sys_el) -> dict[str, Component]:
        components: dict[str, Component] = {}
        box = sys_el.find("ssd:Elements", NSMAP)
        for el in [] if box is None else box:
            if not isinstance(el.tag, str):
                continue  # comments, processing instructions
            if el.tag != _q("ssd", "Component"):
                self.unsupported(el, f"element <{_tag(el)}> (only flat systems of components)")
                continue
            comp = self.component(el)
            if comp is None:
                continue
            if comp.name in components:
                self.problem(el, f"duplicate component name '{comp.name}'")
                continue
            components[comp.name] = comp
        return components

    # connections ---------------------------------------------------------------------------
    def connection(self, el) -> Connection | None:
        values = []
        for attr in ("startElement", "startConnector", "endElement", "endConnector"):
            value = el.get(attr)
            if not value:
                hint = (" (connections to the system's own connectors are not supported)"
                        if attr.endswith("Element") else "")
                self.problem(el, f"missing attribute '{attr}'{hint}")
            values.append(value)
        if any(etree.QName(child).namespace == SSC_NS and "Transformation" in
               etree.QName(child).localname for child in el if isinstance(child.tag, str)):
            self.unsupported(el, "a connection transformation")
        if not all(values):
            return None
        return Connection(*values)

    def connections(self, sys_el) -> list[Connection]:
        found = [self.connection(el)
                 for el in sys_el.findall("ssd:Connections/ssd:Connection", NSMAP)]
        return [c for c in found if c is not None]

    # document ------------------------------------------------------------------------------
    def system(self, root) -> System | None:
        if root.tag != _q("ssd", "SystemStructureDescription"):
            self.problem(root, f"the root element must be <ssd:SystemStructureDescription> in "
                               f"namespace {SSD_NS}")
            return None
        version = root.get("version", "")
        if not version.startswith("1."):
            self.problem(root, f"version '{version}' is not an SSP 1.x version")
        systems = root.findall("ssd:System", NSMAP)
        if len(systems) != 1:
            self.problem(root, f"expected one <ssd:System>, found {len(systems)}")
            return None
        sys_el = systems[0]
        if sys_el.find("ssd:Connectors", NSMAP) is not None:
            self.unsupported(sys_el, "system-level connectors")
        name = self.attr(sys_el, "name") or ""
        return System(name, self.elements(sys_el), self.connections(sys_el),
                      origin=str(self.path), experiment=self.experiment(root, sys_el),
                      annotations=read_annotations(sys_el))

    # experiment ----------------------------------------------------------------------------
    def number(self, el, name: str, positive: bool = False) -> float | None:
        text = el.get(name)
        if text is None:
            return None
        try:
            value = float(text)
        except ValueError:
            self.problem(el, f"{name} '{text}' is not a number")
            return None
        if not math.isfinite(value) or (positive and not value > 0):
            self.problem(el, f"{name} = {text}: must be a {'positive ' if positive else ''}"
                             f"finite number of seconds")
            return None
        return value

    def experiment(self, root, sys_el) -> Experiment | None:
        ns = {**NSMAP, **ANNOTATION_NS}
        default = root.find("ssd:DefaultExperiment", ns)
        osp = None if default is None else default.find(
            f"ssd:Annotations/ssc:Annotation[@type='{OSP_ANNOTATION}']/osp:Algorithm/"
            f"osp:FixedStepAlgorithm", ns)
        oms = sys_el.find(f"ssd:Annotations/ssc:Annotation[@type='{OMS_ANNOTATION}']/"
                          f"oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", ns)
        if default is None and oms is None:
            return None
        step = None
        if osp is not None:
            step = self.number(osp, "baseStepSize", positive=True)
        elif oms is not None:
            step = self.number(oms, "stepSize", positive=True)
        start = self.number(default, "startTime") if default is not None else None
        stop = self.number(default, "stopTime") if default is not None else None
        start = 0.0 if start is None else start
        if stop is not None and not stop > start:
            self.problem(default, f"stopTime {stop:g} is not after startTime {start:g}")
        return Experiment(start, stop, step)


def read_ssd(path: Path | str) -> System:
    """Read a system from an SSP 1.0 ``.ssd`` file.

    Only the structure is checked here (well-formed XML, required attributes, numbers, the
    supported subset); whether the connections make sense against the FMUs is the job of
    :func:`cosim.wiring.check`, so that a wrong file reports all its wiring problems at once.

    Parameters
    ----------
    path
        The ``.ssd`` file.

    Returns
    -------
    System
        With :attr:`System.origin` set to ``path``.

    Raises
    ------
    WiringError
        Listing every structural problem, each with its line and element.
    """
    path = Path(path)
    try:
        tree = etree.parse(str(path), etree.XMLParser(remove_blank_text=True,
                                                      resolve_entities=False, no_network=True))
    except OSError as exc:
        raise WiringError([f"cannot read the file: {exc}"], origin=str(path)) from exc
    except etree.XMLSyntaxError as exc:
        raise WiringError([f"not well-formed XML: {exc}"], origin=str(path)) from exc
    reader = _Reader(path)
    system = reader.system(tree.getroot())
    if reader.problems:
        raise WiringError(reader.problems, origin=str(path),
                          system=system.name if system else None)
    assert system is not None  # reader.system() returns None only after reporting a problem
    return system
