"""Our exit shim in front of pythonfmu's native FMU wrapper, so C hosts exit cleanly.

pythonfmu 0.7.0 ships one prebuilt wrapper, ``libpythonfmu-export.so``, that every FMU carries as
``binaries/linux64/<modelIdentifier>.so``. That binary releases a freed block again when the
process that loaded it exits (``dlclose`` unloads nothing, so it does not help): a C host prints
its results, then may die with ``free(): corrupted unsorted chunks`` (SIGABRT).
``native/fmi_shim/fmi2_exit_shim.c`` is a small forwarding library of our own: it becomes
``<modelIdentifier>.so``, pythonfmu's unmodified binary moves beside it as
:data:`WRAPPER_MEMBER`, and the shim lets the wrapper release its interpreter through its own
exported ``finalizePythonInterpreter()`` at exit, before the double release can happen
(``native/fmi_shim/README.md`` gives the root cause and the measurements).

:func:`exit_shim` compiles the shim once per source/compiler combination into a cache folder;
:func:`install_exit_shim` rewrites a built FMU (``dropfoot.fmi.build.build_fmu`` calls it).
Where the shim cannot be built or used (not Linux x86_64, no C compiler, another pythonfmu
version) both warn in one line and the FMU keeps pythonfmu's prebuilt binary alone.
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import warnings
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = ["PYTHONFMU_VERSION", "SHIM_SOURCE", "WRAPPER_MEMBER", "NativeWrapperWarning",
           "exit_shim", "install_exit_shim", "prebuilt_wrapper", "default_cache_dir",
           "fmi_headers", "compile_command", "stub_command"]

PYTHONFMU_VERSION = "0.7.0"
"""The pythonfmu release whose wrapper the shim was checked against."""

SHIM_SOURCE = Path(__file__).resolve().parents[2] / "native" / "fmi_shim" / "fmi2_exit_shim.c"
"""The shim's only source file, in ``native/fmi_shim`` of the checkout."""

PLATFORM_DIR = "linux64"
WRAPPER_NAME = "libpythonfmu-export.so"
WRAPPER_MEMBER = f"binaries/{PLATFORM_DIR}/{WRAPPER_NAME}"
"""Where the FMU keeps pythonfmu's binary, beside the shim (under its own file name)."""

CFLAGS = ("-std=c11", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-Wall")
LDFLAGS = ("-Wl,-z,nodelete", "-ldl")


class NativeWrapperWarning(UserWarning):
    """The exit shim is not used: the FMU keeps pythonfmu's prebuilt binary alone."""


def _warn(reason: str) -> None:
    warnings.warn(f"FMI exit shim not used ({reason}): the FMUs keep pythonfmu's prebuilt "
                  f"binary alone, which can crash C hosts at exit", NativeWrapperWarning,
                  stacklevel=3)


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/dropfoot/fmi-exit-shim`` (``~/.cache/...`` without it)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "dropfoot" / "fmi-exit-shim"


def prebuilt_wrapper() -> Path:
    """pythonfmu's own ``linux64`` binary, as installed."""
    import pythonfmu

    return Path(pythonfmu.__file__).parent / "resources" / "binaries" / PLATFORM_DIR / WRAPPER_NAME


def fmi_headers() -> Path:
    """The FMI 2.0 headers (``fmi2Functions.h`` and the rest) that fmpy ships."""
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def _unsupported() -> str | None:
    """Why the shim cannot be put in front of pythonfmu's binary here (``None``: it can)."""
    if not sys.platform.startswith("linux") or platform.machine() not in ("x86_64", "AMD64"):
        return f"only built for linux x86_64, this is {sys.platform} {platform.machine()}"
    installed = importlib.metadata.version("pythonfmu")
    if installed != PYTHONFMU_VERSION:
        return f"checked against pythonfmu {PYTHONFMU_VERSION}'s wrapper, {installed} is installed"
    if not SHIM_SOURCE.is_file():
        return f"{SHIM_SOURCE} not found: the source ships with the dropfoot checkout"
    if not (fmi_headers() / "fmi2Functions.h").is_file():
        return f"no FMI 2.0 headers in {fmi_headers()}"
    return None


def _compiler() -> str | None:
    names = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    return next((found for found in map(shutil.which, names) if found), None)


def compile_command(compiler: str, out: Path, stub: Path, extra: tuple[str, ...] = ()) -> list[str]:
    """The command that links the shim into ``out``. ``stub`` is an empty library whose soname is
    ``$ORIGIN/<WRAPPER_NAME>``: linking it records the wrapper as the shim's dependency."""
    return [compiler, *CFLAGS, *extra, f'-DWRAPPER_FILE="{WRAPPER_NAME}"',
            f"-I{fmi_headers()}", str(SHIM_SOURCE), "-o", str(out),
            "-Wl,--no-as-needed", str(stub), *LDFLAGS]


def stub_command(compiler: str, out: Path, source: Path) -> list[str]:
    """The command that builds that stub from an empty C ``source``."""
    return [compiler, "-shared", "-fPIC", f"-Wl,-soname,$ORIGIN/{WRAPPER_NAME}", str(source),
            "-o", str(out)]


def _build_key(compiler: str) -> str:
    """Hash of everything the binary depends on: source, headers, flags, compiler."""
    digest = hashlib.sha256()
    for path in [SHIM_SOURCE, *sorted(fmi_headers().glob("fmi2*.h"))]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True,
                                 timeout=30).stdout.splitlines()[:1]
    except (OSError, subprocess.SubprocessError):
        version = []
    for part in (*CFLAGS, *LDFLAGS, WRAPPER_NAME, compiler, *version):
        digest.update(part.encode() + b"\0")
    return digest.hexdigest()[:16]


