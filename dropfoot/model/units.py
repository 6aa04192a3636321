"""Unit definitions declared in every modelDescription.xml (pythonfmu has no unit field).

Each entry maps the unit string used in the parameter and signal tables to its SI base-unit
exponents, an optional factor to SI (for ``us``), and the display units offered to FMI tools.
``kg/(s.Pa0.5)`` has half-integer exponents, which FMI's integer ``BaseUnit`` cannot express: it is
declared by name only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["UnitDef", "UNITS", "unit_def"]


@dataclass(frozen=True)
class UnitDef:
    """An FMI unit: SI exponents, factor to SI and display units ``{name: (factor, offset)}``."""

    exponents: dict[str, int] | None
    factor: float = 1.0
    display: dict[str, tuple[float, float]] = field(default_factory=dict)


_DEG = 180.0 / math.pi
_RAD_PER_DEG = math.pi / 180.0

UNITS: dict[str, UnitDef] = {
    "1": UnitDef({}),
    "rad": UnitDef({"rad": 1}, display={"deg": (_DEG, 0.0)}),
    "rad/s": UnitDef({"rad": 1, "s": -1}, display={"deg/s": (_DEG, 0.0)}),
    "1/rad": UnitDef({"rad": -1}),
    "1/s": UnitDef({"s": -1}),
    "s": UnitDef({"s": 1}, display={"ms": (1e3, 0.0)}),
    "us": UnitDef({"s": 1}, factor=1e-6),
    "m": UnitDef({"m": 1}, display={"mm": (1e3, 0.0), "cm": (1e2, 0.0)}),
    "m/s": UnitDef({"m": 1, "s": -1}),
    "m/s2": UnitDef({"m": 1, "s": -2}),
    "m3": UnitDef({"m": 3}, display={"mL": (1e6, 0.0)}),
    "m3/m": UnitDef({"m": 2}),
    "kg": UnitDef({"kg": 1}),
    "kg.m2": UnitDef({"kg": 1, "m": 2}),
    "N": UnitDef({"kg": 1, "m": 1, "s": -2}),
    "N.m": UnitDef({"kg": 1, "m": 2, "s": -2}),
    "N.m.s/rad": UnitDef({"kg": 1, "m": 2, "s": -1, "rad": -1},
                         display={"N.m.s/deg": (_RAD_PER_DEG, 0.0)}),
    "Pa": UnitDef({"kg": 1, "m": -1, "s": -2}, display={"kPa": (1e-3, 0.0), "bar": (1e-5, 0.0)}),
    "K": UnitDef({"K": 1}, display={"degC": (1.0, -273.15)}),
    "J/(kg.K)": UnitDef({"m": 2, "s": -2, "K": -1}),
    "kg/(s.Pa0.5)": UnitDef(None),
    "kg/(s.Pa)": UnitDef({"m": 1, "s": 1}),  # kg / (s * kg m^-1 s^-2): the linear exhaust law
    "N.m/rad": UnitDef({"kg": 1, "m": 2, "s": -2, "rad": -1},
                       display={"N.m/deg": (_RAD_PER_DEG, 0.0)}),
    # PID gains in the paper's units: pulse width in us per degree of tracking error.
    "us/deg": UnitDef({"s": 1, "rad": -1}, factor=1e-6 / _RAD_PER_DEG),
    "us/(deg.s)": UnitDef({"rad": -1}, factor=1e-6 / _RAD_PER_DEG),
    "us.s/deg": UnitDef({"s": 2, "rad": -1}, factor=1e-6 / _RAD_PER_DEG),
}


def unit_def(unit: str) -> UnitDef:
    """Look up a unit; raises ``KeyError`` naming the unit if it is not declared here."""
    try:
        return UNITS[unit]
    except KeyError:
        raise KeyError(f"unit '{unit}' is not declared in dropfoot.model.units.UNITS") from None
