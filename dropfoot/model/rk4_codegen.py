"""C code for a plant FMU's RK4 substeps, generated from the subsystem's own equations.

:func:`integrator_function` evaluates :func:`dropfoot.model.rk4.ramp_substep` (the function the
FMUs' pure-Python path runs) on casadi symbols, for any
:class:`~dropfoot.model.subsystems.Subsystem`: its states, inputs and parameters are read from the
subsystem, and **every parameter is a symbolic input**, so one library serves every parameter
set. The result is the casadi Function::

    F(x0[n_x], tau0, u0[n_u], du[n_u], p[n_p], dt, n) -> (x1[n_x], tau1)

* ``x0``: state at the start (the subsystem's ``states`` order);
* ``tau0``: time since the start of the communication step at which the first substep starts
  (0 on a first call);
* ``u0``, ``du``: the inputs over the step are ``u0 + du·τ`` (``du = 0``: held);
* ``p``: the parameters, in the order of ``sub.parameters``;
* ``dt``: the substep length; ``n``: how many substeps to take, ``0 <= n <=`` :data:`CHUNK`
  (more: call again with ``x1``, ``tau1``);
* ``x1``: the state after ``n`` substeps, each projected (``sub.project``) as in Python;
  ``tau1 = tau0 + dt + ... + dt`` (``n`` additions, the accumulation the Python loop does).

The substep is an SX graph of exactly the Python path's floating-point operations, in its order: it
is built with casadi's on-the-fly simplification switched off (:func:`_exact_graph`). Some of those
rewrites change values: ``a * (b / a) -> b`` and ``(a + b) - a -> b`` are identities of real
numbers, not of floats, and the first one silently turned the PAM's ``z_dot = l0 ε̇`` with ``ε̇ =
(...) θ̇ / l0`` into ``(...) θ̇``, one rounding fewer than Python, so the library and the Python
path came apart in the last bit (found in a ramped step, tests/fmi/test_generated_integrator.py).
The MX function calls it :data:`CHUNK` times, each call inside a short-circuit ``if_else(k < n,
...)`` (a C ``if``): the code holds the substep once, and a skipped call costs a compare and a copy
of the state. That measured 0.54 µs per call of one ankle substep, against 0.65 µs with 16 calls and
1.3 µs with ``mapaccum`` (whose loop copies every input, ``p`` included, at every iteration).
:func:`compile_integrator` writes the C (``casadi.CodeGenerator``: plain C, the entry point ``int
fname(const double** arg, double** res, long long* iw, double* w, int mem)``) and compiles it
without floating-point contraction or fast-math, so that the compiler does not reassociate what the
Python path computes in order; the math functions are the C library's, which Python's :mod:`math`
calls too.

casadi is imported inside the functions only: the model layer needs only numpy.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterator

from dropfoot.model.backend import casadi_ops
from dropfoot.model.codegen import (
    cache_dir,
    compile_library,
    find_compiler,
    generate_source,
    source_key,
)
from dropfoot.model.rk4 import GENERATED_CHUNK, generated_name, ramp_substep
from dropfoot.model.subsystems import Subsystem

__all__ = ["CHUNK", "INPUT_NAMES", "OUTPUT_NAMES", "COMPILE_FLAGS",
           "integrator_function", "integrator_source", "compile_integrator"]

CHUNK = GENERATED_CHUNK
"""Most substeps one call takes (the run-time binding reads it from :mod:`dropfoot.model.rk4`)."""

INPUT_NAMES: tuple[str, ...] = ("x0", "tau0", "u0", "du", "p", "dt", "n")
OUTPUT_NAMES: tuple[str, ...] = ("x1", "tau1")

COMPILE_FLAGS: tuple[str, ...] = ("-O2", "-ffp-contract=off", "-fno-fast-math",
                                  "-fno-builtin-sin", "-fno-builtin-cos", "-shared", "-fPIC")
"""No fused multiply-add (an FMA rounds once where Python rounds twice; GCC contracts by default
where the target has FMA, e.g. aarch64 or ``-march=native``), no fast-math reassociation, and
``sin``/``cos`` of one angle left as two calls (GCC merges them into ``sincos``, which only some C
libraries compute exactly as ``sin`` and ``cos``; Python calls those two)."""


@contextmanager
def _exact_graph() -> Iterator[None]:
    """Build casadi SX expressions without on-the-fly simplification, restoring the setting after.

    casadi rewrites an expression as it is built (``casadi::SXElem::binary``): ``x * (y / x)``
    becomes ``y``, ``(x / 5) / 0.2`` becomes ``x``, ``(x + y) - x`` becomes ``y``, ... In floating
    point these change the result in the last bit, so the generated C would not compute what the
    Python path computes from the same equation. With the rewrites off, every operator the Python
    code applies is one node of the graph, in its order: the one definition of each equation is
    evaluated, not an algebraically equal one. (Only the code generation turns them off: the
    optimiser's and MPC's graphs keep them.)
    """
    import casadi as ca

    previous = ca.GlobalOptions.getSimplificationOnTheFly()
    ca.GlobalOptions.setSimplificationOnTheFly(False)
    try:
        yield
    finally:
        ca.GlobalOptions.setSimplificationOnTheFly(previous)


def _substep_function(sub: Subsystem) -> Any:
    """SX Function ``(z = [x; τ], u0, du, p, dt) -> [x1; τ + dt]``: one projected substep,
    built as the Python path's operations (:func:`_exact_graph`)."""
    with _exact_graph():
        return _build_substep_function(sub)


