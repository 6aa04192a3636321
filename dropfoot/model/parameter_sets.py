"""Parameter sets: named values per component, each with its unit and its provenance.

A :class:`ParameterSet` is data: values of the parameters of the tables in
:mod:`dropfoot.model.parameters`, addressed as ``<component>.<name>`` (the instance names of the
orthosis system and of its SSP export: ``gait``, ``controller``, ``muscle``, ``pam_valve``,
``ankle``), each with its SI unit and where it came from. A set need not hold every parameter:
the others keep their table defaults, as an SSP parameter set binds only what it names.

* The gait timing appears once, as ``gait.cycle_period`` and ``gait.t_swing``; the controller
  inherits it, so a set refuses ``controller.cycle_period``/``controller.t_swing``.
* Controller values (gains, valve times, ``sample_period``...) are optional and are for one
  named controller (:attr:`ParameterSet.controller`): one set then carries a tuned controller.
* A set may be a *placeholder* (:attr:`ParameterSet.placeholder`, the reason): it can be read
  and written, never run (:func:`require_usable`).

Every set is checked when it is made (unknown component or parameter, wrong unit, out-of-range
value, a bound gait parameter); the consistency rules between parameters are checked where a
set is used, with the rest of a scenario (:func:`dropfoot.system.scenario.validate_parameters`).
Reading and writing ``.ssv`` files is :mod:`dropfoot.system.parameter_files`; this module needs
nothing beyond the standard library.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace
from typing import Iterable, Mapping

from dropfoot.errors import ParameterSetError
from dropfoot.model.parameters import (
    ANKLE,
    BOUND_TO_GAIT,
    CONTROLLERS,
    GAIT,
    MUSCLE,
    PAM_VALVE,
    Parameter,
)

__all__ = ["SET_COMPONENTS", "PLANT_AND_GAIT", "Entry", "ParameterSet", "physiological",
           "controller_entries", "require_usable", "NOT_STATED"]

PLANT_AND_GAIT: dict[str, tuple[Parameter, ...]] = {
    "gait": GAIT, "muscle": MUSCLE, "pam_valve": PAM_VALVE, "ankle": ANKLE}
"""The components whose table is fixed (the controller's depends on which controller)."""

SET_COMPONENTS = ("gait", "controller", "muscle", "pam_valve", "ankle")
"""The components a set may name, in the order files list them."""

NOT_STATED = "not stated"
"""The provenance of a value whose source is not given (a hand-written file, say)."""


@dataclass(frozen=True)
class Entry:
    """One value of a set: ``component.name = value [unit]`` and where it came from."""

    component: str
    name: str
    value: float
    unit: str
    provenance: str = NOT_STATED

    @property
    def qualified(self) -> str:
        """``component.name``, as in the SSP export and in ``--set``."""
        return f"{self.component}.{self.name}"


def _table(component: str, controller: str | None) -> tuple[Parameter, ...] | None:
    if component == "controller":
        return CONTROLLERS.get(controller) if controller else None
    return PLANT_AND_GAIT.get(component)


def _entry_problem(entry: Entry, controller: str | None) -> str | None:
    """What is wrong with one entry, or None (see :func:`entry_problems`)."""
    where = entry.qualified
    if entry.component not in SET_COMPONENTS:
        return (f"{where}: unknown component '{entry.component}' "
                f"(known: {', '.join(SET_COMPONENTS)})")
    if entry.component == "controller" and entry.name in BOUND_TO_GAIT:
        return f"{where} is bound to the gait's: give gait.{entry.name} instead"
    table = _table(entry.component, controller)
    if table is None:
        return (f"{where}: controller values need the controller they are for "
                f"(one of {', '.join(CONTROLLERS)}), and the set names "
                f"{repr(controller) if controller else 'none'}")
    spec = next((p for p in table if p.name == entry.name), None)
    if spec is None:
        known = ", ".join(p.name for p in table if not (entry.component == "controller"
                                                         and p.name in BOUND_TO_GAIT))
        return f"{where}: unknown parameter '{entry.name}' (known: {known})"
    if entry.unit != spec.unit:
        return f"{where}: unit '{entry.unit}' is not the parameter's unit '{spec.unit}'"
    problem = spec.problem(entry.value)
    return f"{entry.component}: {problem}" if problem else None


def entry_problems(entries: Iterable[Entry], controller: str | None) -> list[str]:
    """One message per bad entry: a duplicate, an unknown component or parameter, a unit that
    is not the table's, a value out of its allowed range (the range stated), a controller value
    without a known controller, or the gait timing given on the controller."""
    problems, seen = [], set()
    for entry in entries:
        if entry.qualified in seen:
            problems.append(f"{entry.qualified} is given twice")
            continue
        seen.add(entry.qualified)
        problem = _entry_problem(entry, controller)
        if problem:
            problems.append(problem)
    return problems


@dataclass(frozen=True)
class ParameterSet:
    """Named values per component, each with unit and provenance (see the module doc).

    Immutable, hashable and picklable, so that a scenario holding one can be sent to worker
    processes.

    Parameters
    ----------
    name : str
        ``physiological``, ``paper-fit``, or the name a file gives itself.
    entries : tuple of Entry
        The values, at most one per ``component.name``.
    description : str
        What the set is, in a sentence.
    controller : str, optional
        The controller (``hybrid``, ``fes``, ``pam``, ``none``) the ``controller.*`` values
        are for; required when there are any.
    placeholder : str
        Empty for a usable set; else why it must not be run (e.g. not calibrated yet).
    path, sha256 : str, optional
        The file it was read from and the SHA-256 of its bytes (None for a built-in set).

    Raises
    ------
    dropfoot.errors.ParameterSetError
        Listing every bad entry (:func:`entry_problems`).
    """

    name: str
    entries: tuple[Entry, ...] = ()
    description: str = ""
    controller: str | None = None
    placeholder: str = ""
    path: str | None = field(default=None, compare=False)
    sha256: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "entries", tuple(self.entries))
        problems = entry_problems(self.entries, self.controller)
        if self.controller is not None and self.controller not in CONTROLLERS:
            problems.insert(0, f"unknown controller '{self.controller}' "
                               f"(known: {', '.join(CONTROLLERS)})")
        if problems:
            raise ParameterSetError(self.source, problems)

    @property
    def source(self) -> str:
        """How messages name the set: its file, or its name."""
        return f"'{self.path}'" if self.path else f"'{self.name}'"

    def values(self, component: str) -> dict[str, float]:
        """``{name: value}`` of one component (empty when the set names none of it)."""
        return {e.name: e.value for e in self.entries if e.component == component}

    def overrides(self) -> dict[str, dict[str, float]]:
        """``{component: {name: value}}`` of every entry."""
        found: dict[str, dict[str, float]] = {}
        for e in self.entries:
            found.setdefault(e.component, {})[e.name] = e.value
        return found

    def entry(self, component: str, name: str) -> Entry | None:
        """The entry of ``component.name``, or None."""
        return next((e for e in self.entries if e.component == component and e.name == name),
                    None)

    def with_entries(self, entries: Iterable[Entry], **changes) -> "ParameterSet":
        """A copy in which ``entries`` replace those of the same ``component.name`` (others
        are appended), with other fields changed as :func:`dataclasses.replace` does; a derived
        set is not the file it came from, so ``path`` and ``sha256`` are cleared unless given."""
        new = {e.qualified: e for e in entries}
        kept = tuple(new.pop(e.qualified, e) for e in self.entries)
        changes.setdefault("path", None)
        changes.setdefault("sha256", None)
        return replace(self, entries=kept + tuple(new.values()), **changes)

    def with_values(self, values: Mapping[str, Mapping[str, float]], provenance: str,
                    **changes) -> "ParameterSet":
        """A copy with ``values`` (``{component: {name: value}}``, in the tables' units), each
        with ``provenance``; other fields changed as in :meth:`with_entries` (pass
        ``controller=`` with the first controller values)."""
        controller = changes.get("controller", self.controller)
        entries = []
        for component, named in values.items():
            table = _table(component, controller) or ()
            units = {p.name: p.unit for p in table}
            for name, value in named.items():
                unit = units.get(name, "")  # unknown names are reported by the new set
                entries.append(Entry(component, name, float(value), unit, provenance))
        return self.with_entries(entries, **changes)

    def without_controller(self) -> "ParameterSet":
        """The same set without its ``controller.*`` values."""
        return replace(self, entries=tuple(e for e in self.entries if e.component != "controller"),
                       controller=None)

    def provenance(self) -> dict[str, str | None]:
        """What an output records of the set: name, file and its SHA-256 (None for a built-in
        set), description and the controller its controller values are for."""
        return {"name": self.name, "path": self.path, "sha256": self.sha256,
                "description": self.description, "controller": self.controller}


