"""Check a system's wiring against its FMUs before anything is instantiated.

:func:`check` reads every FMU's model description and verifies, collecting *all* problems into a
single :class:`~cosim.errors.WiringError` (one line per problem):

* every component's FMU can be read, and component names contain no ``.``;
* every connection: both components exist, both variables exist, the start is an output and the
  end an input, both are Real, and their units are equal where both declare one (an FMU that
  declares no unit, as many tools' exports do, cannot disagree);
* every input is driven at most once (by a connection or by the master's ``inputs=``);
* every parameter binding names a Real parameter of the FMU;
* every connector declared in a ``.ssd`` exists in the FMU with the same kind and unit;
* the master's own references (``inputs=``, ``record=``, ``multiples=``, ``order=``) name
  existing components and variables.

Variables are named ``<component>.<variable>``; the component is the text before the first dot
(FMU variable names such as ``state.theta`` may contain dots).
"""
from __future__ import annotations

from collections import defaultdict
from typing import Iterable, Mapping, Sequence

from cosim.errors import WiringError
from cosim.interface import Interface, Variable, read_interface
from cosim.ssp import Connection, System

__all__ = ["split_name", "load_interfaces", "wiring_problems", "check"]


def split_name(qualified: str) -> tuple[str, str]:
    """``"ankle.state.theta" -> ("ankle", "state.theta")``; no dot gives an empty variable."""
    component, _, variable = qualified.partition(".")
    return component, variable


def load_interfaces(system: System) -> tuple[dict[str, Interface], list[str]]:
    """Read the interface of every component's FMU.

    Returns
    -------
    interfaces, problems
        The interfaces that could be read, and one problem per FMU that could not.
    """
    interfaces, problems = {}, []
    for name, comp in system.components.items():
        path = system.source_path(name)
        try:
            interfaces[name] = read_interface(path)
        except (OSError, ValueError) as exc:
            problems.append(f"component '{name}': cannot load its FMU (source '{comp.source}' "
                            f"-> {path}): {exc}")
    return interfaces, problems


# -- connections ------------------------------------------------------------------------------
def _endpoint(label: str, role: str, component: str, variable: str, causality: str,
              system: System, interfaces: Mapping[str, Interface]
              ) -> tuple[Variable | None, list[str]]:
    if component not in system.components:
        return None, [f"{label}: {role} component '{component}' does not exist"]
    if component not in interfaces:
        return None, []  # its FMU could not be read: already reported once
    var = interfaces[component].variables.get(variable)
    if var is None:
        return None, [f"{label}: component '{component}' has no variable '{variable}'"]
    problems = []
    if var.causality != causality:
        problems.append(f"{label}: {role} '{component}.{variable}' is {var.causality}, "
                        f"not {causality}")
    if var.type != "Real":
        problems.append(f"{label}: '{component}.{variable}' is {var.type}; only Real "
                        f"connections are supported")
    return var, problems


def _connection_problems(index: int, conn: Connection, system: System,
                         interfaces: Mapping[str, Interface]) -> list[str]:
    label = f"connection {index} ({conn})"
    start, p_start = _endpoint(label, "start", conn.start_component, conn.start_connector,
                               "output", system, interfaces)
    end, p_end = _endpoint(label, "end", conn.end_component, conn.end_connector, "input",
                           system, interfaces)
    problems = p_start + p_end
    if (start is not None and end is not None and start.unit is not None
            and end.unit is not None and start.unit != end.unit):
        problems.append(f"{label}: unit mismatch, '{conn.start_component}.{start.name}' is "
                        f"[{start.unit}] but '{conn.end_component}.{end.name}' is [{end.unit}]")
    return problems


def _driver_problems(connections: Sequence[Connection], inputs: Iterable[str]) -> list[str]:
    drivers: dict[str, list[str]] = defaultdict(list)
    for index, conn in enumerate(connections, start=1):
        drivers[f"{conn.end_component}.{conn.end_connector}"].append(
            f"connection {index} from {conn.start_component}.{conn.start_connector}")
    for name in inputs:
        drivers[name].append("the master's inputs=")
    return [f"input '{name}' is driven {len(by)} times: " + "; ".join(by)
            for name, by in drivers.items() if len(by) > 1]


# -- components -------------------------------------------------------------------------------
def _parameter_problems(name: str, parameters: Mapping[str, float],
                        interface: Interface) -> list[str]:
    problems = []
    for par in parameters:
        var = interface.variables.get(par)
        if var is None:
            problems.append(f"component '{name}': parameter binding '{par}' names no variable "
                            f"of {interface.path.name}")
        elif var.causality != "parameter" or var.variability == "constant":
            problems.append(f"component '{name}': parameter binding '{par}' is a {var.causality}"
                            f" ({var.variability}) variable, not a parameter")
        elif var.type != "Real":
            problems.append(f"component '{name}': parameter '{par}' is {var.type}; only Real "
                            f"parameter values are supported")
    return problems


