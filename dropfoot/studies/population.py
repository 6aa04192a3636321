"""Virtual patients: the distributions of the patient parameters (each with its source) and
seeded sampling of a cohort (see :mod:`dropfoot.studies.cohort` for what is done with them)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Mapping

import numpy as np
import pandas as pd

from dropfoot.model.parameters import ANKLE, MUSCLE, Parameter

__all__ = ["Distribution", "DISTRIBUTIONS", "sample_patient", "patient_overrides",
           "sample_cohort", "distributions_table"]

_TABLES: dict[str, tuple[Parameter, ...]] = {"muscle": MUSCLE, "ankle": ANKLE}
Mode = Literal["set", "scale", "log_offset"]


@dataclass(frozen=True)
class Distribution:
    """How one patient property is sampled, what it sets, and where the numbers come from.

    Attributes
    ----------
    name
        Name of the sampled quantity (a column of the cohort tables).
    kind
        ``"normal"`` (``center + spread z``) or ``"lognormal"`` (``center exp(spread z)``,
        ``center`` the median, ``spread`` the sd of the logarithm).
    center, spread
        See ``kind``.
    unit
        Unit of the sampled quantity.
    targets
        ``(component, parameter, mode)`` set from the sample: ``"set"`` the value itself,
        ``"scale"`` the default times the value, ``"log_offset"`` the default plus ``ln(value)``
        (multiplies an ``exp(a ...)`` term of the passive moment by the value).
    source
        Where centre and spread come from, or ``"assumed: why"``.
    bounds
        Extra (assumed) bounds of the sampled quantity, intersected with the allowed ranges of
        the targets.
    """

    name: str
    kind: Literal["normal", "lognormal"]
    center: float
    spread: float
    unit: str
    targets: tuple[tuple[str, str, Mode], ...]
    source: str
    bounds: tuple[float, float] = (-math.inf, math.inf)

    def draw(self, z: float) -> float:
        """The unclipped sample for a standard normal deviate ``z``."""
        if self.kind == "normal":
            return self.center + self.spread * z
        return self.center * math.exp(self.spread * z)

    def interval(self) -> tuple[float, float]:
        """Closed interval the sample is clipped to: every target inside its allowed range."""
        lo, hi = self.bounds
        for component, name, mode in self.targets:
            p = _parameter(component, name)
            p_lo = math.nextafter(p.lower, math.inf) if p.lower_open else p.lower
            p_hi = math.nextafter(p.upper, -math.inf) if p.upper_open else p.upper
            if mode == "set":
                lo, hi = max(lo, p_lo), min(hi, p_hi)
            elif mode == "scale":  # default > 0 for every scaled parameter here
                lo, hi = max(lo, p_lo / p.default), min(hi, p_hi / p.default)
            else:  # log_offset: the value must be > 0, offsets of unbounded parameters
                lo = max(lo, math.nextafter(0.0, 1.0))
                if p.lower > -math.inf:
                    lo = max(lo, math.exp(p_lo - p.default))
                if p.upper < math.inf:
                    hi = min(hi, math.exp(p_hi - p.default))
        return lo, hi


def _parameter(component: str, name: str) -> Parameter:
    return next(p for p in _TABLES[component] if p.name == name)


_RF = "Riener & Fuhr 1998 default in pyomeca/cocofest [checked] (shared/data/PARAMETERS.md)"
_NO_SPREAD = ("no inter-subject spread found (PARAMETERS.md: Reid et al. 1993 numbers not "
              "found)")
DISTRIBUTIONS: tuple[Distribution, ...] = (
    Distribution(
        "f_min", "normal", 0.2, 0.05, "1", (("muscle", "f_min", "set"),),
        f"centre: {_RF}; spread assumed: {_NO_SPREAD}, sd 0.05 puts 95 % of patients in "
        f"0.1-0.3"),
    Distribution(
        "tau_fat", "lognormal", 30.0, 0.4, "s", (("muscle", "tau_fat", "set"),),
        f"median: {_RF}; spread assumed: {_NO_SPREAD}; log-sd 0.4 (95 % in 14-66 s) reaches "
        f"the faster fatigue that the paper's plateaus (0.51/0.45 within 60 cycles) imply "
        f"(PARAMETERS.md note); lognormal because a time constant is positive"),
    Distribution(
        "tau_rec", "lognormal", 50.0, 0.4, "s", (("muscle", "tau_rec", "set"),),
        f"median: {_RF}; spread assumed: {_NO_SPREAD}, log-sd 0.4 as tau_fat (95 % in "
        f"23-110 s)"),
    Distribution(
        "u_threshold", "normal", 60.0, 10.0, "us", (("muscle", "u_threshold", "set"),),
        "PARAMETERS.md: TA recruitment threshold about 40-80 us [assumed there]: mean at the "
        "middle of that range, +-2 sd at its ends (the model's default is 50 us)"),
    Distribution(
        "u_saturation", "normal", 250.0, 25.0, "us", (("muscle", "u_saturation", "set"),),
        "PARAMETERS.md: TA recruitment saturation about 200-300 us [assumed there]: mean at "
        "the middle of that range, +-2 sd at its ends"),
    Distribution(
        "passive_stiffness_scale", "lognormal", 1.0, 0.3, "1",
        (("ankle", "passive_a1", "log_offset"), ("ankle", "passive_a2", "log_offset")),
        "assumed: both exponential terms of the Riener & Edrich passive moment "
        "(exp(a1 - b1 theta) and exp(a2 + b2 theta)) times one factor per patient, i.e. a1 and "
        "a2 offset by ln(factor); no inter-subject data in PARAMETERS.md; log-sd 0.3 (95 % in "
        "x0.55-x1.8) as a plausible spread of passive ankle stiffness, bounded to x0.25-x4",
        bounds=(0.25, 4.0)),
    Distribution(
        "foot_scale", "lognormal", 1.0, 0.2, "1",
        (("ankle", "foot_mass", "scale"), ("ankle", "inertia", "scale")),
        "foot mass 0.0145 x body mass (Winter, [checked] in PARAMETERS.md), so it scales with "
        "body mass; body-mass spread assumed: log-sd 0.2 (about 80 +- 16 kg); inertia scaled by "
        "the same factor (same foot length and radius of gyration, Winter); bounded to x0.5-x2",
        bounds=(0.5, 2.0)),
)
"""The patient properties sampled, in drawing order (see the module docstring)."""
_U_SPAN_MARGIN = 1.0
"""Extra us kept between u_threshold and u_saturation beyond the muscle's 2 u_corner."""
def sample_patient(seed: int) -> dict[str, float]:
    """The sampled quantities of one patient (``{distribution name: value}``), clipped.

    Parameters
    ----------
    seed
        The patient's own seed (from :func:`dropfoot.studies.executor.seeds_for`).
    """
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(len(DISTRIBUTIONS))
    values = {}
    for d, zi in zip(DISTRIBUTIONS, z):
        lo, hi = d.interval()
        values[d.name] = float(min(max(d.draw(float(zi)), lo), hi))
    corner = _parameter("muscle", "u_corner").default
    sat = next(d for d in DISTRIBUTIONS if d.name == "u_saturation")
    needed = values["u_threshold"] + 2.0 * corner + _U_SPAN_MARGIN
    if values["u_saturation"] < needed:  # joint constraint of the muscle (see module doc)
        values["u_saturation"] = float(min(needed, sat.interval()[1]))
    return values


