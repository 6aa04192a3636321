"""Build time: compile a plant FMU's generated RK4 integrator and put it into the FMU.

``dropfoot.fmi.build.build_fmu`` calls :func:`integrator_library` for every FMU whose subsystem
is a :class:`~dropfoot.model.subsystems.Subsystem` (the plant FMUs) and, when it returns a
library, :func:`install_integrator`: the library becomes
``binaries/linux64/dropfoot_<subsystem>_rk4.so`` (:func:`dropfoot.fmi.rk4_library.library_member`),
beside the FMU's model binary, the place FMI 2.0 gives to the platform's binaries. The slave loads
it at initialisation (:class:`dropfoot.fmi.rk4_library.GeneratedIntegrator`).

Where it cannot be built (another platform than Linux x86_64, no C compiler, a failing compile, a
library that disagrees with the Python path) :func:`integrator_library` warns in one line
(:class:`GeneratedIntegratorWarning`) and the FMU is built without it: it then runs the
pure-Python substeps, with the same results, slower.
"""
from __future__ import annotations

import os
import subprocess
import warnings
import zipfile
from pathlib import Path

from dropfoot.fmi.rk4_library import GeneratedIntegrator, library_member, supported_platform
from dropfoot.model.codegen import find_compiler
from dropfoot.model.parameters import make_params
from dropfoot.model.rk4_codegen import compile_integrator
from dropfoot.model.subsystems import Subsystem

__all__ = ["GeneratedIntegratorWarning", "integrator_library", "install_integrator",
           "requirements_note"]


class GeneratedIntegratorWarning(UserWarning):
    """The FMU is built without its generated integrator: it runs the pure-Python substeps."""


def _warn(sub: Subsystem, reason: str) -> None:
    warnings.warn(f"{sub.name} FMU built without its generated RK4 integrator ({reason}): it runs "
                  f"the pure-Python substeps, same results, slower", GeneratedIntegratorWarning,
                  stacklevel=3)


def integrator_library(sub: Subsystem) -> Path | None:
    """The compiled integrator of ``sub``, checked against the Python path, or None (warned).

    Compiled once per generated source, flags and compiler into the cache of
    :func:`dropfoot.model.rk4_codegen.compile_integrator`.
    """
    if not supported_platform():
        _warn(sub, "only compiled for Linux x86_64")
        return None
    compiler = find_compiler()
    if compiler is None:
        _warn(sub, "no C compiler found; set CC")
        return None
    try:
        library = compile_integrator(sub, compiler)
    except (RuntimeError, OSError, subprocess.SubprocessError) as error:
        _warn(sub, f"{Path(compiler).name} failed: {str(error).splitlines()[0]}")
        return None
    if library is None:  # the compiler vanished between the two calls
        return None
    try:  # the same check the FMU makes when it loads the library
        GeneratedIntegrator(library, sub, make_params(sub.parameters))
    except (OSError, ValueError) as error:
        _warn(sub, f"the library fails its check: {error}")
        return None
    return library


def requirements_note(sub: Subsystem) -> list[str]:
    """Comment lines for the FMU's ``requirements.txt``: what the generated library needs."""
    return [f"{library_member(sub)}: the RK4 substeps as generated C code, loaded with",
            "ctypes; it needs only the C library. Where it does not load, the FMU runs the same",
            "substeps in Python: nothing more to install either way."]


def install_integrator(fmu: Path | str, sub: Subsystem, library: Path) -> None:
    """Add ``library`` to the FMU archive as :func:`~dropfoot.fmi.rk4_library.library_member`
    (rewritten into a temporary file, then moved into place)."""
    fmu = Path(fmu)
    staged = fmu.with_suffix(".rk4.tmp")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename != library_member(sub):
                dst.writestr(item, src.read(item))
        member = zipfile.ZipInfo(library_member(sub), date_time=src.infolist()[0].date_time)
        member.external_attr = 0o755 << 16  # rwxr-xr-x, as a shared library is installed
        member.compress_type = zipfile.ZIP_DEFLATED
        dst.writestr(member, library.read_bytes())
    os.replace(staged, fmu)
