"""The generated RK4 integrator of the plant FMUs against the pure-Python path, on casadi's own
evaluator (no C compiler needed; the compiled library: tests/fmi/test_generated_integrator.py).

Both evaluate :func:`dropfoot.model.rk4.ramp_substep` in the same operation order, so the results
must be identical, not merely close: every case compares bit for bit, for every subsystem, held
and ramped inputs, random parameters, states and inputs.
"""
from __future__ import annotations

import dataclasses
import math
import zlib
from types import SimpleNamespace

import numpy as np
import pytest
from rk4_cases import random_inputs, random_parameters, random_state

from dropfoot.model.backend import MATH
from dropfoot.model.rk4 import GENERATED_CHUNK, generated_name, integrate
from dropfoot.model.rk4_codegen import INPUT_NAMES, integrator_function
from dropfoot.model.subsystems import SUBSYSTEMS, Subsystem

NAMES = list(SUBSYSTEMS)


def _vector(p: SimpleNamespace, sub: Subsystem) -> list[float]:
    return [getattr(p, par.name) for par in sub.parameters]


@pytest.fixture(scope="module")
def functions():
    return {name: integrator_function(sub) for name, sub in SUBSYSTEMS.items()}


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("held", [True, False], ids=["held", "ramped"])
def test_casadi_function_equals_the_python_path_bit_for_bit(functions, name, held):
    sub, function = SUBSYSTEMS[name], functions[name]
    rng = np.random.default_rng(zlib.crc32(f"{name} {held}".encode()))
    for case in range(12):
        p = random_parameters(sub, rng)
        x = random_state(sub, p, rng)
        u0, du = random_inputs(sub, rng)
        n = (1, 2, GENERATED_CHUNK)[case % 3]
        dt = float(rng.uniform(1e-4, 1e-3))
        python = integrate(sub, x, u0, None if held else du, p, dt, n)
        x1, tau1 = function(x, 0.0, u0, [0.0] * len(u0) if held else du, _vector(p, sub), dt, n)
        generated = [float(v) for v in np.asarray(x1).ravel()]
        assert generated == python, (case, np.subtract(generated, python))
        tau = 0.0
        for _ in range(n):
            tau += dt
        assert float(tau1) == tau  # accumulated as the Python loop does


@pytest.mark.parametrize("name", NAMES)
def test_a_call_takes_exactly_n_substeps_and_continues_from_tau0(functions, name):
    """n = 0 returns x0; two calls of 3 and 2 substeps (tau carried) equal one call of 5."""
    sub, function = SUBSYSTEMS[name], functions[name]
    rng = np.random.default_rng(7)
    p = random_parameters(sub, rng)
    x, (u0, du) = random_state(sub, p, rng), random_inputs(sub, rng)
    args = (u0, du, _vector(p, sub), 2e-4)
    x0, tau0 = function(x, 0.0, *args, 0)
    assert np.asarray(x0).ravel().tolist() == x and float(tau0) == 0.0
    half, tau = function(x, 0.0, *args, 3)
    whole, _ = function(x, 0.0, *args, 5)
    assert np.asarray(function(half, tau, *args, 2)[0]).tolist() == np.asarray(whole).tolist()


def test_the_pam_pressure_is_projected_in_the_generated_code_too(functions):
    """A state outside [p_atm, p_atm + p_supply] comes back on its bound, as in Python."""
    sub = SUBSYSTEMS["pam_valve"]
    p = random_parameters(sub, np.random.default_rng(3))
    u0 = [1.0, 0.0, 0.0, 0.0]
    for start in (p.p_atm - 5e4, p.p_atm + p.p_supply + 5e4):
        x1, _ = functions["pam_valve"]([start], 0.0, u0, [0.0] * 4, _vector(p, sub), 1e-6, 1)
        assert float(x1) == integrate(sub, [start], u0, None, p, 1e-6, 1)[0]
        assert p.p_atm <= float(x1) <= p.p_atm + p.p_supply


def test_interface_is_read_from_the_subsystem():
    """Sizes and names come from the Subsystem: any subsystem gets a fitting function."""
    for name, sub in SUBSYSTEMS.items():
        function = integrator_function(sub, chunk=2)
        assert function.name() == generated_name(sub) == f"dropfoot_{name}_rk4"
        assert function.name_in() == list(INPUT_NAMES)
        sizes = [function.size1_in(i) for i in range(function.n_in())]
        assert sizes == [len(sub.states), 1, len(sub.inputs), len(sub.inputs),
                         len(sub.parameters), 1, 1]
    with pytest.raises(ValueError):
        integrator_function(SUBSYSTEMS["ankle"], chunk=0)


def test_python_path_is_unchanged_by_the_refactor():
    """integrate() takes the steps the FMUs took before it moved to the model layer: a held
    step is rk4_step with the inputs fixed, a ramped one with u0 + du * (tau + stage offset)."""
    from dropfoot.model.parameters import make_params
    from dropfoot.model.rk4 import rk4_step

    sub = SUBSYSTEMS["muscle"]
    p = make_params(sub.parameters)
    x, u = [0.2, 0.1, 0.9], [180.0, 0.05, -0.3]
    expected = list(x)
    for _ in range(3):
        expected = rk4_step(lambda s: sub.derivatives(s, u, p, MATH), expected, 1e-3)
    assert integrate(sub, x, u, None, p, 1e-3, 3) == expected
    assert all(math.isfinite(v) for v in integrate(sub, x, u, [1.0, 0.0, 0.0], p, 1e-3, 3))


def test_casadi_rewrites_that_change_values_are_not_applied():
    """``l0 * (y / l0)`` is not ``y`` in floats (0.3 * (0.023 / 0.3) != 0.023): casadi simplifies
    it as the graph is built unless the code generation turns that off, which it does (the PAM's
    ``z_dot = l0 * strain_rate`` had the library and Python one ulp apart). A one-state
    subsystem whose derivative is that round trip gives Python's numbers, not those of ``y``, and
    the global casadi setting is left as it was."""
    import casadi as ca

    real = SUBSYSTEMS["pam_valve"]
    sub = dataclasses.replace(real, derivatives=lambda x, u, p, ops: [p.l0 * (u[2] / p.l0)],
                              project=lambda x, p, ops: list(x))
    p = SimpleNamespace(**{par.name: par.default for par in real.parameters})
    function = integrator_function(sub, chunk=1)
    assert ca.GlobalOptions.getSimplificationOnTheFly()
    u0 = [0.0, 0.0, 0.057, 0.0]
    python = integrate(sub, [0.0], u0, None, p, 1e-3, 1)[0]
    simplified = integrate(dataclasses.replace(sub, derivatives=lambda x, u, p, ops: [u[2]]),
                           [0.0], u0, None, p, 1e-3, 1)[0]
    assert python != simplified  # 5.6999999999999996e-05, 5.7e-05
    x1, _ = function([0.0], 0.0, u0, [0.0] * 4, _vector(p, sub), 1e-3, 1)
    assert float(x1) == python
