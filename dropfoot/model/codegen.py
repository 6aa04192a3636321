"""Code generation from the shared equations: the plant's RK4 step, and compiling and caching.

:func:`step_function` is one classic RK4 step of the coupled plant with the ground contact of
the periodic gait inside it: :class:`dropfoot.model.plant.CoupledPlant` over
:func:`~dropfoot.model.backend.casadi_ops`, the ankle's contact inputs (the reference moving
along its slope over the step, the contact's stiffness and damping in stance) driving the
ankle's own :func:`dropfoot.model.gait.contact_law`, with
**every parameter an input**, so the generated code contains no hand-written copy of an equation
and one build serves every patient. The closed loop around it (the controller, sample after
sample) is generated in :mod:`dropfoot.sim.generated`.

:func:`generate_source` generates C for a casadi Function (``casadi.CodeGenerator``);
:func:`compile_library` compiles C with the C compiler (``-O3 -shared -fPIC``) into a cache
directory keyed by the SHA-256 of the generated code (``$DROPFOOT_CACHE`` or
``~/.cache/dropfoot/compiled/<hash>.so``); the closed loop's loader
(:mod:`dropfoot.sim.generated`) falls back to casadi's own evaluator without one.

casadi is imported inside the functions only: the model layer needs only numpy.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Mapping, Sequence

import numpy as np

from dropfoot.model.plant import (
    CONTACT_COMMANDS,
    PLANT_COMMANDS,
    PLANT_SUBSYSTEMS,
    CoupledPlant,
)
from dropfoot.model.rk4 import rk4_step_timed

__all__ = ["PARAMETER_NAMES", "STATE_NAMES", "STEP_ROWS", "COMMANDS", "GAIT_PARAMETERS",
           "parameter_vector", "symbolic_parameters", "step_function", "generate_source",
           "source_key", "cache_dir", "find_compiler", "compile_library"]

GAIT_PARAMETERS: tuple[str, ...] = ("contact_stiffness", "contact_damping")
"""The gait parameters the step reads (the contact law's stiffness and damping in stance); the
timing enters through the tables."""

PARAMETER_NAMES: tuple[str, ...] = tuple(
    [f"{sub.name}.{par.name}" for sub in PLANT_SUBSYSTEMS for par in sub.parameters]
    + [f"gait.{name}" for name in GAIT_PARAMETERS])
"""Order of the parameter vector ``p``: every parameter of each plant subsystem's table (muscle,
pam_valve, ankle, in :data:`~dropfoot.model.plant.PLANT_SUBSYSTEMS` order, each in its table's
order), then the contact law's stiffness and damping."""

STATE_NAMES: tuple[str, ...] = tuple(f"{sub.name}.{s.name}" for sub in PLANT_SUBSYSTEMS
                                     for s in sub.states)
"""Order of the coupled state vector."""

STEP_ROWS: tuple[str, ...] = ("h", "theta_ref", "theta_ref_rate", "stance")
"""Rows of the step table."""
COMMANDS = 3
"""Commands of a sample: pulse width, inflate duty, exhaust duty (``PLANT_COMMANDS[:3]``)."""

_HASH_CHARS = 16


def parameter_vector(params: Mapping[str, Any], gait: Any) -> np.ndarray:
    """The parameter input ``p`` from the plant namespaces and the gait namespace."""
    values = [getattr(params[sub.name], par.name) for sub in PLANT_SUBSYSTEMS
              for par in sub.parameters]
    values += [getattr(gait, name) for name in GAIT_PARAMETERS]
    return np.asarray(values, dtype=float)


def symbolic_parameters(p: Any) -> dict[str, SimpleNamespace]:
    """The plant parameter namespaces over the symbol vector ``p`` (in PARAMETER_NAMES order)."""
    namespaces: dict[str, SimpleNamespace] = {}
    k = 0
    for sub in PLANT_SUBSYSTEMS:
        values = {}
        for par in sub.parameters:
            values[par.name] = p[k]
            k += 1
        namespaces[sub.name] = SimpleNamespace(**values)
    return namespaces


def step_function() -> Any:
    """SX Function ``(x0, u, step, p) -> x1``: one classic RK4 step, contact inside."""
    import casadi as ca

    from dropfoot.model.backend import casadi_ops

    n_x = len(STATE_NAMES)
    x0 = ca.SX.sym("x0", n_x)
    u = ca.SX.sym("u", COMMANDS)
    step = ca.SX.sym("step", len(STEP_ROWS))
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    plant = CoupledPlant(symbolic_parameters(p), casadi_ops())
    h, ref0, rate, stance = (step[i] for i in range(len(STEP_ROWS)))
    # The commands: the controller's three, no other external moment, then the ankle's
    # ground-contact inputs (its own contact_law acts on them; zero stiffness in swing).
    expected = ("ankle.torque_ext", *CONTACT_COMMANDS)
    if PLANT_COMMANDS[COMMANDS:] != expected:
        raise RuntimeError(f"the closed loop expects the commands {PLANT_COMMANDS[:COMMANDS]} "
                           f"then {expected}, got {PLANT_COMMANDS}")
    n_plant = len(PARAMETER_NAMES) - len(GAIT_PARAMETERS)
    stiffness, damping = (stance * p[n_plant + i] for i in range(len(GAIT_PARAMETERS)))

    def rhs(xs: Any, tau: Any) -> list:
        commands: list[Any] = [u[0], u[1], u[2], 0.0, ref0 + rate * tau, rate, stiffness,
                               damping]
        return plant.derivatives(xs, commands)

    # the plant FMUs' RK4 (dropfoot.model.rk4), here on the coupled plant's symbols
    x1 = ca.vertcat(*rk4_step_timed(rhs, [x0[i] for i in range(n_x)], h))
    return ca.Function("dropfoot_rk4_step", [x0, u, step, p], [x1],
                       ["x0", "u", "step", "p"], ["x1"], {"cse": True})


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


OPTIMISING_FLAGS: tuple[str, ...] = ("-O3", "-fno-math-errno", "-shared", "-fPIC")
"""Flags of the compiled closed loop: ``-fno-math-errno`` lets ``sqrt`` be one instruction (the
same IEEE result, no errno to set)."""


def compile_library(source: str, target: Path, compiler: str,
                    flags: Sequence[str] = OPTIMISING_FLAGS,
                    timeout: float | None = None) -> None:
    """Compile ``source`` with ``compiler flags`` into the shared library ``target``,
    atomically (a temporary file beside it, then ``os.replace``: a concurrent build of the same
    key never sees a half-written library).

    Raises
    ------
    RuntimeError
        If the compiler fails (the end of its output in the message).
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent, prefix="build-") as tmp:
        src, out = Path(tmp) / f"{target.stem}.c", Path(tmp) / target.name
        src.write_text(source, encoding="utf-8")
        cmd = [compiler, *flags, str(src), "-o", str(out), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        if done.returncode != 0:
            raise RuntimeError(f"compiling generated code failed ({' '.join(cmd)}):\n"
                               f"{done.stderr[-2000:]}")
        os.replace(out, target)