def _connector_problems(name: str, system: System, interface: Interface) -> list[str]:
    problems = []
    for c in system.components[name].connectors:
        var = interface.variables.get(c.name)
        where = f"component '{name}': declared connector '{c.name}'"
        if var is None:
            problems.append(f"{where} is not a variable of {interface.path.name}")
            continue
        if c.kind != var.causality:
            problems.append(f"{where} has kind '{c.kind}' but the FMU's causality is "
                            f"'{var.causality}'")
        if c.type != var.type:
            problems.append(f"{where} has type {c.type} but the FMU's is {var.type}")
        elif c.unit is not None and c.unit != var.unit:
            problems.append(f"{where} has unit [{c.unit}] but the FMU declares [{var.unit}]")
    return problems


def _component_problems(system: System, interfaces: Mapping[str, Interface]) -> list[str]:
    problems = []
    for name, comp in system.components.items():
        if "." in name or not name:
            problems.append(f"component '{name}': names must be non-empty and contain no '.'")
        if name in interfaces:
            problems += _parameter_problems(name, comp.parameters, interfaces[name])
            problems += _connector_problems(name, system, interfaces[name])
    return problems


# -- the master's own references --------------------------------------------------------------
def _variable_problems(what: str, names: Iterable[str], system: System,
                       interfaces: Mapping[str, Interface],
                       causality: str | None = None) -> list[str]:
    problems = []
    for qualified in names:
        component, variable = split_name(qualified)
        if component not in system.components:
            problems.append(f"{what} '{qualified}': component '{component}' does not exist")
        elif component in interfaces:
            var = interfaces[component].variables.get(variable)
            if var is None:
                problems.append(f"{what} '{qualified}': component '{component}' has no "
                                f"variable '{variable}'")
            elif var.type != "Real":
                problems.append(f"{what} '{qualified}' is {var.type}; only Real is supported")
            elif causality is not None and var.causality != causality:
                problems.append(f"{what} '{qualified}' is {var.causality}, not {causality}")
    return problems


def _schedule_problems(system: System, multiples: Mapping[str, int],
                       order: Sequence[str] | None) -> list[str]:
    problems = []
    for name, m in multiples.items():
        if name not in system.components:
            problems.append(f"multiples: component '{name}' does not exist")
        if isinstance(m, bool) or not isinstance(m, int) or m < 1:
            problems.append(f"multiples: '{name}' = {m!r} must be an integer >= 1")
    if order is not None:
        missing = [c for c in system.components if c not in order]
        unknown = [c for c in order if c not in system.components]
        repeated = sorted({c for c in order if list(order).count(c) > 1})
        for label, names in (("lacks", missing), ("names unknown", unknown),
                             ("repeats", repeated)):
            if names:
                problems.append(f"order {label} component(s) {', '.join(names)}")
    return problems


def wiring_problems(system: System, interfaces: Mapping[str, Interface], *,
                    inputs: Iterable[str] = (), record: Iterable[str] = (),
                    multiples: Mapping[str, int] | None = None,
                    order: Sequence[str] | None = None) -> list[str]:
    """Every wiring problem of ``system`` (see the module docstring), one string each.

    Parameters
    ----------
    system
        The system to check.
    interfaces
        ``{component: Interface}`` of the FMUs that could be read (see :func:`load_interfaces`).
    inputs, record, multiples, order
        The master's external inputs, recorded variables, rate multiples and Gauss-Seidel order.
    """
    inputs = list(inputs)
    problems = _component_problems(system, interfaces)
    for index, conn in enumerate(system.connections, start=1):
        problems += _connection_problems(index, conn, system, interfaces)
    problems += _driver_problems(system.connections, inputs)
    problems += _variable_problems("inputs", inputs, system, interfaces, causality="input")
    record = list(record)
    problems += _variable_problems("record", record, system, interfaces)
    problems += [f"record '{name}' is listed {record.count(name)} times"
                 for name in sorted(set(record)) if record.count(name) > 1]
    problems += _schedule_problems(system, multiples or {}, order)
    return problems


def check(system: System, *, inputs: Iterable[str] = (), record: Iterable[str] = (),
          multiples: Mapping[str, int] | None = None,
          order: Sequence[str] | None = None) -> dict[str, Interface]:
    """Check the wiring of ``system``; nothing is extracted or instantiated.

    Parameters
    ----------
    system
        The system (e.g. from :func:`cosim.ssp.read_ssd`).
    inputs, record, multiples, order
        As given to :class:`cosim.master.Master`, checked too.

    Returns
    -------
    dict
        ``{component: Interface}`` of every FMU.

    Raises
    ------
    WiringError
        Listing every problem found, one per line, headed by the system's name and origin file.
    """
    interfaces, problems = load_interfaces(system)
    problems += wiring_problems(system, interfaces, inputs=inputs, record=record,
                                multiples=multiples, order=order)
    if problems:
        raise WiringError(problems, origin=system.origin, system=system.name)
    return interfaces