def _build_substep_function(sub: Subsystem) -> Any:
    import casadi as ca

    n_x, n_u = len(sub.states), len(sub.inputs)
    z = ca.SX.sym("z", n_x + 1)
    u0, du = ca.SX.sym("u0", n_u), ca.SX.sym("du", n_u)
    p = ca.SX.sym("p", len(sub.parameters))
    dt = ca.SX.sym("dt")
    params = SimpleNamespace(**{par.name: p[i] for i, par in enumerate(sub.parameters)})
    x, tau = [z[i] for i in range(n_x)], z[n_x]
    x1 = ramp_substep(sub, x, tau, [u0[i] for i in range(n_u)], [du[i] for i in range(n_u)],
                      params, dt, casadi_ops())
    return ca.Function(f"{generated_name(sub)}_substep", [z, u0, du, p, dt],
                       [ca.vertcat(*x1, tau + dt)])


def integrator_function(sub: Subsystem, chunk: int = CHUNK) -> Any:
    """The casadi Function ``F(x0, tau0, u0, du, p, dt, n) -> (x1, tau1)`` (module doc)."""
    import casadi as ca

    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    step = _substep_function(sub)
    n_x, n_u, n_p = len(sub.states), len(sub.inputs), len(sub.parameters)
    x0, tau0, n = ca.MX.sym("x0", n_x), ca.MX.sym("tau0"), ca.MX.sym("n")
    u0, du, p, dt = ca.MX.sym("u0", n_u), ca.MX.sym("du", n_u), ca.MX.sym("p", n_p), ca.MX.sym("dt")
    z = ca.vertcat(x0, tau0)
    # Substep k runs only while k < n: a short-circuit if_else (a C `if`) around a call of the
    # one substep function: the code holds the substep once, a skipped one costs a compare and a
    # copy of the state.
    for k in range(chunk):
        z = ca.if_else(k < n, step(z, u0, du, p, dt), z, True)
    return ca.Function(generated_name(sub), [x0, tau0, u0, du, p, dt, n],
                       [z[:n_x], z[n_x]], list(INPUT_NAMES), list(OUTPUT_NAMES))


def integrator_source(sub: Subsystem, chunk: int = CHUNK) -> str:
    """The C source of :func:`integrator_function` (``casadi_int`` is ``long long int``)."""
    return generate_source(integrator_function(sub, chunk))


def compile_integrator(sub: Subsystem, compiler: str | None = None,
                       cache: Path | None = None) -> Path | None:
    """Compile the integrator of ``sub`` into a shared library, cached by content.

    Parameters
    ----------
    sub
        The subsystem.
    compiler
        Path of the C compiler; default :func:`dropfoot.model.codegen.find_compiler`.
    cache
        Folder of the libraries; default ``<cache_dir()>/fmu-rk4``
        (:func:`dropfoot.model.codegen.cache_dir`).

    Returns
    -------
    Path or None
        ``<cache>/<function name>-<key>.so``, the key hashing the source, the flags and the
        compiler; None when no C compiler is found.

    Raises
    ------
    RuntimeError
        If the compiler fails (its last lines of output in the message).
    """
    compiler = compiler or find_compiler()
    if compiler is None:
        return None
    source = integrator_source(sub)  # CHUNK substeps per call, as the run-time binding expects
    key = source_key("\0".join([source, *COMPILE_FLAGS, compiler]))
    folder = cache if cache is not None else cache_dir() / "fmu-rk4"
    target = folder / f"{generated_name(sub)}-{key}.so"
    if not target.is_file():
        compile_library(source, target, compiler, COMPILE_FLAGS, timeout=300)
    return target