_built: dict[Path, Path | None] = {}


def exit_shim(cache_dir: Path | str | None = None) -> Path | None:
    """Path of the compiled shim, built on first use into ``cache_dir`` (default
    :func:`default_cache_dir`) and reused while its source and the compiler stay the same.

    Returns ``None``, after a one-line :class:`NativeWrapperWarning`, where it cannot be built:
    the caller then keeps pythonfmu's prebuilt binary alone.
    """
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    if cache not in _built:
        _built[cache] = _compile(cache)
    return _built[cache]


def _compile(cache: Path) -> Path | None:
    reason = _unsupported()
    compiler = None if reason else _compiler()
    if reason is None and compiler is None:
        reason = "no C compiler found; set CC"
    if reason:
        _warn(reason)
        return None
    target = cache / f"fmi2_exit_shim-{_build_key(compiler)}.so"
    if target.is_file():
        return target
    try:
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache, prefix="build-") as tmp:
            stub_source, stub, staged = Path(tmp, "stub.c"), Path(tmp, "stub.so"), Path(tmp, "s.so")
            stub_source.write_text("typedef int fmi2_exit_shim_stub;\n", encoding="utf-8")
            for command in (stub_command(compiler, stub, stub_source),
                            compile_command(compiler, staged, stub)):
                subprocess.run(command, capture_output=True, text=True, check=True, timeout=120)
            os.replace(staged, target)  # atomic: a concurrent build writes the same file
    except subprocess.CalledProcessError as error:
        last = (error.stderr.strip().splitlines() or ["no output"])[-1]
        _warn(f"{Path(compiler).name} failed: {last}")
        return None
    except (OSError, subprocess.TimeoutExpired) as error:
        _warn(f"cannot build into {cache}: {error}")
        return None
    return target


def install_exit_shim(fmu: Path | str, cache_dir: Path | str | None = None) -> bool:
    """Put :func:`exit_shim` in the FMU archive as ``binaries/linux64/<modelIdentifier>.so`` and
    pythonfmu's binary that was there beside it as :data:`WRAPPER_MEMBER`.

    Returns whether the archive was rewritten. An FMU whose linux64 binary is not pythonfmu's
    prebuilt one (none, or already shimmed) is left as it is, and so is every FMU where the shim
    cannot be built (one warning).
    """
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as archive:
        root = ET.fromstring(archive.read("modelDescription.xml"))
        cosim = root.find("CoSimulation")
        if cosim is None:
            return False
        member = f"binaries/{PLATFORM_DIR}/{cosim.get('modelIdentifier')}.so"
        names = archive.namelist()
        if member not in names or WRAPPER_MEMBER in names:
            return False
        current = archive.read(member)
    prebuilt = prebuilt_wrapper()
    if not prebuilt.is_file() or current != prebuilt.read_bytes():
        return False
    shim = exit_shim(cache_dir)
    if shim is None:
        return False
    _insert_shim(fmu, member, shim.read_bytes())
    return True


def _insert_shim(fmu: Path, member: str, shim: bytes) -> None:
    """Rewrite the archive: ``member`` becomes the shim, its old bytes go to WRAPPER_MEMBER."""
    staged = fmu.with_suffix(".shim.tmp")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(staged, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename != member:
                dst.writestr(item, data)
                continue
            dst.writestr(item, shim)
            moved = zipfile.ZipInfo(WRAPPER_MEMBER, date_time=item.date_time)
            moved.external_attr, moved.compress_type = item.external_attr, zipfile.ZIP_DEFLATED
            dst.writestr(moved, data)
    os.replace(staged, fmu)
