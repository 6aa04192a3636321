"""``dropfoot fmu-env``: a C host runs our FMUs under the printed environment, and not without.

The host (tests/fmi/c_host/fmu_host.c) is compiled with gcc against the FMI 2.0 headers that fmpy
ships, and run with a clean environment so nothing of this Python process leaks into it.
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import platform
import shlex
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from fmu_harness import C_HOST_SOURCE, compile_c

from dropfoot.cli import fmu_env as fmu_env_command
from dropfoot.errors import UserError
from dropfoot.fmi import host_env as fmu_env

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="dropfoot fmu-env supports Linux only")

CLEAN_ENV = {"PATH": "/usr/bin:/bin", "LC_ALL": "C"}
STEPS, STEP_SIZE = 500, 1e-3  # 0.5 s of the ankle released at neutral


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    """The C host, compiled with gcc into a temporary folder."""
    return compile_c(C_HOST_SOURCE, tmp_path_factory.mktemp("c_host") / "fmu_host")


@pytest.fixture(scope="module")
def ankle(fmu_dir, tmp_path_factory) -> tuple[Path, str, str, int]:
    """``(extracted folder, model identifier, GUID, value reference of theta)`` of ankle.fmu."""
    from fmpy import read_model_description

    fmu = fmu_dir / "ankle.fmu"
    folder = tmp_path_factory.mktemp("ankle_extracted")
    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    md = read_model_description(str(fmu))
    theta = next(v.valueReference for v in md.modelVariables if v.name == "theta")
    return folder, md.coSimulation.modelIdentifier, md.guid, theta


def _host_command(host: Path, ankle) -> list[str]:
    folder, model_id, guid, theta = ankle
    return [str(host), str(folder), model_id, guid, str(STEPS), repr(STEP_SIZE), str(theta)]


def _theta_by_fmpy(fmu: Path) -> float:
    """theta after the same steps, run in this Python process by fmpy."""
    from fmu_harness import Driven

    driven = Driven(fmu).initialize()
    for _ in range(STEPS):
        driven.step(STEP_SIZE)
    (theta,) = driven.get(["theta"])
    driven.close()
    return theta


def test_host_fails_without_the_environment(host, ankle):
    done = subprocess.run(_host_command(host, ankle), env=CLEAN_ENV, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 3, done.stderr  # the host's "dlopen failed"
    assert "undefined symbol: _Py_NoneStruct" in done.stderr


@pytest.mark.parametrize("via", ["function", "shell"])
def test_host_steps_the_fmu_under_the_environment(host, ankle, fmu_dir, via):
    """Under fmu-env the C host runs the FMU: the released foot drops (plantarflexes) under
    gravity, to the very value fmpy computes in-process."""
    if via == "function":
        done = subprocess.run(_host_command(host, ankle),
                              env={**CLEAN_ENV, **fmu_env.fmu_environment(CLEAN_ENV)},
                              capture_output=True, text=True, timeout=120)
    else:  # what a user types: eval the printed lines, then run the host
        script = (f'eval "$({shlex.quote(sys.executable)} -m dropfoot.cli.fmu_env)" && '
                  f'exec {shlex.join(_host_command(host, ankle))}')
        done = subprocess.run(["/bin/sh", "-c", script], env=CLEAN_ENV, capture_output=True,
                              text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    theta = float(done.stdout)
    assert math.isfinite(theta)
    assert -math.pi / 2 < theta < -0.05  # dropped, but held by the passive moments
    assert theta == pytest.approx(_theta_by_fmpy(fmu_dir / "ankle.fmu"), rel=1e-12)


def test_ld_preload_is_this_interpreters_libpython():
    preload = fmu_env.fmu_environment({})["LD_PRELOAD"]
    library = Path(preload)
    assert library.is_file()
    stem = f"libpython{sysconfig.get_config_var('VERSION')}{sys.abiflags}.so"
    assert library.name.startswith(stem)
    readelf = shutil.which("readelf")
    if readelf:
        dynamic = subprocess.run([readelf, "-d", str(library)], capture_output=True, text=True,
                                 check=True).stdout
        assert f"Library soname: [{stem}" in dynamic
    version = ctypes.CDLL(str(library)).Py_GetVersion
    version.restype = ctypes.c_char_p
    assert version().decode().split()[0] == platform.python_version()


def test_the_sysconfig_fallback_finds_the_same_library(monkeypatch):
    """A statically linked python3 beside a shared libpython (Debian) is found by sysconfig."""
    loaded = fmu_env.find_libpython()
    monkeypatch.setattr(fmu_env, "_loaded_libpython", lambda: None)
    assert fmu_env.find_libpython().resolve() == loaded.resolve()


def test_pythonpath_holds_numpy_and_home_is_the_base_prefix():
    import numpy

    env = fmu_env.fmu_environment({})
    entries = env["PYTHONPATH"].split(os.pathsep)
    assert str(Path(numpy.__file__).parent.parent) in entries
    assert env["PYTHONHOME"] == sys.base_prefix


def test_existing_entries_are_kept_after_ours():
    ours = fmu_env.fmu_environment({})
    env = fmu_env.fmu_environment({"LD_PRELOAD": "/opt/x.so", "PYTHONPATH": "/opt/py"})
    assert env["LD_PRELOAD"] == ours["LD_PRELOAD"] + ":/opt/x.so"
    assert env["PYTHONPATH"] == ours["PYTHONPATH"] + os.pathsep + "/opt/py"
    assert fmu_env.fmu_environment(env) == env  # evaluating it twice adds nothing


def test_a_static_interpreter_is_refused_with_what_to_do(monkeypatch):
    original = sysconfig.get_config_var
    static = {"INSTSONAME": "libpython3.11.a", "LDLIBRARY": "libpython3.11.a",
              "Py_ENABLE_SHARED": 0}
    monkeypatch.setattr(fmu_env, "_loaded_libpython", lambda: None)
    monkeypatch.setattr(sysconfig, "get_config_var", lambda name: static.get(name, original(name)))
    with pytest.raises(UserError, match="--enable-shared") as error:
        fmu_env.fmu_environment({})
    assert "pyenv install" in str(error.value)
    assert fmu_env_command.main([]) == 2


@pytest.mark.parametrize("platform_name, hint", [("win32", "PATH"),
                                                  ("darwin", "DYLD_INSERT_LIBRARIES")])
def test_other_platforms_are_refused(monkeypatch, platform_name, hint):
    monkeypatch.setattr(sys, "platform", platform_name)
    with pytest.raises(UserError, match=hint):
        fmu_env.fmu_environment({})


def test_shell_output_evals_to_the_environment(monkeypatch, capsys):
    monkeypatch.setenv("PYTHONPATH", "/tmp/a folder/it's")  # must survive quoting
    assert fmu_env_command.main([]) == 0
    text = capsys.readouterr().out
    expected = fmu_env.fmu_environment()
    assert [shlex.split(line)[0] for line in text.splitlines()] == ["export"] * len(expected)
    names = " ".join(f'"${name}"' for name in expected)
    printed = subprocess.run(["/bin/sh", "-c", f'eval "$1"; printf "%s\\n" {names}', "sh", text],
                             env=CLEAN_ENV, capture_output=True, text=True, check=True).stdout
    assert printed.splitlines() == list(expected.values())
    assert "/tmp/a folder/it's" in expected["PYTHONPATH"].split(os.pathsep)


def test_json_output(capsys):
    assert fmu_env_command.main(["--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == fmu_env.fmu_environment()


def test_the_cli_command_prints_the_same_environment(capsys):
    """``dropfoot fmu-env --format json`` is wired into the CLI and prints the function's dict."""
    from dropfoot.cli.app import main

    assert main(["fmu-env", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out) == fmu_env.fmu_environment()
