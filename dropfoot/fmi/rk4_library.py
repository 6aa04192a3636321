"""Run a plant FMU's RK4 substeps in the library generated and compiled at build time.

``dropfoot build`` puts ``binaries/linux64/dropfoot_<subsystem>_rk4.so`` into each plant FMU
(:mod:`dropfoot.fmi.rk4_build`): casadi's C code of
:func:`dropfoot.model.rk4_codegen.integrator_function`, whose plain C entry point is::

    int dropfoot_<subsystem>_rk4(const double** arg, double** res, long long* iw, double* w,
                                 int mem);

:class:`GeneratedIntegrator` opens it with :mod:`ctypes` (no casadi where the FMU runs) and binds
one instance's buffers once: the argument and result pointer arrays, the work arrays sized by the
library's ``_work`` function and the parameter vector. A call then writes the state, inputs and
substep into those buffers and makes one foreign call (about 1 µs) per
:data:`~dropfoot.model.rk4.GENERATED_CHUNK` substeps. Before it is used, the binding checks the
library's interface against the subsystem and two steps of its results against the pure-Python
path (:func:`dropfoot.model.rk4.integrate`), so a library built from other code is never run.
"""
from __future__ import annotations

import ctypes
import math
import platform
import sys
from pathlib import Path
from typing import Any, Sequence

from dropfoot.model.rk4 import GENERATED_CHUNK, generated_name, integrate
from dropfoot.model.subsystems import Subsystem

__all__ = ["PLATFORM_DIR", "CHECK_RTOL", "library_member", "library_path", "supported_platform",
           "GeneratedIntegrator"]

PLATFORM_DIR = "linux64"
"""The only platform the build compiles for (the FMI folder name of Linux x86_64)."""

CHECK_RTOL = 1e-12
"""Agreement with the Python path demanded of the self-check (measured: exact)."""

_REAL_P = ctypes.POINTER(ctypes.c_double)
_INT = ctypes.c_longlong  # casadi_int of the generated code (its _casadi_int_size is checked)


def library_member(sub: Subsystem) -> str:
    """Where the library of ``sub`` lies in an FMU archive."""
    return f"binaries/{PLATFORM_DIR}/{generated_name(sub)}.so"


def library_path(resources: str | Path | None, sub: Subsystem) -> Path | None:
    """The library of ``sub`` in an extracted FMU, from the FMU's ``resources`` folder; None on
    a platform the build does not compile for."""
    if resources is None or not supported_platform():
        return None
    return Path(resources).parent / library_member(sub)


def supported_platform() -> bool:
    """Whether the build compiles integrators for this platform (Linux x86_64 only)."""
    return sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")


def _sizes(sub: Subsystem) -> tuple[int, ...]:
    """Sizes of the inputs ``x0, tau0, u0, du, p, dt, n`` of the generated function."""
    n_u = len(sub.inputs)
    return len(sub.states), 1, n_u, n_u, len(sub.parameters), 1, 1