def patient_overrides(values: Mapping[str, float]) -> dict[str, dict[str, float]]:
    """Plant parameter overrides ``{component: {parameter: value}}`` of sampled quantities."""
    overrides: dict[str, dict[str, float]] = {}
    for d in DISTRIBUTIONS:
        v = values[d.name]
        for component, name, mode in d.targets:
            default = _parameter(component, name).default
            if mode == "set":
                x = v
            elif mode == "scale":
                x = default * v
            else:
                x = default + math.log(v)
            overrides.setdefault(component, {})[name] = float(x)
    return overrides


def sample_cohort(n: int, seed: int = 1) -> pd.DataFrame:
    """``n`` patients: ``patient``, ``seed``, the sampled quantities and every parameter they
    set (``muscle.f_min``, ``ankle.passive_a1``, ...).

    Raises
    ------
    ValueError
        ``n < 1`` or a negative seed.
    """
    from dropfoot.studies.executor import seeds_for

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"the number of patients must be a positive integer, got {n!r}")
    rows = []
    for i, s in enumerate(seeds_for(seed, int(n))):
        values = sample_patient(s)
        row = {"patient": i, "seed": str(s), **values}
        for component, params in patient_overrides(values).items():
            row.update({f"{component}.{k}": v for k, v in params.items()})
        rows.append(row)
    return pd.DataFrame(rows)


def distributions_table() -> pd.DataFrame:
    """:data:`DISTRIBUTIONS` as a table (what ``cohort_distributions.csv`` holds)."""
    rows = []
    for d in DISTRIBUTIONS:
        lo, hi = d.interval()
        rows.append({"name": d.name, "kind": d.kind, "center": d.center, "spread": d.spread,
                     "unit": d.unit, "clip_low": lo, "clip_high": hi,
                     "sets": "; ".join(f"{c}.{p} ({m})" for c, p, m in d.targets),
                     "source": d.source})
    return pd.DataFrame(rows)
