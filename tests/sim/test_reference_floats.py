"""The reference's right-hand side hands the MATH equations plain floats, with the same results.

scipy passes the state as an array; indexing it gives numpy scalars, which the equations
evaluated before at a higher cost per operation. ``dropfoot.sim.reference`` now converts the
state once per evaluation. The runs below feed the equations numpy scalars again (the solver's
state wrapped as an array of them) and compare, double for double.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.integrate import solve_ivp

import dropfoot.sim.reference as reference
from dropfoot.model.plant import CoupledPlant
from dropfoot.model.subsystems import MUSCLE_SUBSYSTEM
from dropfoot.sim.closed_loop import reference_closed_loop


def _numpy_scalar_solver(fun, t_span, y0, **kwargs):
    """solve_ivp whose right-hand side gets the state as numpy float64 scalars, as it did
    before the conversion (an object array keeps them: its tolist() returns them unchanged)."""
    return solve_ivp(lambda t, y: fun(t, np.array(list(y), dtype=object)), t_span, y0, **kwargs)


def _spy_on_plant(monkeypatch) -> set[type]:
    """Record the types of the state elements that reach the coupled plant's equations."""
    seen: set[type] = set()
    original = CoupledPlant.derivatives

    def derivatives(self, y, commands):
        seen.update(type(v) for v in y)
        return original(self, y, commands)

    monkeypatch.setattr(CoupledPlant, "derivatives", derivatives)
    return seen


def _bits(result) -> dict[str, np.ndarray]:
    return {name: np.asarray(values, dtype=np.float64).view(np.uint64)
            for name, values in result.signals.items()}


def test_the_closed_loop_is_the_same_on_floats_and_on_numpy_scalars(monkeypatch):
    """0.8 hybrid gait cycles (stance with ground contact, FES and PAM in swing): every signal
    is bit for bit that of the run whose equations get numpy scalars; the default run's
    equations see only floats."""
    seen = _spy_on_plant(monkeypatch)
    floats = reference_closed_loop("hybrid", 0.8)
    assert seen == {float}
    seen.clear()
    monkeypatch.setattr(reference, "solve_ivp", _numpy_scalar_solver)
    scalars = reference_closed_loop("hybrid", 0.8)
    assert seen == {np.float64}  # the comparison run did take the numpy path
    assert np.array_equal(floats.time, scalars.time)
    expected = _bits(scalars)
    assert list(_bits(floats)) == list(expected)
    for name, bits in _bits(floats).items():
        assert np.array_equal(bits, expected[name]), name


def test_one_subsystem_alone_gets_floats_and_the_same_results(monkeypatch):
    """simulate_subsystem goes through the same conversion: the muscle under a stimulation
    step, with the state's element types recorded."""
    seen: set[type] = set()

    def derivatives(x, u, p, ops):
        seen.update(type(v) for v in x)
        return MUSCLE_SUBSYSTEM.derivatives(x, u, p, ops)

    muscle = dataclasses.replace(MUSCLE_SUBSYSTEM, derivatives=derivatives)
    times = np.linspace(0.0, 0.2, 9)
    inputs = [[0.0 if t < 0.05 else 250.0, 0.0, 0.0] for t in times[:-1]]
    plain = reference.simulate_subsystem(muscle, times, inputs, rtol=1e-8, atol=1e-8)
    assert seen == {float}
    seen.clear()
    monkeypatch.setattr(reference, "solve_ivp", _numpy_scalar_solver)
    scalars = reference.simulate_subsystem(muscle, times, inputs, rtol=1e-8, atol=1e-8)
    assert seen == {np.float64}
    expected = _bits(scalars)
    assert list(_bits(plain)) == list(expected)
    for name, bits in _bits(plain).items():
        assert np.array_equal(bits, expected[name]), name
