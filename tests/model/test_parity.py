"""Backend parity: every public equation and every subsystem agrees on MATH, NUMPY and casadi.

The functions are discovered from each ``dropfoot.model.equations.*`` module's ``__all__`` (and a
guard test checks that no public function is missing from ``__all__``), so a new equation cannot
skip this file: if its arguments have no sampler below, its parity case fails and says so.

Evaluation modes, all compared against the float (MATH) result at the same random points:

* NUMPY on 1-d arrays (all points at once) and on 0-d arrays (point by point);
* casadi: the variable arguments as ``SX`` symbols, a ``casadi.Function``, evaluated numerically,
  with ``p`` numeric; and once more with every parameter of the table symbolic too.

Functions without an ``ops`` argument (e.g. ``fatigue_rate``) get the same treatment: they must
work on casadi symbols as they are.
"""
from __future__ import annotations

import importlib
import inspect
import math
import pkgutil
import zlib
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

import dropfoot.model.equations as equations_pkg
from dropfoot.model.backend import MATH, NUMPY, casadi_ops
from dropfoot.model.parameters import ANKLE, MUSCLE, PAM_VALVE, make_params
from dropfoot.model.subsystems import SUBSYSTEMS

N_POINTS = 24
RTOL = 1e-12
"""Relative agreement demanded of every backend. All three evaluate the same expression tree in
IEEE double; differences come only from libm vs. casadi's elementary functions (~1 ulp) and from
casadi's re-association of the graph, far below 1e-12 relative. No function currently needs the
looser 1e-9 (see RTOL_OVERRIDES)."""

RTOL_OVERRIDES: dict[str, float] = {}
"""Per-case looser tolerance with the reason; empty: every case meets RTOL."""

ATOL_FACTOR = 1e-12
"""Absolute floor = ATOL_FACTOR * the largest |value| over the sample set of that output, so
that a result that is a small difference of large terms (strain near theta0, a net mass flow
near zero) is judged against the scale of its terms, not against its own near-zero value."""

DEG = math.pi / 180.0

# Parameter values at which the equations are compared: the defaults, except that the muscle's
# f_FL/f_FV weights are switched on (with the default 0 both factors are identically 1 and the
# parity test would not exercise them).
PARAMS = {
    "muscle": make_params(MUSCLE, {"fl_weight": 0.3, "fv_weight": 0.2, "fl_theta_opt": 0.1}),
    "pam_valve": make_params(PAM_VALVE),
    "ankle": make_params(ANKLE),
}
TABLES = {"muscle": MUSCLE, "pam_valve": PAM_VALVE, "ankle": ANKLE}

MODULE_TABLE = {
    "smooth": None,  # no parameters
    "muscle": "muscle",
    "pam": "pam_valve",
    "pneumatics": "pam_valve",
    "ankle": "ankle",
}
"""Which parameter table a module's ``p`` argument comes from. A new module must be added here;
until then its parity cases fail with a message saying so."""


def _uniform(lo, hi):
    return lambda rng, p, n: rng.uniform(lo, hi, n)


def _mix(*ranges):
    """Sample each ``(lo, hi)`` range in turn, so narrow regions (C1 corners, pressure-relief
    bands) get points too; a range may be a function ``p -> (lo, hi)``."""
    def sample(rng, p, n):
        bounds = [r(p) if callable(r) else r for r in ranges]
        return np.array([rng.uniform(*bounds[i % len(bounds)]) for i in range(n)])
    return sample


def _pressure_abs_sampler(rng, p, n):
    lo, hi = p.p_atm, p.p_atm + p.p_supply
    band = 1.5 * p.pressure_band
    return _mix((lo, hi), (lo, lo + band), (hi - band, hi))(rng, p, n)


_ZERO_TO_ONE_CORNERS = _mix((-0.5, 1.5), (0.0, 0.05), (1.0, 1.05))
"""x for smooth_*: whole range and the corners (width >= 0.05 below, so these are inside)."""

