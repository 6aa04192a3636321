"""Random cases for the generated integrator's tests: parameters, states and inputs of any
subsystem, drawn by unit (tests/model/test_rk4_codegen.py and
tests/fmi/test_generated_integrator.py)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from dropfoot.model.backend import MATH
from dropfoot.model.subsystems import Subsystem

# Plausible values by unit: (low, high) of a sampled value, and the scale of a rate per second.
VALUES = {"us": (0.0, 300.0), "1": (0.0, 1.0), "1/s": (-2.0, 2.0), "rad": (-0.5, 0.3),
          "rad/s": (-3.0, 3.0), "N.m": (-5.0, 10.0)}
RATES = {"us": 1.2e4, "1": 40.0, "rad": 20.0, "rad/s": 200.0, "N.m": 400.0}


def random_parameters(sub: Subsystem, rng: np.random.Generator) -> SimpleNamespace:
    """Every parameter moved by up to ±30 % (zeros to a value in [0, 0.3]), within its range and
    the subsystem's consistency rules."""
    for _ in range(200):
        values = {}
        for par in sub.parameters:
            value = par.default * rng.uniform(0.7, 1.3) if par.default else rng.uniform(0, 0.3)
            values[par.name] = value if par.problem(value) is None else par.default
        p = SimpleNamespace(**values)
        if not sub.consistency(p, MATH):
            return p
    raise AssertionError(f"no consistent random parameters for {sub.name}")


def random_state(sub: Subsystem, p: SimpleNamespace, rng: np.random.Generator) -> list[float]:
    """A state near the states the FMU meets (the PAM's pressure inside its bounds)."""
    state = []
    for sig in sub.states:
        if sig.unit == "Pa":
            state.append(p.p_atm + rng.uniform(0.0, p.p_supply))
        else:
            low, high = VALUES.get(sig.unit, (-1.0, 1.0))
            state.append(float(rng.uniform(low, high)))
    return state


def random_inputs(sub: Subsystem, rng: np.random.Generator) -> tuple[list[float], list[float]]:
    """Inputs ``u0`` and rates ``du`` [unit/s]."""
    u0 = [float(rng.uniform(*VALUES.get(s.unit, (-1.0, 1.0)))) for s in sub.inputs]
    du = [float(rng.uniform(-1, 1) * RATES.get(s.unit, 10.0)) for s in sub.inputs]
    return u0, du