def _table_entries(component: str, table: Iterable[Parameter],
                   values: Mapping[str, float] | None = None,
                   provenance: Mapping[str, str] | None = None) -> list[Entry]:
    values, provenance = dict(values or {}), dict(provenance or {})
    return [Entry(component, p.name, float(values.get(p.name, p.default)), p.unit,
                  provenance.get(p.name, p.source)) for p in table
            if not (component == "controller" and p.name in BOUND_TO_GAIT)]


@functools.lru_cache(maxsize=None)
def physiological() -> ParameterSet:
    """The built-in set ``physiological``: every gait, muscle, PAM/valve and ankle parameter at
    its table default (literature values and stated assumptions), its source as provenance.

    It carries no controller values: each controller's own defaults (the paper's Table 3) stay
    the controller's.
    """
    entries = [e for component, table in PLANT_AND_GAIT.items()
               for e in _table_entries(component, table)]
    return ParameterSet("physiological", tuple(entries),
                        "literature values and stated assumptions: the defaults of "
                        "dropfoot/model/parameters.py, each with its source")


def controller_entries(controller: str, values: Mapping[str, float] | None = None,
                       provenance: Mapping[str, str] | None = None) -> list[Entry]:
    """Every own parameter of ``controller`` (not the gait timing it inherits) as entries:
    ``values`` where given, else the table default; ``provenance`` where given, else the
    table's source."""
    if controller not in CONTROLLERS:
        raise ParameterSetError(f"'{controller}'", [f"unknown controller '{controller}' "
                                                    f"(known: {', '.join(CONTROLLERS)})"])
    return _table_entries("controller", CONTROLLERS[controller], values, provenance)


def require_usable(params: ParameterSet) -> ParameterSet:
    """``params`` itself when it may be run.

    Raises
    ------
    dropfoot.errors.ParameterSetError
        For a placeholder, saying why and what to use instead.
    """
    if params.placeholder:
        raise ParameterSetError(params.source, [
            f"{params.placeholder}; run with 'physiological' or a parameter set file instead"])
    return params