# Physically valid sampling ranges, by argument name (equations) or signal name (subsystems).
SAMPLERS = {
    # smooth.*
    "x": _ZERO_TO_ONE_CORNERS,
    "width": _uniform(0.05, 0.4),
    "s": _mix((-0.3, 1.3), (0.0, 1.0)),
    # muscle.*
    "u": _mix((0.0, 300.0), (50.0, 55.0), (250.0, 255.0)),  # whole range, IRC corners
    "pulse_width": _mix((0.0, 300.0), (50.0, 55.0), (250.0, 255.0)),
    "fitness": lambda rng, p, n: rng.uniform(p.f_min, 1.0, n),
    "w": _uniform(0.0, 1.0),
    "w_f": _uniform(0.0, 1.0),
    "a": _uniform(0.0, 1.0),
    "activation": _uniform(0.0, 1.0),
    "a_rate": _uniform(-5.0, 5.0),
    "activation_rate": _uniform(-5.0, 5.0),
    # ankle angle and velocity (shared)
    "theta": _uniform(-40.0 * DEG, 40.0 * DEG),
    "theta_dot": _mix((-10.0, 10.0), (-0.1, 0.1)),  # and inside the tanh regularisation
    # pam.*
    "eps": _mix((-0.05, 0.28), (0.28, 0.35)),  # and beyond eps_max ~ 0.29, to reach the clamp
    "pressure": lambda rng, p, n: rng.uniform(0.0, p.p_supply, n),
    "z_dot": _mix((-1.0, 1.0), (-0.005, 0.005)),  # and inside the tanh regularisation
    # pneumatics.*
    "z": _uniform(0.0, 0.06),
    "u_inflate": _uniform(0.0, 1.0),
    "u_exhaust": _uniform(0.0, 1.0),
    "p_abs": _pressure_abs_sampler,
    "pressure_abs": _pressure_abs_sampler,
    # duty commands slightly outside [0, 1] are valid inputs: the subsystem clips them
    "valve_inflate": _uniform(-0.1, 1.1),
    "valve_exhaust": _uniform(-0.1, 1.1),
    # ankle.*
    "torque_applied": _uniform(-10.0, 10.0),
    "torque_fes": _uniform(0.0, 20.0),
    "torque_pam": _uniform(0.0, 20.0),
    "torque_ext": _uniform(-10.0, 10.0),
    "contact_angle": _uniform(-30.0 * DEG, 20.0 * DEG),
    "contact_rate": _uniform(-3.0, 3.0),
    "contact_stiffness": _mix((0.0, 400.0), (0.0, 0.0)),  # and zero: the foot in the air
    "contact_damping": _mix((0.0, 5.0), (0.0, 0.0)),
}


# ------------------------------------------------------------------------------ discovery
def _equation_modules():
    return [importlib.import_module(f"{equations_pkg.__name__}.{m.name}")
            for m in pkgutil.iter_modules(equations_pkg.__path__)]


def _equation_cases():
    cases = []
    for module in _equation_modules():
        short = module.__name__.rsplit(".", 1)[-1]
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if inspect.isfunction(obj):
                cases.append(pytest.param(short, name, id=f"{short}.{name}"))
    return cases


EQUATION_CASES = _equation_cases()
SUBSYSTEM_CASES = [pytest.param(s, kind, id=f"{s}.{kind}")
                   for s in SUBSYSTEMS for kind in ("derivatives", "output")]


def _function(module_short, name):
    module = importlib.import_module(f"{equations_pkg.__name__}.{module_short}")
    return getattr(module, name)


def _split_signature(func):
    """Names of the variable arguments; whether ``p`` and ``ops`` are taken."""
    names = list(inspect.signature(func).parameters)
    takes_ops = bool(names) and names[-1] == "ops"
    assert "ops" not in names[:-1], f"{func.__qualname__}: ops must be the last argument"
    takes_p = "p" in names
    variables = [n for n in names if n not in ("p", "ops")]
    return variables, takes_p, takes_ops


class _Case:
    """One equation with its parameters, a caller for any backend and the sample points."""

    def __init__(self, module_short, name):
        assert module_short in MODULE_TABLE, (
            f"module dropfoot.model.equations.{module_short} has no entry in MODULE_TABLE of "
            f"tests/model/test_parity.py: say which parameter table its functions read")
        self.func = _function(module_short, name)
        self.variables, self.takes_p, self.takes_ops = _split_signature(self.func)
        self.table = MODULE_TABLE[module_short]
        self.p = PARAMS[self.table] if self.table else SimpleNamespace()
        missing = [v for v in self.variables if v not in SAMPLERS]
        assert not missing, (f"{module_short}.{name}: no sampler for argument(s) {missing} in "
                             f"tests/model/test_parity.py SAMPLERS; add a physically valid range")
        rng = np.random.default_rng(zlib.crc32(f"{module_short}.{name}".encode()))
        self.points = [SAMPLERS[v](rng, self.p, N_POINTS) for v in self.variables]

    def call(self, args, p, ops):
        extra = ([p] if self.takes_p else []) + ([ops] if self.takes_ops else [])
        return self.func(*args, *extra)


