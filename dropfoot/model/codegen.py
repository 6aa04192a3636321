"""Compiled fixed-step integrator of the coupled plant, generated from the shared equations.

The right-hand side is :class:`dropfoot.model.plant.CoupledPlant` evaluated over
:func:`~dropfoot.model.backend.casadi_ops` with **every plant parameter a casadi symbol**, so the
generated function contains no hand-written copy of an equation and one build serves every
patient. The ground contact of the periodic gait is inside the step through the same law
(:func:`dropfoot.model.gait.contact_law`); its reference ``θ_ref`` is piecewise linear, so a step
takes the segment's value at the step start and its slope, and the caller splits the time axis at
the curve nodes, toe-off and cycle ends so that no event lies inside a segment.

The generated function, :func:`sample_function`::

    F(x0[n_x], u[n_u], seg[4 x M], p[n_p]) -> X[n_x x M]

* ``x0``: coupled state at the start (:data:`STATE_NAMES` order);
* ``u``: commands held over the call, :data:`~dropfoot.model.plant.PLANT_COMMANDS` order
  (``torque_ext`` is added to the contact moment; the engine gives the ankle's own contact
  inputs zero, as the contact comes from ``seg``);
* ``seg``: one column per segment, rows :data:`SEGMENT_ROWS`: duration ``h`` [s] (0: no-op
  padding), ``θ_ref`` at the segment start [rad], its slope [rad/s], ``stance`` (1 on the
  ground, 0 in swing); each segment is ``substeps`` classic RK4 steps of ``h / substeps``;
* ``p``: the parameters, :data:`PARAMETER_NAMES` order (build it with :func:`parameter_vector`);
* ``X``: the state at the end of each segment.

:func:`compiled_sample_function` generates C (``casadi.CodeGenerator``), compiles it with the C
compiler (``gcc -O3 -shared -fPIC``) into a cache directory keyed by the SHA-256 of the generated
code (``$DROPFOOT_CACHE`` or ``~/.cache/dropfoot/compiled/<hash>.so``) and loads it with
``casadi.external``. Without a compiler it returns the casadi Function itself (casadi's own
evaluator, the same numbers, slower) and warns once.

casadi is imported inside the functions only: the model layer needs only numpy.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping

import numpy as np

from dropfoot.model.gait import contact_law
from dropfoot.model.plant import PLANT_COMMANDS, PLANT_SUBSYSTEMS, CoupledPlant

__all__ = ["PARAMETER_NAMES", "STATE_NAMES", "SEGMENT_ROWS", "GAIT_PARAMETERS",
           "parameter_vector", "sample_function", "generate_source", "source_key", "cache_dir",
           "find_compiler", "CompiledStep", "compiled_sample_function"]

GAIT_PARAMETERS: tuple[str, ...] = ("contact_stiffness", "contact_damping")
"""The gait parameters the step reads (the contact law's); the timing enters through ``seg``."""

PARAMETER_NAMES: tuple[str, ...] = tuple(
    [f"{sub.name}.{par.name}" for sub in PLANT_SUBSYSTEMS for par in sub.parameters]
    + [f"gait.{name}" for name in GAIT_PARAMETERS])
"""Order of the parameter vector ``p``: every parameter of each plant subsystem's table (muscle,
pam_valve, ankle, in :data:`~dropfoot.model.plant.PLANT_SUBSYSTEMS` order, each in its table's
order), then the contact law's stiffness and damping."""

STATE_NAMES: tuple[str, ...] = tuple(f"{sub.name}.{s.name}" for sub in PLANT_SUBSYSTEMS
                                     for s in sub.states)
"""Order of the coupled state vector."""

SEGMENT_ROWS: tuple[str, ...] = ("h", "theta_ref", "theta_ref_rate", "stance")
"""Rows of the segment matrix ``seg``."""

_HASH_CHARS = 16


def parameter_vector(params: Mapping[str, Any], gait: Any) -> np.ndarray:
    """The parameter input ``p`` from the plant namespaces and the gait namespace."""
    values = [getattr(params[sub.name], par.name) for sub in PLANT_SUBSYSTEMS
              for par in sub.parameters]
    values += [getattr(gait, name) for name in GAIT_PARAMETERS]
    return np.asarray(values, dtype=float)


def _symbolic_plant(ca: Any, p: Any) -> CoupledPlant:
    """The coupled plant over casadi with the parameters taken from the SX vector ``p``."""
    from dropfoot.model.backend import casadi_ops

    namespaces: dict[str, SimpleNamespace] = {}
    k = 0
    for sub in PLANT_SUBSYSTEMS:
        values = {}
        for par in sub.parameters:
            values[par.name] = p[k]
            k += 1
        namespaces[sub.name] = SimpleNamespace(**values)
    return CoupledPlant(namespaces, casadi_ops())


def _segment_function(substeps: int) -> Any:
    """SX Function ``(x0, u, seg_column, p) -> x1``: ``substeps`` RK4 steps over one segment."""
    import casadi as ca

    n_x = len(STATE_NAMES)
    x0 = ca.SX.sym("x0", n_x)
    u = ca.SX.sym("u", len(PLANT_COMMANDS))
    seg = ca.SX.sym("seg", len(SEGMENT_ROWS))
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    plant = _symbolic_plant(ca, p)
    n_plant = len(PARAMETER_NAMES) - len(GAIT_PARAMETERS)
    gait = SimpleNamespace(**{name: p[n_plant + i] for i, name in enumerate(GAIT_PARAMETERS)})
    h, ref0, rate, stance = (seg[i] for i in range(len(SEGMENT_ROWS)))
    ankle = plant.slices["ankle"].start
    dt = h / substeps

    def rhs(x: Any, tau: Any) -> Any:
        xs = [x[i] for i in range(n_x)]
        contact = stance * contact_law(ref0 + rate * tau, rate, xs[ankle], xs[ankle + 1], gait)
        commands: list[Any] = [u[i] for i in range(len(PLANT_COMMANDS))]
        commands[3] = commands[3] + contact  # torque_ext
        return ca.vertcat(*plant.derivatives(xs, commands))

    x = x0
    for i in range(substeps):
        tau = i * dt
        k1 = rhs(x, tau)
        k2 = rhs(x + 0.5 * dt * k1, tau + 0.5 * dt)
        k3 = rhs(x + 0.5 * dt * k2, tau + 0.5 * dt)
        k4 = rhs(x + dt * k3, tau + dt)
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("dropfoot_segment", [x0, u, seg, p], [x],
                       ["x0", "u", "seg", "p"], ["x1"])


def sample_function(substeps: int, segments: int) -> Any:
    """The casadi Function ``F(x0, u, seg, p) -> X`` over ``segments`` segments (module doc)."""
    import casadi as ca

    if substeps < 1 or segments < 1:
        raise ValueError(f"substeps and segments must be >= 1, got {substeps}, {segments}")
    step = _segment_function(substeps)
    x0 = ca.MX.sym("x0", len(STATE_NAMES))
    u = ca.MX.sym("u", len(PLANT_COMMANDS))
    col = ca.MX.sym("seg", len(SEGMENT_ROWS))
    p = ca.MX.sym("p", len(PARAMETER_NAMES))
    # A padding segment (h = 0) is skipped, not integrated: a short-circuiting if_else.
    guarded = ca.Function("dropfoot_guarded_segment", [x0, u, col, p],
                          [ca.if_else(col[0] > 0, step(x0, u, col, p), x0, True)])
    chain = guarded.mapaccum("dropfoot_chain", segments)  # x fed back; the rest stacked
    seg = ca.MX.sym("seg", len(SEGMENT_ROWS), segments)
    states = chain(x0, ca.repmat(u, 1, segments), seg, ca.repmat(p, 1, segments))
    return ca.Function(_function_name(substeps, segments), [x0, u, seg, p], [states],
                       ["x0", "u", "seg", "p"], ["X"])


def _function_name(substeps: int, segments: int) -> str:
    return f"dropfoot_rk4_{substeps}x{segments}"


def generate_source(function: Any) -> str:
    """The C source casadi generates for ``function`` (no main, no mex)."""
    import casadi as ca

    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{function.name()}.c", {"with_header": False})
        gen.add(function)
        path = gen.generate(tmp + os.sep)
        return Path(path).read_text(encoding="utf-8")


def source_key(source: str) -> str:
    """The cache key of generated code: the first 16 hex digits of its SHA-256."""
    return hashlib.sha256(source.encode("utf-8")).hexdigest()[:_HASH_CHARS]


def cache_dir() -> Path:
    """Where compiled libraries are kept: ``$DROPFOOT_CACHE``, else
    ``$XDG_CACHE_HOME/dropfoot/compiled`` (``~/.cache/dropfoot/compiled``)."""
    if os.environ.get("DROPFOOT_CACHE"):
        return Path(os.environ["DROPFOOT_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dropfoot" / "compiled"


def find_compiler() -> str | None:
    """The C compiler: ``$CC`` if set, else ``gcc``, else ``cc``; None when there is none."""
    for name in ([os.environ["CC"]] if os.environ.get("CC") else []) + ["gcc", "cc"]:
        found = shutil.which(name)
        if found:
            return found
    return None


def _compile(source: str, target: Path, compiler: str) -> None:
    """Compile ``source`` into the shared library ``target`` (atomically: a concurrent build of
    the same hash never sees a half-written file)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        src = Path(tmp) / "step.c"
        src.write_text(source, encoding="utf-8")
        out = Path(tmp) / target.name
        cmd = [compiler, "-O3", "-shared", "-fPIC", str(src), "-o", str(out), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"compiling the plant step failed ({' '.join(cmd)}):\n"
                               f"{done.stderr[-2000:]}")
        os.replace(out, target)


@dataclass(frozen=True)
class CompiledStep:
    """A loaded step function and how it was obtained."""

    function: Any
    """``casadi.Function`` (``external`` of the compiled library, or the casadi graph itself)."""
    compiled: bool
    """True when the function runs compiled C, False on the casadi evaluator fallback."""
    key: str
    """SHA-256 (first 16 hex digits) of the generated C code."""
    library: Path | None
    """The shared library, None on the fallback."""
    substeps: int
    segments: int


def compiled_sample_function(substeps: int, segments: int) -> CompiledStep:
    """:func:`sample_function` compiled to C and loaded, or the casadi Function when no C
    compiler is found (with a one-line warning). Cached per process and, compiled, on disk."""
    compiler = find_compiler()
    return _load(substeps, segments, compiler)


@lru_cache(maxsize=16)
def _load(substeps: int, segments: int, compiler: str | None) -> CompiledStep:
    import casadi as ca

    function = sample_function(substeps, segments)
    source = generate_source(function)
    key = source_key(source)
    if compiler is None:
        warnings.warn("dropfoot compiled engine: no C compiler found, using the casadi "
                      "evaluator (same results, slower)", RuntimeWarning, stacklevel=3)
        return CompiledStep(function, False, key, None, substeps, segments)
    library = cache_dir() / f"{key}.so"
    if not library.exists():
        _compile(source, library, compiler)
    return CompiledStep(ca.external(function.name(), str(library)), True, key, library,
                        substeps, segments)
