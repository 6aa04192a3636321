"""The environment a non-Python FMI host needs to run our FMUs: ``dropfoot fmu-env``.

pythonfmu's FMU binary embeds CPython (``Py_Initialize`` on the first ``fmi2Instantiate``) but
does not link ``libpython``: it expects the symbols to be there already, as they are in a Python
host such as fmpy. A C or C++ host (OMSimulator, libcosim, a hand-written master) therefore needs

* ``LD_PRELOAD``: the ``libpython`` shared library of the interpreter the FMUs' requirements are
  installed for; without it ``dlopen`` fails with ``undefined symbol: _Py_NoneStruct``;
* ``PYTHONHOME``: that interpreter's base prefix. The embedded interpreter finds its standard
  library from ``python3`` on ``PATH`` otherwise, which may be another Python (e.g.
  ``/usr/bin/python3``), and fails with ``No module named 'math'`` or worse;
* ``PYTHONPATH``: the site-packages of the running environment. The embedded interpreter does not
  know it belongs to a virtual environment (there is no ``pyvenv.cfg`` next to the host program),
  so without it ``import numpy`` fails. pythonfmu adds the FMU's ``resources/`` itself.

Existing ``LD_PRELOAD`` and ``PYTHONPATH`` entries are kept after ours. Directories listed in
``.pth`` files (editable installs) are not followed; the FMUs carry the ``dropfoot`` package in
``resources/`` and do not need them.

Only Linux is supported. On Windows the FMU's DLL links ``pythonXY.dll`` at load time: the base
Python folder must be on ``PATH`` (instead of ``LD_PRELOAD``), with ``PYTHONHOME`` and
``PYTHONPATH`` as here (separator ``;``). On macOS the analogue would be
``DYLD_INSERT_LIBRARIES``, but pythonfmu 0.7 ships no macOS binary, so our FMUs cannot run there
at all. Both are refused with a message saying so. See ``docs/hosts.md``.
"""
from __future__ import annotations

import json
import os
import platform
import shlex
import site
import sys
import sysconfig
from pathlib import Path
from typing import Mapping, Sequence

__all__ = ["find_libpython", "fmu_environment", "shell_lines", "FORMATS"]

FORMATS = ("shell", "json")


def _user_error(message: str) -> Exception:
    from dropfoot.errors import (
        UserError,  # imported late: dropfoot.cli.app imports this module
    )

    return UserError(message)


def _libpython_stem() -> str:
    """``libpython3.11`` (``libpython3.13t`` for a free-threaded build)."""
    return f"libpython{sysconfig.get_config_var('VERSION')}{sys.abiflags}"


def _loaded_libpython() -> Path | None:
    """The libpython this process runs on, from ``/proc/self/maps``; None if linked statically."""
    stem = _libpython_stem() + ".so"
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            for line in maps:
                path = line.rstrip("\n").partition("/")[2]
                if path and Path("/" + path).name.startswith(stem):
                    return Path("/" + path)
    except OSError:
        pass
    return None


def find_libpython() -> Path:
    """The shared ``libpython`` that matches the running interpreter.

    The library this process has loaded when the interpreter is linked dynamically; otherwise
    ``INSTSONAME`` or ``LDLIBRARY`` in ``LIBDIR`` (and its multiarch subfolder), as a
    distribution ships it beside a statically linked ``python3`` (Debian's ``libpython3.X``).

    Returns
    -------
    Path
        The library file, named by its soname where one exists (``libpython3.11.so.1.0``).

    Raises
    ------
    UserError
        The interpreter is linked statically and no matching shared library is installed.
    """
    loaded = _loaded_libpython()
    if loaded is not None and loaded.is_file():
        return loaded
    var = sysconfig.get_config_var
    names = [n for n in (var("INSTSONAME"), var("LDLIBRARY")) if n and ".so" in n]
    folders = [Path(d) for d in (var("LIBDIR"), var("LIBPL")) if d]
    if var("LIBDIR") and var("MULTIARCH"):
        folders.insert(1, Path(var("LIBDIR")) / var("MULTIARCH"))
    for folder in folders:
        for name in names:
            if (folder / name).is_file():
                return folder / name
    version = platform.python_version()
    raise _user_error(
        f"this Python ({sys.executable}, {version}) is linked statically (built without "
        f"--enable-shared) and no {_libpython_stem()}.so is installed beside it "
        f"(looked in {', '.join(map(str, folders)) or 'no LIBDIR'}), so a non-Python host has no "
        f"libpython to load. Use a Python with a shared libpython: rebuild this one (pyenv: "
        f"'env PYTHON_CONFIGURE_OPTS=--enable-shared pyenv install --force {version}'), or take "
        f"conda's or your distribution's python3 with its libpython{sys.version_info[0]}."
        f"{sys.version_info[1]} package; then recreate the virtual environment "
        f"('rm -rf .venv && bash scripts/setup-env.sh')")


