"""A C host puts every FMU through the life cycles tools use, and the process exits cleanly.

pythonfmu 0.7.0's prebuilt wrapper corrupts the heap when the process exits or unloads it
(``free(): corrupted unsorted chunks``, SIGABRT after the results are printed); the FMUs carry the
patched wrapper of ``native/pythonfmu`` instead (see its README). The host of
tests/c_host/fmu_host.c runs 50 instances one after the other, exits without
``fmi2FreeInstance``, or ``dlclose``s the library; each run must exit 0.

Whether the old use-after-free aborts depends on where the freed block lands in malloc's bins, so
each case runs with the default heap and with glibc's per-thread cache off
(``glibc.malloc.tcache_count=0``), which turns the prebuilt wrapper's corruption on exit without
``fmi2FreeInstance`` into an abort every time (:func:`test_the_prebuilt_wrapper_aborts_at_exit`
keeps that detector honest). Where valgrind is installed it checks the freeing path too.
"""
from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from dropfoot.fmi import native_wrapper
from dropfoot.fmi.build import ALL_FMUS

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the C host and the patched wrapper are Linux only")

HOST_SOURCE = Path(__file__).parent / "c_host" / "fmu_host.c"
CLEAN_ENV = {"PATH": "/usr/bin:/bin", "LC_ALL": "C"}
NO_TCACHE = {"GLIBC_TUNABLES": "glibc.malloc.tcache_count=0"}
HEAPS = {"default heap": {}, "default heap, again": {}, "no tcache": NO_TCACHE}
STEPS = 10
CASES = {
    "50 instances in one process": ["--loop", "50"],
    "exit without fmi2FreeInstance": ["--no-free"],
    "dlclose at the end": ["--loop", "2", "--dlclose"],
    "dlclose with a live instance": ["--no-free", "--dlclose"],
}
NAMES = [source.name for source in ALL_FMUS]


def _fmu_environment(base: dict[str, str]) -> dict[str, str]:
    """What ``dropfoot fmu-env`` prints (the module moves with the package restructuring)."""
    try:
        from dropfoot.fmi import host_env as fmu_env
    except ImportError:
        from dropfoot import fmu_env
    return fmu_env.fmu_environment(base)


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc not found: the C host cannot be compiled")
    import fmpy

    out = tmp_path_factory.mktemp("c_host") / "fmu_host"
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror",
                    f"-I{Path(fmpy.__file__).parent / 'c-code'}", str(HOST_SOURCE), "-ldl",
                    "-o", str(out)], check=True)
    return out


@pytest.fixture(scope="module")
def env() -> dict[str, str]:
    return {**CLEAN_ENV, **_fmu_environment(CLEAN_ENV)}


@pytest.fixture(scope="module")
def extracted(fmu_dir, tmp_path_factory) -> dict[str, list[str]]:
    """``{name: [folder, model id, GUID, steps, step size, vr of the first Real output]}``."""
    from fmpy import read_model_description

    root = tmp_path_factory.mktemp("lifecycle_fmus")
    args = {}
    for name in NAMES:
        fmu = fmu_dir / f"{name}.fmu"
        with zipfile.ZipFile(fmu) as archive:
            archive.extractall(root / name)
        md = read_model_description(str(fmu))
        output = next(v for v in md.modelVariables
                      if v.causality == "output" and v.type == "Real")
        args[name] = [str(root / name), md.coSimulation.modelIdentifier, md.guid, str(STEPS),
                      repr(md.defaultExperiment.stepSize), str(output.valueReference)]
    return args


def _run(host: Path, options: list[str], fmu_args: list[str], env: dict[str, str]):
    return subprocess.run([str(host), *options, *fmu_args], env=env, capture_output=True,
                          text=True, timeout=60)


def _assert_clean_exit(done, what: str) -> None:
    assert done.returncode == 0, f"{what}: exit {done.returncode}\n{done.stderr[-2000:]}"
    assert "free()" not in done.stderr and "corrupted" not in done.stderr, done.stderr
    assert math.isfinite(float(done.stdout))


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("name", NAMES)
def test_the_host_exits_cleanly(host, env, extracted, name, case):
    """Every FMU, every life cycle, three runs (two heaps): exit 0, the value printed, no abort."""
    for heap, extra in HEAPS.items():
        _assert_clean_exit(_run(host, CASES[case], extracted[name], {**env, **extra}),
                           f"{name}, {case}, {heap}")


def test_the_fmus_carry_the_patched_wrapper(fmu_dir, extracted):
    wrapper = native_wrapper.patched_wrapper()
    if wrapper is None:
        pytest.skip("the patched wrapper cannot be built here (see the warning)")
    prebuilt = native_wrapper.prebuilt_wrapper().read_bytes()
    for name, (folder, model_id, *_) in extracted.items():
        binary = (Path(folder) / "binaries" / "linux64" / f"{model_id}.so").read_bytes()
        assert binary == wrapper.read_bytes() != prebuilt, name


