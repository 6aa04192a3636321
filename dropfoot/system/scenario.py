"""One :class:`Scenario`: what is simulated, validated once.

A scenario is the orthosis a run wires (which controller, the parameter overrides of every
component) and how many gait cycles it walks. It is checked when it is made, against the
parameter tables (names, units, ranges) and the consistency rules of each component
(:func:`validate_parameters` is the one check), and the gait timing is
bound once: the controller's ``cycle_period`` and ``t_swing`` are the gait's, never set twice.

Engines take a scenario plus their own numerical settings (macro step, algorithm), so that the
same scenario runs on the co-simulation, the monolithic reference and, later, the compiled
engine.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Callable, Mapping, Sequence

from dropfoot.control.laws import CONTROLLER_NAMES, controller_consistency
from dropfoot.errors import SettingsError
from dropfoot.model.backend import MATH
from dropfoot.model.gait_environment import gait_consistency
from dropfoot.model.parameters import BOUND_TO_GAIT, CONTROLLERS, GAIT, ParameterError, make_params
from dropfoot.model.subsystems import SUBSYSTEMS

__all__ = ["Scenario", "COMPONENTS", "CONTROLLER_NAMES", "parse_assignments",
           "validate_parameters"]

COMPONENTS = ("gait", "controller", "muscle", "pam_valve", "ankle")
"""The components a parameter override may name (``component.parameter``)."""


def _frozen(parameters: Mapping[str, Mapping[str, float]]) -> Mapping[str, Mapping[str, float]]:
    return MappingProxyType({c: MappingProxyType({k: float(v) for k, v in values.items()})
                             for c, values in parameters.items() if values})


def parse_assignments(items: Sequence[str]) -> dict[str, dict[str, float]]:
    """``["gait.cycle_period=1.2", "controller.kp=20"]`` -> ``{component: {name: value}}``.

    Raises
    ------
    SettingsError
        Naming the bad item: not ``NAME=VALUE``, an unknown component, a value that is not a
        finite number.
    """
    parsed: dict[str, dict[str, float]] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise SettingsError(f"--set expects NAME=VALUE with NAME = component.parameter, "
                                f"got '{item}'")
        component, dot, parameter = name.partition(".")
        if not dot or not component or not parameter:
            raise SettingsError(f"--set '{item}': NAME must be component.parameter "
                                f"(components: {', '.join(COMPONENTS)})")
        if component not in COMPONENTS:
            raise SettingsError(f"--set '{item}': unknown component '{component}' "
                                f"(known: {', '.join(COMPONENTS)})")
        try:
            value = float(text)
        except ValueError:
            raise SettingsError(f"--set {name}: '{text.strip()}' is not a number") from None
        if not math.isfinite(value):
            raise SettingsError(f"--set {name}: '{text.strip()}' is not a finite number")
        parsed.setdefault(component, {})[parameter] = value
    return parsed


def _table_problems(component: str, table, values: Mapping[str, float],
                    consistency: Callable[[Any], list[str]] | None = None) -> list[str]:

    try:
        params = make_params(table, values)
    except ParameterError as exc:
        return [f"{component}: {p}" for p in exc.problems]
    return [f"{component}: {p}" for p in (consistency(params) if consistency else [])]


def validate_parameters(parameters: Mapping[str, Mapping[str, float]],
                        controller: str | None) -> None:
    """Check parameter overrides against the tables before anything is instantiated.

    Parameters
    ----------
    parameters
        ``{component: {parameter: value}}`` as from :func:`parse_assignments`.
    controller
        One of :data:`CONTROLLER_NAMES`, whose table checks ``controller.*``; None for a foreign
        controller FMU (its parameters are checked against its modelDescription by the master).

    Raises
    ------
    dropfoot.model.parameters.ParameterError
        Listing every unknown name, out-of-range value and inconsistency, each prefixed by its
        component; also for the periodic-gait requirement (``gait.triggered = 0``) and for
        ``controller.cycle_period``/``t_swing``, which are the gait's.
    """

    tables = {"gait": (GAIT, gait_consistency)}
    for name in ("muscle", "pam_valve", "ankle"):  # the checks the FMUs make at initialisation
        sub = SUBSYSTEMS[name]
        tables[name] = (sub.parameters, lambda p, sub=sub: sub.consistency(p, MATH))
    problems: list[str] = []
    for component, (table, consistency) in tables.items():
        problems += _table_problems(component, table, parameters.get(component, {}), consistency)
    own = dict(parameters.get("controller", {}))
    for bound in BOUND_TO_GAIT:
        if bound in own:
            problems.append(f"controller: parameter '{bound}' is bound to the gait's: set "
                            f"gait.{bound} instead")
            own.pop(bound)
    if controller in CONTROLLERS:  # its timing is the gait's, checked with the gait above
        problems += _table_problems("controller", CONTROLLERS[controller], own,
                                    controller_consistency)
    if parameters.get("gait", {}).get("triggered", 0.0) == 1.0:
        problems.append("gait: parameter 'triggered' = 1.0: the simulate command runs the "
                        "periodic gait only (triggered = 0)")
    if problems:
        raise ParameterError(list(dict.fromkeys(problems)))


@dataclass(frozen=True)
class Scenario:
    """The orthosis to simulate: controller, parameter overrides and number of gait cycles.

    Parameters
    ----------
    controller : str
        ``"hybrid"``, ``"fes"``, ``"pam"``, ``"none"`` (our controllers, the paper's Table 3
        settings) or the path of any FMU that honours the controller interface.
    parameters : mapping
        ``{component: {parameter: value}}`` overrides in SI units, components among
        :data:`COMPONENTS` (``dropfoot params`` lists every parameter).
    cycles : int
        Gait cycles to walk (a positive whole number).

    Raises
    ------
    dropfoot.errors.ParameterError
        Every unknown name, out-of-range value and inconsistency, each naming its component.
    dropfoot.errors.SettingsError
        A bad number of cycles or an unknown component.

    Examples
    --------
    >>> from dropfoot import Scenario
    >>> s = Scenario("hybrid", {"controller": {"kp": 20.0}}, cycles=2)
    >>> s.gait.cycle_period
    1.1
    >>> s.with_parameters(gait={"cycle_period": 1.2}).gait.cycle_period
    1.2
    """

    controller: str = "hybrid"
    parameters: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    cycles: int = 60

    def __post_init__(self) -> None:
        cycles = self.cycles
        if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
            raise SettingsError(f"cycles must be a positive whole number, got {cycles!r}")
        unknown = sorted(set(self.parameters) - set(COMPONENTS))
        if unknown:
            raise SettingsError(f"unknown component(s) {', '.join(unknown)} "
                                f"(known: {', '.join(COMPONENTS)})")
        object.__setattr__(self, "parameters", _frozen(self.parameters))
        validate_parameters(self.overrides(), self.controller_name)

    def _key(self) -> tuple:
        items = tuple(sorted((c, tuple(sorted(v.items()))) for c, v in self.parameters.items()))
        return (self.controller, items, self.cycles)

    def __hash__(self) -> int:  # the overrides are read-only mappings, hashed by their items
        return hash(self._key())

    def __repr__(self) -> str:
        return f"Scenario({self.controller!r}, {self.overrides()!r}, cycles={self.cycles})"

    def __reduce__(self):  # picklable (for the executors' worker processes), re-validated
        return (type(self), (self.controller, self.overrides(), self.cycles))

    # ---------------------------------------------------------------------------- views
    @property
    def controller_name(self) -> str | None:
        """Our controller's name, or None for a third party's FMU."""
        return self.controller if self.controller in CONTROLLER_NAMES else None

    @property
    def controller_path(self) -> Path | None:
        """The controller FMU given as a path, or None for one of ours."""
        return None if self.controller_name else Path(self.controller).expanduser()

    def overrides(self) -> dict[str, dict[str, float]]:
        """The overrides as plain nested dicts (what the engines and FMU bindings take)."""
        return {c: dict(values) for c, values in self.parameters.items()}

    def component(self, name: str) -> dict[str, float]:
        """The overrides of one component (empty when none)."""
        return dict(self.parameters.get(name, {}))

    def plant(self) -> dict[str, dict[str, float]]:
        """The overrides of the plant subsystems (muscle, pam_valve, ankle) only."""
        return {c: dict(v) for c, v in self.parameters.items()
                if c in ("muscle", "pam_valve", "ankle")}

    @property
    def gait(self) -> Any:
        """The gait parameters (defaults with the overrides): ``cycle_period``, ``t_swing``..."""
        return make_params(GAIT, self.parameters.get("gait"))

    @property
    def controller_parameters(self) -> Any:
        """Our controller's parameters with the gait timing bound in; None for a foreign FMU."""
        if self.controller_name is None or self.controller_name not in CONTROLLERS:
            return None
        own = dict(self.parameters.get("controller", {}))
        gait = self.gait
        own.update({name: getattr(gait, name) for name in BOUND_TO_GAIT})
        return make_params(CONTROLLERS[self.controller_name], own)

    @property
    def duration(self) -> float:
        """Simulated time [s]: ``cycles * gait.cycle_period``."""
        return self.cycles * self.gait.cycle_period

    # -------------------------------------------------------------------------- changes
    def with_parameters(self, **components: Mapping[str, float]) -> "Scenario":
        """A copy with more overrides, e.g. ``with_parameters(controller={"kp": 20})``;
        validated again."""
        merged = self.overrides()
        for component, values in components.items():
            merged.setdefault(component, {}).update(values)
        return replace(self, parameters=merged)

    def with_cycles(self, cycles: int) -> "Scenario":
        """A copy walking ``cycles`` gait cycles."""
        return replace(self, cycles=cycles)

    @classmethod
    def from_assignments(cls, controller: str = "hybrid", items: Sequence[str] = (),
                         cycles: int = 60) -> "Scenario":
        """A scenario from ``NAME=VALUE`` items as ``--set`` takes them."""
        return cls(controller, parse_assignments(items), cycles)