def _assert_close(got, ref, what, rtol):
    got = np.asarray(got, dtype=float).reshape(np.shape(ref))
    ref = np.asarray(ref, dtype=float)
    assert np.all(np.isfinite(ref)), f"{what}: reference has non-finite values {ref}"
    atol = ATOL_FACTOR * max(float(np.max(np.abs(ref))), np.finfo(float).tiny)
    np.testing.assert_allclose(got, ref, rtol=rtol, atol=atol, err_msg=what)


def _math_reference(case):
    """MATH result at each sample point (floats in, a float out)."""
    n = N_POINTS if case.variables else 1
    out = []
    for i in range(n):
        value = case.call([float(col[i]) for col in case.points], case.p, MATH)
        assert isinstance(value, float), f"MATH result is {type(value).__name__}, not float"
        out.append(value)
    return np.array(out)


def _casadi_eval(case, p, param_syms, param_vals):
    """Evaluate ``case`` via a casadi.Function of SX symbols at every sample point."""
    syms = [ca.SX.sym(v) for v in case.variables]
    expr = case.call(syms, p, casadi_ops())
    fun = ca.Function("f", syms + param_syms, [ca.SX(expr)])
    n = N_POINTS if case.variables else 1
    return np.array([float(fun.call([*[col[i] for col in case.points], *param_vals])[0])
                     for i in range(n)])


def _symbolic_params(table_key):
    names = [par.name for par in TABLES[table_key]]
    syms = [ca.SX.sym(n) for n in names]
    p_sym = make_params(TABLES[table_key], dict(zip(names, syms)), check=False)
    values = [getattr(PARAMS[table_key], n) for n in names]
    return p_sym, syms, values


# ------------------------------------------------------------------------------ guards
def test_every_public_function_is_in_all():
    """Each equation module has __all__ listing every public function it defines."""
    for module in _equation_modules():
        assert hasattr(module, "__all__"), f"{module.__name__} has no __all__"
        public = {n for n, o in vars(module).items()
                  if inspect.isfunction(o) and o.__module__ == module.__name__
                  and not n.startswith("_")}
        assert public <= set(module.__all__), f"{module.__name__}: not in __all__: " \
                                              f"{sorted(public - set(module.__all__))}"
        assert set(module.__all__) <= set(vars(module)), f"{module.__name__}: dangling __all__"


def test_discovery_finds_the_known_modules():
    """Discovery sees every equations module (guards against an empty parametrisation)."""
    found = {c.values[0] for c in EQUATION_CASES}
    assert {"smooth", "muscle", "pam", "pneumatics", "ankle"} <= found
    assert len(EQUATION_CASES) >= 25


# ------------------------------------------------------------------------------ equations
@pytest.mark.parametrize("module_short, name", EQUATION_CASES)
def test_equation_numpy_parity(module_short, name):
    """NUMPY on 1-d and 0-d arrays equals MATH on floats."""
    case = _Case(module_short, name)
    ref = _math_reference(case)
    rtol = RTOL_OVERRIDES.get(f"{module_short}.{name}", RTOL)
    vector = case.call([np.asarray(col) for col in case.points], case.p, NUMPY)
    _assert_close(np.broadcast_to(vector, ref.shape), ref, "numpy 1-d", rtol)
    n = N_POINTS if case.variables else 1
    scalar = [case.call([np.asarray(col[i]) for col in case.points], case.p, NUMPY)
              for i in range(n)]
    assert all(np.ndim(s) == 0 for s in scalar), "numpy 0-d inputs must give 0-d results"
    _assert_close(np.array(scalar, dtype=float), ref, "numpy 0-d", rtol)