def test_the_prebuilt_wrapper_aborts_at_exit(host, env, extracted, tmp_path):
    """The control: pythonfmu's own binary, in the same FMU and the same host, aborts where the
    patched one exits 0 (so the cases above would catch the defect coming back)."""
    folder, model_id, *rest = extracted["ankle"]
    copy = tmp_path / "ankle_prebuilt"
    shutil.copytree(folder, copy)
    shutil.copyfile(native_wrapper.prebuilt_wrapper(),
                    copy / "binaries" / "linux64" / f"{model_id}.so")
    done = _run(host, ["--no-free"], [str(copy), model_id, *rest], {**env, **NO_TCACHE})
    assert done.returncode == -6, done.stderr  # SIGABRT
    assert "corrupted unsorted chunks" in done.stderr
    assert math.isfinite(float(done.stdout))  # ... after printing the right value


def test_valgrind_finds_no_invalid_access_in_the_wrapper(host, env, extracted):
    """Freeing and not freeing, unloading and exiting: no invalid access in the FMU's library
    (the prebuilt one reads freed memory in finalizePythonInterpreter at every exit)."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind not installed")
    _, model_id, *_ = extracted["ankle"]
    done = subprocess.run([valgrind, "--error-limit=no", str(host), "--loop", "2", "--no-free",
                           "--dlclose", *extracted["ankle"]], env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert [e for e in _valgrind_errors(done.stderr) if f"{model_id}.so" in e] == []


def _valgrind_errors(log: str) -> list[str]:
    """valgrind's error reports in ``log``, one string each (its lines without the pid)."""
    blocks, current = [], []
    for line in log.splitlines():
        text = re.sub(r"^==\d+== ?", "", line)
        if text.strip():
            current.append(text)
        elif current:
            blocks.append("\n".join(current))
            current = []
    kinds = ("Invalid ", "Use of uninitialised", "Conditional jump", "Mismatched free")
    return [block for block in blocks if block.startswith(kinds)]


def test_the_wrapper_is_compiled_once(monkeypatch):
    wrapper = native_wrapper.patched_wrapper()
    if wrapper is None:
        pytest.skip("the patched wrapper cannot be built here (see the warning)")
    built_at = wrapper.stat().st_mtime_ns
    monkeypatch.setattr(native_wrapper, "_built", {})  # a new process: only the cache remains
    assert native_wrapper.patched_wrapper() == wrapper
    assert wrapper.stat().st_mtime_ns == built_at


def _fmu_copy(fmu_dir: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "gait.fmu"
    shutil.copyfile(fmu_dir / "gait.fmu", copy)
    return copy


@pytest.mark.parametrize("cause, setup", [
    ("no C++ compiler", lambda mp: (mp.setenv("CXX", "/nonexistent/c++"),
                                    mp.setattr(shutil, "which", lambda name: None))),
    ("another pythonfmu", lambda mp: mp.setattr(native_wrapper, "PYTHONFMU_VERSION", "0.6.9")),
])
def test_without_the_patched_wrapper_the_prebuilt_one_stays(fmu_dir, tmp_path, monkeypatch,
                                                            cause, setup):
    """No compiler (or sources for another pythonfmu): one warning, ``None``, FMU untouched."""
    setup(monkeypatch)
    monkeypatch.setattr(native_wrapper, "_built", {})
    with pytest.warns(native_wrapper.NativeWrapperWarning) as caught:
        assert native_wrapper.patched_wrapper(tmp_path / "cache") is None
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    assert not (tmp_path / "cache").exists()

    fmu = _fmu_copy(fmu_dir, tmp_path)
    # An FMU holding pythonfmu's prebuilt binary, as pythonfmu builds it.
    with zipfile.ZipFile(fmu) as archive:
        member = next(n for n in archive.namelist() if n.startswith("binaries/linux64/"))
    from dropfoot.fmi.build import _rewrite_zip_member

    _rewrite_zip_member(fmu, member, native_wrapper.prebuilt_wrapper().read_bytes())
    before = fmu.read_bytes()
    monkeypatch.setattr(native_wrapper, "_built", {})
    with pytest.warns(native_wrapper.NativeWrapperWarning):
        assert not native_wrapper.install_patched_wrapper(fmu, _rewrite_zip_member,
                                                          tmp_path / "cache")
    assert fmu.read_bytes() == before


def test_an_fmu_without_the_prebuilt_binary_is_left_alone(fmu_dir, tmp_path):
    """Already patched (or not pythonfmu's binary): nothing is rewritten, nothing compiled."""
    if native_wrapper.patched_wrapper() is None:
        pytest.skip("the patched wrapper cannot be built here: the FMUs hold the prebuilt one")
    fmu = _fmu_copy(fmu_dir, tmp_path)
    calls = []
    assert not native_wrapper.install_patched_wrapper(fmu, lambda *a: calls.append(a),
                                                      tmp_path / "cache")
    assert calls == [] and not (tmp_path / "cache").exists()