def _refuse_other_platforms() -> None:
    if sys.platform.startswith("linux"):
        return
    if sys.platform == "win32":
        raise _user_error(
            "only Linux is supported. On Windows set PATH to start with "
            f"{sys.base_prefix} (the folder of python{sys.version_info[0]}"
            f"{sys.version_info[1]}.dll), PYTHONHOME={sys.base_prefix} and PYTHONPATH to the "
            "environment's Lib\\site-packages; see docs/hosts.md")
    if sys.platform == "darwin":
        raise _user_error(
            "only Linux is supported: pythonfmu 0.7 ships no macOS binary, so the FMUs cannot "
            "run on macOS (DYLD_INSERT_LIBRARIES would be the analogue of LD_PRELOAD)")
    raise _user_error(f"only Linux is supported, not {sys.platform}")


def _prepend(ours: Sequence[str], existing: str | None, sep: str) -> str:
    """``ours`` then the entries of ``existing`` not already in ``ours``."""
    rest = [e for e in (existing or "").split(sep) if e and e not in ours]
    return sep.join([*ours, *rest])


def _site_packages() -> list[str]:
    """The site-packages folders of the running (virtual) environment that exist."""
    folders = [*site.getsitepackages(), sysconfig.get_path("purelib"),
               sysconfig.get_path("platlib")]
    return [f for f in dict.fromkeys(folders) if os.path.isdir(f)]


def fmu_environment(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """The variables a non-Python host needs to load and run our FMUs.

    Parameters
    ----------
    environ
        The environment the values are added to (default ``os.environ``): its ``LD_PRELOAD``
        and ``PYTHONPATH`` entries are kept after ours. It is not modified.

    Returns
    -------
    dict
        ``LD_PRELOAD`` (the matching libpython), ``PYTHONHOME`` (the base prefix, or
        ``prefix:exec_prefix`` when they differ) and ``PYTHONPATH`` (this environment's
        site-packages first).

    Raises
    ------
    UserError
        Not on Linux, or no shared libpython for this interpreter.
    """
    _refuse_other_platforms()
    environ = os.environ if environ is None else environ
    library = str(find_libpython())
    if ":" in library or " " in library:  # ld.so splits LD_PRELOAD on both, with no escape
        raise _user_error(f"LD_PRELOAD cannot name '{library}' (it contains ':' or a space); "
                          f"link it from a plain path and preload that")
    home = sys.base_prefix if sys.base_prefix == sys.base_exec_prefix else \
        f"{sys.base_prefix}{os.pathsep}{sys.base_exec_prefix}"
    return {
        "LD_PRELOAD": _prepend([library], environ.get("LD_PRELOAD"), ":"),
        "PYTHONHOME": home,
        "PYTHONPATH": _prepend(_site_packages(), environ.get("PYTHONPATH"), os.pathsep),
    }


def shell_lines(env: Mapping[str, str]) -> str:
    """``export NAME=value`` lines, quoted for ``eval "$(dropfoot fmu-env)"`` in a POSIX shell."""
    return "".join(f"export {name}={shlex.quote(value)}\n" for name, value in env.items())


def _main(argv: Sequence[str]) -> int:
    """``python -m dropfoot.fmi.host_env [--format json]``: what ``dropfoot fmu-env`` prints,
    runnable from an unzipped FMU's ``resources/`` (which bundles this module, not the CLI)."""
    from dropfoot.errors import DropfootError

    if list(argv) not in ([], ["--format", "shell"], ["--format", "json"]):
        print("usage: python -m dropfoot.fmi.host_env [--format shell|json]", file=sys.stderr)
        return 2
    try:
        env = fmu_environment()
    except DropfootError as exc:
        print(f"dropfoot fmu-env: error: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(env, indent=2) + "\n" if "json" in argv else shell_lines(env)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":  # pragma: no cover - exercised by tests/fmi/test_fmu_env.py
    sys.exit(_main(sys.argv[1:]))
