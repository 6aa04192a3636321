"""The interface of one FMU as the master sees it: variables, value references, causality, units.

Read from the ``modelDescription.xml`` inside the ``.fmu`` with :func:`fmpy.read_model_description`,
without extracting or instantiating anything, so the wiring can be checked first.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Variable", "Interface", "read_interface"]


@dataclass(frozen=True)
class Variable:
    """One FMI variable: name, value reference, causality, variability, type and unit."""

    name: str
    value_reference: int
    causality: str
    variability: str
    type: str
    unit: str | None = None


@dataclass
class Interface:
    """What the master needs to know about one FMU before loading it.

    Attributes
    ----------
    path
        The ``.fmu`` file.
    guid, model_identifier
        From the model description (needed to instantiate the co-simulation slave).
    variables
        Every model variable by name.
    base_units
        ``{unit: {"kg": 1, "m": 2, ...}}`` for the units declared with a ``BaseUnit``.
    dependencies
        ``{output: inputs it depends on directly}`` from ``ModelStructure/Outputs``; an output
        whose ``dependencies`` attribute is absent depends on every input (FMI 2.0 default).
    """

    path: Path
    guid: str
    model_identifier: str
    variables: dict[str, Variable]
    base_units: dict[str, dict[str, float]] = field(default_factory=dict)
    dependencies: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def direct_inputs(self, output: str) -> tuple[str, ...]:
        """Inputs that ``output`` depends on directly (all inputs when undeclared)."""
        if output in self.dependencies:
            return self.dependencies[output]
        return tuple(v.name for v in self.of_causality("input"))

    def of_causality(self, causality: str) -> list[Variable]:
        """Variables with the given causality, in model-description order."""
        return [v for v in self.variables.values() if v.causality == causality]


_BASE_UNIT_FIELDS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor", "offset")


def _base_units(md) -> dict[str, dict[str, float]]:
    units = {}
    for unit in md.unitDefinitions:
        base = unit.baseUnit
        if base is None:
            continue
        units[unit.name] = {k: getattr(base, k) for k in _BASE_UNIT_FIELDS}
    return units


def _unit(variable) -> str | None:
    """The variable's unit, or its declared type's unit when it inherits one."""
    if variable.unit:
        return variable.unit
    declared = variable.declaredType
    return getattr(declared, "unit", None) or None


def read_interface(path: Path | str) -> Interface:
    """Read an FMU's interface from its model description.

    Parameters
    ----------
    path
        A co-simulation ``.fmu``.

    Returns
    -------
    Interface

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the model description cannot be read or the FMU has no co-simulation interface.
    """
    from fmpy import read_model_description

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such FMU file: {path}")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises bare Exceptions for unreadable archives and XML
        raise ValueError(f"cannot read the model description of {path}: {exc}") from exc
    if md.coSimulation is None:
        raise ValueError(f"{path} has no co-simulation interface (model exchange only)")
    variables = {v.name: Variable(v.name, v.valueReference, v.causality, v.variability, v.type,
                                  _unit(v))
                 for v in md.modelVariables}
    inputs = {v.name for v in md.modelVariables if v.causality == "input"}
    dependencies = {u.variable.name: tuple(d.name for d in u.dependencies if d.name in inputs)
                    for u in md.outputs if u.dependencies is not None}
    return Interface(path, md.guid, md.coSimulation.modelIdentifier, variables, _base_units(md),
                     dependencies)