@pytest.mark.parametrize("module_short, name", EQUATION_CASES)
def test_equation_casadi_parity(module_short, name):
    """casadi SX (variable arguments symbolic, p numeric) equals MATH on floats."""
    case = _Case(module_short, name)
    ref = _math_reference(case)
    got = _casadi_eval(case, case.p, [], [])
    _assert_close(got, ref, "casadi", RTOL_OVERRIDES.get(f"{module_short}.{name}", RTOL))


@pytest.mark.parametrize("module_short, name",
                         [c for c in EQUATION_CASES if MODULE_TABLE.get(c.values[0])])
def test_equation_casadi_symbolic_parameters(module_short, name):
    """casadi with every parameter of the table symbolic too equals MATH on floats."""
    case = _Case(module_short, name)
    if not case.takes_p:
        pytest.skip("takes no parameters")
    ref = _math_reference(case)
    p_sym, syms, values = _symbolic_params(case.table)
    got = _casadi_eval(case, p_sym, syms, values)
    _assert_close(got, ref, "casadi, symbolic p",
                  RTOL_OVERRIDES.get(f"{module_short}.{name}", RTOL))


# ------------------------------------------------------------------------------ subsystems
class _SubsystemCase:
    def __init__(self, sub_name, kind):
        self.sub = SUBSYSTEMS[sub_name]
        self.func = getattr(self.sub, kind)
        self.p = PARAMS[sub_name]
        self.table = sub_name
        names = [s.name for s in self.sub.states] + [s.name for s in self.sub.inputs]
        missing = [n for n in names if n not in SAMPLERS]
        assert not missing, f"{sub_name}: no sampler for signal(s) {missing}"
        rng = np.random.default_rng(zlib.crc32(f"{sub_name}.{kind}".encode()))
        self.n_x = len(self.sub.states)
        self.points = [SAMPLERS[n](rng, self.p, N_POINTS) for n in names]

    def call(self, values, p, ops):
        return list(self.func(list(values[:self.n_x]), list(values[self.n_x:]), p, ops))

    def reference(self):
        rows = [self.call([float(c[i]) for c in self.points], self.p, MATH)
                for i in range(N_POINTS)]
        return np.array(rows, dtype=float)  # (N_POINTS, n_out)

    def casadi(self, p, param_syms, param_vals):
        syms = [ca.SX.sym(f"v{i}") for i in range(len(self.points))]
        out = ca.vertcat(*[ca.SX(e) for e in self.call(syms, p, casadi_ops())])
        fun = ca.Function("f", syms + param_syms, [out])
        return np.array([np.array(fun.call([*[c[i] for c in self.points], *param_vals])[0])
                         .ravel() for i in range(N_POINTS)])


@pytest.mark.parametrize("sub_name, kind", SUBSYSTEM_CASES)
def test_subsystem_parity(sub_name, kind):
    """Subsystem derivatives/output agree on MATH, NUMPY (1-d, 0-d) and casadi (p numeric)."""
    case = _SubsystemCase(sub_name, kind)
    ref = case.reference()
    assert ref.shape[1] == len(case.sub.states if kind == "derivatives" else case.sub.outputs)
    vec = case.call([np.asarray(c) for c in case.points], case.p, NUMPY)
    got = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (N_POINTS,)) for v in vec], 1)
    for j in range(ref.shape[1]):
        _assert_close(got[:, j], ref[:, j], f"numpy 1-d, output {j}", RTOL)
    zero_d = np.array([[float(v) for v in case.call([np.asarray(c[i]) for c in case.points],
                                                    case.p, NUMPY)] for i in range(N_POINTS)])
    cas = case.casadi(case.p, [], [])
    for j in range(ref.shape[1]):
        _assert_close(zero_d[:, j], ref[:, j], f"numpy 0-d, output {j}", RTOL)
        _assert_close(cas[:, j], ref[:, j], f"casadi, output {j}", RTOL)


@pytest.mark.parametrize("sub_name, kind", SUBSYSTEM_CASES)
def test_subsystem_casadi_symbolic_parameters(sub_name, kind):
    """Subsystem derivatives/output with all parameters symbolic equal MATH on floats."""
    case = _SubsystemCase(sub_name, kind)
    ref = case.reference()
    p_sym, syms, values = _symbolic_params(case.table)
    cas = case.casadi(p_sym, syms, values)
    for j in range(ref.shape[1]):
        _assert_close(cas[:, j], ref[:, j], f"casadi symbolic p, output {j}", RTOL)
