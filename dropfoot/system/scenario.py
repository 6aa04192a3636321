"""One :class:`Scenario`: what is simulated, validated once.

A scenario is the orthosis a run wires (which controller, the parameter set it starts from and
the overrides of every component on top of it) and how many gait cycles it walks. It is checked
when it is made, against the parameter tables (names, units, ranges) and the consistency rules
of each component (:func:`~dropfoot.system.parameter_checks.validate_parameters` is the one
check), and the gait timing is bound once: the controller's ``cycle_period`` and ``t_swing`` are
the gait's, never set twice.

Precedence: an override (``--set``, ``parameters=``) beats the parameter set (``--params``,
``params=``), which beats the table defaults.

Engines take a scenario plus their own numerical settings (macro step, algorithm), so that the
same scenario runs on the co-simulation, the monolithic reference and, later, the compiled
engine.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

from dropfoot.control.laws import CONTROLLER_NAMES
from dropfoot.errors import ParameterSetError, SettingsError
from dropfoot.model.parameter_sets import PLANT_AND_GAIT, ParameterSet, physiological
from dropfoot.model.parameters import BOUND_TO_GAIT, CONTROLLERS, GAIT, make_params
from dropfoot.system.parameter_checks import validate_parameters
from dropfoot.system.parameter_files import ParamsSpec, load_parameter_set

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


def _defaults(component: str, controller: str | None) -> dict[str, float]:
    """The table defaults of ``component`` (the controller's: those of ``controller``)."""
    table = CONTROLLERS.get(controller or "", ()) if component == "controller" \
        else PLANT_AND_GAIT[component]
    return {p.name: p.default for p in table}


def _effective(params: ParameterSet, explicit: Mapping[str, Mapping[str, float]],
               controller: str | None) -> dict[str, dict[str, float]]:
    """The set's values that differ from the table defaults (the FMUs' start values), then the
    explicit overrides on top: what the engines bind."""
    merged: dict[str, dict[str, float]] = {}
    for component, values in params.overrides().items():
        defaults = _defaults(component, controller)
        for name, value in values.items():
            if defaults.get(name) != value:
                merged.setdefault(component, {})[name] = value
    for component, given in explicit.items():
        merged.setdefault(component, {}).update(given)
    return merged


def _check_controller(params: ParameterSet, controller: str) -> None:
    """A set's controller values are for its controller only: refuse them for another."""
    if params.values("controller") and params.controller != controller:
        raise ParameterSetError(params.source, [
            f"its controller values are for '{params.controller}', not for the scenario's "
            f"controller '{controller}': run '{params.controller}', or a set without "
            f"controller values"])


@dataclass(frozen=True)
class Scenario:
    """The orthosis to simulate: controller, parameter set, overrides and gait cycles.

    Parameters
    ----------
    controller : str
        ``"hybrid"``, ``"fes"``, ``"pam"``, ``"none"`` (our controllers, the paper's Table 3
        settings) or the path of any FMU that honours the controller interface.
    parameters : mapping
        ``{component: {parameter: value}}`` overrides in SI units, components among
        :data:`COMPONENTS` (``dropfoot params`` lists every parameter); they beat ``params``.
    cycles : int
        Gait cycles to walk (a positive whole number).
    params : ParameterSet, str or path
        The parameter set the scenario starts from: ``"physiological"`` (the default: the
        table defaults), ``"paper-fit"``, a :class:`~dropfoot.model.parameter_sets.ParameterSet`
        or the path of an ``.ssv`` file (read once, here). A set with controller values must be
        for this controller.

    Raises
    ------
    dropfoot.errors.ParameterError
        Every unknown name, out-of-range value and inconsistency, each naming its component.
    dropfoot.errors.ParameterSetError
        A set that cannot be read or used (a subclass of ParameterError).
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
    >>> s.params.name
    'physiological'
    """

    controller: str = "hybrid"
    parameters: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    cycles: int = 60
    params: ParamsSpec = "physiological"
    _values: Mapping[str, Mapping[str, float]] = field(
        init=False, repr=False, compare=False, default_factory=dict)
    """What :meth:`overrides` returns: computed once, read by every engine and view."""

    def __post_init__(self) -> None:
        cycles = self.cycles
        if isinstance(cycles, bool) or not isinstance(cycles, int) or cycles < 1:
            raise SettingsError(f"cycles must be a positive whole number, got {cycles!r}")
        unknown = sorted(set(self.parameters) - set(COMPONENTS))
        if unknown:
            raise SettingsError(f"unknown component(s) {', '.join(unknown)} "
                                f"(known: {', '.join(COMPONENTS)})")
        params = load_parameter_set(self.params)
        _check_controller(params, self.controller)
        object.__setattr__(self, "params", params)
        object.__setattr__(self, "parameters", _frozen(self.parameters))
        object.__setattr__(self, "_values", _frozen(
            _effective(params, self.parameters, self.controller_name)))
        validate_parameters(self.overrides(), self.controller_name)

    @property
    def parameter_set(self) -> ParameterSet:
        """The parameter set, resolved (``params`` as given may be a name or a path)."""
        assert isinstance(self.params, ParameterSet)  # resolved in __post_init__
        return self.params

    def _key(self) -> tuple:
        items = tuple(sorted((c, tuple(sorted(v.items()))) for c, v in self.parameters.items()))
        return (self.controller, items, self.cycles, self.params)

    def __hash__(self) -> int:  # the overrides are read-only mappings, hashed by their items
        return hash(self._key())

    def __repr__(self) -> str:
        explicit = {c: dict(v) for c, v in self.parameters.items()}
        return (f"Scenario({self.controller!r}, {explicit!r}, cycles={self.cycles}, "
                f"params={self.parameter_set.name!r})")

    def __reduce__(self):  # picklable (for the executors' worker processes), re-validated
        # the built-in default travels by name: a task is then no larger than before sets
        params = "physiological" if self.params is physiological() else self.params
        return (type(self), (self.controller, {c: dict(v) for c, v in self.parameters.items()},
                             self.cycles, params))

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
        """Every value that differs from the FMUs' defaults, as plain nested dicts (what the
        engines and FMU bindings take): the parameter set's, then the overrides on top."""
        return {c: dict(v) for c, v in self._values.items()}

    def component(self, name: str) -> dict[str, float]:
        """The values of one component that differ from its defaults (empty when none)."""
        return self.overrides().get(name, {})

    def plant(self) -> dict[str, dict[str, float]]:
        """The values of the plant subsystems (muscle, pam_valve, ankle) that differ from their
        defaults."""
        return {c: v for c, v in self.overrides().items() if c in ("muscle", "pam_valve", "ankle")}

    @property
    def gait(self) -> Any:
        """The gait parameters (defaults, set and overrides): ``cycle_period``, ``t_swing``..."""
        return make_params(GAIT, self.component("gait"))

    @property
    def controller_parameters(self) -> Any:
        """Our controller's parameters with the gait timing bound in; None for a foreign FMU."""
        if self.controller_name is None or self.controller_name not in CONTROLLERS:
            return None
        own = self.component("controller")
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
        merged = {c: dict(v) for c, v in self.parameters.items()}
        for component, values in components.items():
            merged.setdefault(component, {}).update(values)
        return replace(self, parameters=merged)

    def with_params(self, params: ParamsSpec) -> "Scenario":
        """A copy starting from another parameter set (the overrides kept on top)."""
        return replace(self, params=params)

    def with_cycles(self, cycles: int) -> "Scenario":
        """A copy walking ``cycles`` gait cycles."""
        return replace(self, cycles=cycles)

    @classmethod
    def from_assignments(cls, controller: str = "hybrid", items: Sequence[str] = (),
                         cycles: int = 60, params: ParamsSpec = "physiological") -> "Scenario":
        """A scenario from ``NAME=VALUE`` items as ``--set`` takes them."""
        return cls(controller, parse_assignments(items), cycles, params)