class GeneratedIntegrator:
    """One FMU instance's binding to the generated integrator of its subsystem.

    Parameters
    ----------
    path
        The shared library.
    sub
        The subsystem it was generated from.
    params
        The instance's parameter namespace (fixed from initialisation on).

    Raises
    ------
    OSError
        If the library cannot be loaded (missing, corrupt, another platform).
    ValueError
        If its interface does not fit ``sub`` or its results differ from the Python path.
    """

    def __init__(self, path: Path, sub: Subsystem, params: Any):
        self.path, self.sub, self.params = Path(path), sub, params
        lib = ctypes.CDLL(str(path))
        name = generated_name(sub)
        try:
            function, work = getattr(lib, name), getattr(lib, f"{name}_work")
            self._check_interface(lib, name)
        except AttributeError as error:
            raise ValueError(f"{self.path.name} lacks a symbol: {error}") from None
        sz = [_INT() for _ in range(4)]
        work(*map(ctypes.byref, sz))
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
        self._in = [(ctypes.c_double * k)() for k in _sizes(sub)]
        self._x1 = (ctypes.c_double * len(sub.states))()
        self._tau1 = (ctypes.c_double * 1)()
        # casadi uses the pointer arrays beyond the function's own inputs as scratch.
        self._arg = (_REAL_P * max(n_arg, len(self._in)))(
            *[ctypes.cast(b, _REAL_P) for b in self._in])
        self._res = (_REAL_P * max(n_res, 2))(ctypes.cast(self._x1, _REAL_P),
                                              ctypes.cast(self._tau1, _REAL_P))
        self._iw = (_INT * n_iw)()
        self._w = (ctypes.c_double * n_w)()
        function.restype = ctypes.c_int
        self._lib, self._function = lib, function
        self._in[4][:] = [float(getattr(params, par.name)) for par in sub.parameters]
        self._zeros = [0.0] * len(sub.inputs)
        self._self_check()

    def _check_interface(self, lib: ctypes.CDLL, name: str) -> None:
        """The library's integer type, and its inputs and outputs have the sizes this subsystem
        needs (AttributeError for a missing symbol)."""
        int_size = getattr(lib, f"{name}_casadi_int_size")()
        if int_size != ctypes.sizeof(_INT):
            raise ValueError(f"{self.path.name}: casadi_int has {int_size} bytes, expected "
                             f"{ctypes.sizeof(_INT)}")
        n_in, n_out = (getattr(lib, f"{name}_n_{kind}") for kind in ("in", "out"))
        n_in.restype = n_out.restype = _INT
        sparsity_in = getattr(lib, f"{name}_sparsity_in")
        sparsity_out = getattr(lib, f"{name}_sparsity_out")
        for fn in (sparsity_in, sparsity_out):
            fn.restype, fn.argtypes = ctypes.POINTER(_INT), [_INT]
        expected_out = (len(self.sub.states), 1)
        if n_in() != 7 or n_out() != 2:
            raise ValueError(f"{self.path.name}: {n_in()} inputs and {n_out()} outputs, "
                             f"expected 7 and 2")
        for kind, fn, sizes in (("input", sparsity_in, _sizes(self.sub)),
                                ("output", sparsity_out, expected_out)):
            for i, size in enumerate(sizes):
                sp = fn(i)
                if (sp[0], sp[1]) != (size, 1):
                    raise ValueError(f"{self.path.name}: {kind} {i} is {sp[0]}x{sp[1]}, the "
                                     f"subsystem needs {size}x1")

    def _self_check(self) -> None:
        """Two held and two ramped substeps agree with the Python path, from a state and inputs
        a little off the start values (so that the dynamics are not at rest)."""
        sub, p = self.sub, self.params
        x = [float(v) + 0.1 * (1.0 + abs(float(v))) for v in sub.initial_state(p)]
        u0 = [float(s.start) + 1.0 for s in sub.inputs]
        du = [1.0] * len(u0)
        dt = p.max_substep if hasattr(p, "max_substep") else 1e-3
        for rates in (None, du):
            mine, python = self(x, u0, rates, dt, 2), integrate(sub, x, u0, rates, p, dt, 2)
            if not all(math.isclose(a, b, rel_tol=CHECK_RTOL, abs_tol=1e-300)
                       for a, b in zip(mine, python)):
                raise ValueError(f"{self.path.name} gives {mine}, the Python path {python}: "
                                 f"built from other code")

    def __call__(self, x: Sequence[float], u0: Sequence[float], du: Sequence[float] | None,
                 dt: float, n: int) -> list[float]:
        """``n`` projected RK4 substeps of ``dt`` from ``x`` with the inputs ``u0 + du·τ``
        (``du`` None: held), as :func:`dropfoot.model.rk4.integrate` computes them."""
        x0, tau0, u, rate, _, h, count = self._in
        x0[:] = x
        tau0[0] = 0.0
        u[:] = u0
        rate[:] = self._zeros if du is None else du
        h[0] = dt
        while True:
            count[0] = min(n, GENERATED_CHUNK)
            if self._function(self._arg, self._res, self._iw, self._w, 0):
                raise RuntimeError(f"{self.path.name} returned an error")
            n -= GENERATED_CHUNK
            if n <= 0:
                return self._x1[:]
            x0[:] = self._x1
            tau0[0] = self._tau1[0]
