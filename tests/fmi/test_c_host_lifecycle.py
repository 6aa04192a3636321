"""A C host puts every FMU through the life cycles tools use, and the process exits cleanly.

pythonfmu 0.7.0's prebuilt wrapper releases a freed block again when the process exits (it is
never unloaded, so ``dlclose`` changes nothing): ``free(): corrupted unsorted chunks``, SIGABRT
after the results are printed. The FMUs carry our exit shim (``native/fmi_shim``, see its
README) as ``binaries/linux64/<id>.so`` in front of the unmodified wrapper. The host of
tests/fmi/c_host/fmu_host.c runs 50 instances one after the other, exits without
``fmi2FreeInstance``, ``dlclose``s the library, or plays a Python host (starts and finalizes the
interpreter itself, as fmpy's process does); each run must exit 0.

Whether the old use-after-free aborts depends on where the freed block lands in malloc's bins,
which shifts with every allocation before it: with the default heap it aborted in about one run
in four of tests/fmi/test_fmu_env.py. So every case runs under several heap layouts: the FMU
folder is reached through links of different name lengths (its path is copied into many
allocations) and glibc's per-thread cache is on, off or one deep. Under these layouts the
prebuilt wrapper aborts (:func:`test_the_prebuilt_wrapper_aborts_under_these_layouts` keeps the
detector honest); where valgrind is installed it checks the shim and the wrapper behind it for
invalid accesses, and shows the prebuilt wrapper's one.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from fmu_harness import C_HOST_SOURCE, compile_c

from dropfoot.fmi import host_env, native_wrapper
from dropfoot.fmi.build import ALL_FMUS, PLANT_FMUS

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the C host and the exit shim are Linux only")

CLEAN_ENV = {"PATH": "/usr/bin:/bin", "LC_ALL": "C"}
STEPS = 10
NAMES = [source.name for source in ALL_FMUS]
WRAPPER_FILE = Path(native_wrapper.WRAPPER_MEMBER).name

TCACHE = {"default heap": None, "no tcache": "glibc.malloc.tcache_count=0",
          "tcache of one": "glibc.malloc.tcache_count=1"}
PADS = (0, 24, 48, 72)
"""Extra characters in the FMU folder's path (through a link), one heap layout each."""
LAYOUTS = [(pad, tcache) for pad in PADS for tcache in TCACHE]
QUICK_LAYOUTS = [(0, "default heap"), (24, "no tcache"), (48, "tcache of one")]

CASES = {
    "fmi2FreeInstance, then exit": [],
    "exit without fmi2FreeInstance": ["--no-free"],
    "dlclose at the end": ["--loop", "2", "--dlclose"],
    "dlclose with a live instance": ["--no-free", "--dlclose"],
    "Python host, freed": ["--host-python", "--loop", "2", "--dlclose"],
    "Python host, live instance": ["--host-python", "--no-free"],
}


@pytest.fixture(scope="module")
def host(tmp_path_factory) -> Path:
    return compile_c(C_HOST_SOURCE, tmp_path_factory.mktemp("c_host") / "fmu_host")


@pytest.fixture(scope="module")
def env() -> dict[str, str]:
    return {**CLEAN_ENV, **host_env.fmu_environment(CLEAN_ENV)}


@pytest.fixture(scope="module")
def shim() -> Path:
    built = native_wrapper.exit_shim()
    if built is None:
        pytest.skip("the exit shim cannot be built here (see the warning)")
    return built


def _link_pads(folder: Path) -> None:
    for pad in PADS:
        if pad:
            Path(f"{folder}{'_' * pad}").symlink_to(folder)


def _extract(fmu: Path, folder: Path) -> list[str]:
    """Unzip ``fmu`` into ``folder``, link it under every padded name; the host's arguments after
    the folder: model id, GUID, steps, step size, vr of the first Real output."""
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as archive:
        archive.extractall(folder)
    _link_pads(folder)
    md = read_model_description(str(fmu))
    output = next(v for v in md.modelVariables if v.causality == "output" and v.type == "Real")
    return [md.coSimulation.modelIdentifier, md.guid, str(STEPS),
            repr(md.defaultExperiment.stepSize), str(output.valueReference)]


@pytest.fixture(scope="module")
def extracted(fmu_dir, tmp_path_factory) -> dict[str, tuple[Path, list[str]]]:
    """``{name: (extracted folder, the host's other arguments)}`` for every FMU."""
    root = tmp_path_factory.mktemp("lifecycle")
    return {name: (root / name, _extract(fmu_dir / f"{name}.fmu", root / name))
            for name in NAMES}


@pytest.fixture(scope="module")
def prebuilt_ankle(extracted, tmp_path_factory) -> Path:
    """The ankle FMU as pythonfmu builds it: its prebuilt wrapper as ``<id>.so``, no shim."""
    folder, (model_id, *_) = extracted["ankle"]
    prebuilt = tmp_path_factory.mktemp("prebuilt") / "ankle"
    shutil.copytree(folder, prebuilt)
    binaries = prebuilt / "binaries" / "linux64"
    shutil.copyfile(native_wrapper.prebuilt_wrapper(), binaries / f"{model_id}.so")
    (binaries / WRAPPER_FILE).unlink(missing_ok=True)
    _link_pads(prebuilt)
    return prebuilt


def _run_layouts(host, options, folder, args, env, layouts):
    """Run the host once per heap layout (in parallel); ``[(layout, CompletedProcess)]``."""
    def run(layout):
        pad, tcache = layout
        extra = {"GLIBC_TUNABLES": TCACHE[tcache]} if TCACHE[tcache] else {}
        return layout, subprocess.run([str(host), *options, f"{folder}{'_' * pad}", *args],
                                      env={**env, **extra}, capture_output=True, text=True,
                                      timeout=60)

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        return list(pool.map(run, layouts))


def _assert_clean_exits(runs, what: str) -> None:
    for (pad, tcache), done in runs:
        where = f"{what}; path +{pad} characters, {tcache}"
        assert done.returncode == 0, f"{where}: exit {done.returncode}\n{done.stderr[-2000:]}"
        assert "free()" not in done.stderr and "corrupted" not in done.stderr, where
        assert "fmi2_exit_shim" not in done.stderr, where  # the shim's own complaints
        assert math.isfinite(float(done.stdout)), where


@pytest.mark.parametrize("name", NAMES)
def test_50_instances_in_one_process(host, env, extracted, name):
    """Instantiate, step, terminate and free each FMU 50 times in one process, then dlclose:
    every instance reads the same value (the host checks), and the process exits 0."""
    folder, args = extracted[name]
    _assert_clean_exits(_run_layouts(host, ["--loop", "50", "--dlclose"], folder, args, env,
                                     QUICK_LAYOUTS), f"{name}, 50 instances")


@pytest.mark.parametrize("case", ["exit without fmi2FreeInstance", "dlclose with a live instance",
                                  "Python host, live instance"])
@pytest.mark.parametrize("name", NAMES)
def test_every_fmu_survives_the_exit_paths(host, env, extracted, name, case):
    folder, args = extracted[name]
    _assert_clean_exits(_run_layouts(host, CASES[case], folder, args, env, QUICK_LAYOUTS),
                        f"{name}, {case}")


@pytest.mark.parametrize("case", CASES)
def test_every_heap_layout(host, env, extracted, case):
    """The ankle FMU under all the layouts, where the prebuilt wrapper aborts in many."""
    folder, args = extracted["ankle"]
    _assert_clean_exits(_run_layouts(host, CASES[case], folder, args, env, LAYOUTS),
                        f"ankle, {case}")


def test_the_fmus_carry_the_shim_in_front_of_the_prebuilt_wrapper(shim, extracted):
    """The shim as <id>.so, pythonfmu's wrapper beside it and, in a plant FMU, its generated
    integrator (docs/cosimulation.md): nothing else in binaries/linux64."""
    prebuilt = native_wrapper.prebuilt_wrapper().read_bytes()
    plants = {source.name for source in PLANT_FMUS}
    for name, (folder, (model_id, *_)) in extracted.items():
        binaries = folder / "binaries" / "linux64"
        assert (binaries / f"{model_id}.so").read_bytes() == shim.read_bytes(), name
        assert (binaries / WRAPPER_FILE).read_bytes() == prebuilt, name  # unmodified
        integrator = [f"dropfoot_{name}_rk4.so"] if name in plants else []
        expected = [f"{model_id}.so", WRAPPER_FILE, *integrator]
        assert sorted(p.name for p in binaries.iterdir()) == sorted(expected), name


def _readelf(*options: str, binary: Path) -> str:
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf not installed")
    return subprocess.run([readelf, "-W", *options, str(binary)], capture_output=True,
                          text=True, check=True).stdout


def _exports(binary: Path) -> set[str]:
    """The functions ``binary`` defines in its dynamic symbol table."""
    rows = (line.split() for line in _readelf("--dyn-syms", binary=binary).splitlines())
    return {row[7].split("@")[0] for row in rows
            if len(row) >= 8 and row[3] == "FUNC" and row[6] != "UND"}


def _glibc_needed(binary: Path) -> tuple[int, ...]:
    """The newest GLIBC_x.y symbol version ``binary`` needs."""
    found = re.findall(r"GLIBC_(\d+(?:\.\d+)+)", _readelf("-V", binary=binary))
    return max(tuple(map(int, v.split("."))) for v in found)


def test_the_shim_forwards_every_fmi2_function_and_needs_the_wrapper(shim):
    """Exactly the wrapper's fmi2 functions; the wrapper as a load-time dependency next to it;
    never unloaded (like the wrapper); no newer glibc than the wrapper needs."""
    prebuilt = native_wrapper.prebuilt_wrapper()
    wanted = {name for name in _exports(prebuilt) if name.startswith("fmi2")}
    assert len(wanted) == 34  # FMI 2.0's common and co-simulation functions
    assert _exports(shim) == wanted
    dynamic = _readelf("-d", binary=shim)
    assert f"Shared library: [$ORIGIN/{WRAPPER_FILE}]" in dynamic
    assert re.search(r"FLAGS_1\).*NODELETE", dynamic)
    assert _glibc_needed(shim) <= _glibc_needed(prebuilt)


def test_the_shim_source_compiles_without_warnings(tmp_path):
    """The shim's definitions agree with fmi2Functions.h's declarations, strictly checked."""
    compiler = shutil.which("gcc")
    if compiler is None or native_wrapper.exit_shim() is None:
        pytest.skip("gcc not found or the shim cannot be built here")
    stub_source = tmp_path / "stub.c"
    stub_source.write_text("typedef int stub;\n")
    subprocess.run(native_wrapper.stub_command(compiler, tmp_path / "stub.so", stub_source),
                   check=True)
    done = subprocess.run(native_wrapper.compile_command(
        compiler, tmp_path / "shim.so", tmp_path / "stub.so",
        extra=("-Wextra", "-Wpedantic", "-Wconversion", "-Werror")),
        capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_the_prebuilt_wrapper_aborts_under_these_layouts(host, env, extracted, prebuilt_ankle):
    """The control: pythonfmu's own binary, in the same FMU and host, aborts under some of the
    layouts where the shimmed one always exits 0, so the tests above would catch the defect. It
    aborts after printing the very value the shimmed FMU prints."""
    folder, args = extracted["ankle"]
    [(_, shimmed)] = _run_layouts(host, [], folder, args, env, [(0, "default heap")])
    runs = [done for _, done in _run_layouts(host, CASES["exit without fmi2FreeInstance"],
                                             prebuilt_ankle, args, env, LAYOUTS)]
    crashed = [done for done in runs if done.returncode < 0]  # SIGABRT from malloc's checks
    assert crashed, "the prebuilt wrapper exited 0 under every layout"
    assert all("corrupt" in done.stderr for done in crashed)  # free(): corrupted unsorted ...
    assert {done.stdout for done in runs} == {shimmed.stdout}  # printed before the abort


def _valgrind(host, env, folder, args, options) -> list[str]:
    """valgrind's error reports that name the FMU's libraries (the shim or the wrapper)."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind not installed")
    done = subprocess.run([valgrind, "--error-limit=no", str(host), *options, str(folder),
                           *args], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    ours = (f"{args[0]}.so", WRAPPER_FILE)
    return [e for e in _valgrind_errors(done.stderr) if any(name in e for name in ours)]


@pytest.mark.parametrize("case", ["C host", "Python host"])
def test_valgrind_finds_no_invalid_access_in_the_fmu(host, env, extracted, case):
    """Freeing and not freeing, unloading and exiting, with the interpreter started by the
    wrapper (a C host) or already running (a Python host): no invalid access in the shim or the
    wrapper behind it."""
    folder, args = extracted["ankle"]
    options = ["--loop", "2", "--no-free", "--dlclose"]
    options = options if case == "C host" else ["--host-python", *options]
    assert _valgrind(host, env, folder, args, options) == []


def test_valgrind_sees_the_prebuilt_wrapper_read_freed_memory(host, env, extracted,
                                                              prebuilt_ankle):
    """The control, under a Python host, where the interpreter is gone before exit() (the case
    for which the shim's handler needs no guard): the prebuilt wrapper reads the freed block in
    finalizePythonInterpreter, called from its library destructor."""
    _, args = extracted["ankle"]
    errors = _valgrind(host, env, prebuilt_ankle, args, ["--host-python", "--no-free"])
    assert any(e.startswith("Invalid read") and "finalizePythonInterpreter" in e
               and "free'd" in e for e in errors), errors


def _valgrind_errors(log: str) -> list[str]:
    """valgrind's error reports in ``log``, one string each (its lines without the pid). The
    host's own lines (the FMU's log messages it prints to stderr) are not valgrind's: skipped."""
    blocks, current = [], []
    for line in log.splitlines():
        if not re.match(r"==\d+==", line):
            continue
        text = re.sub(r"^==\d+== ?", "", line)
        if text.strip():
            current.append(text)
        elif current:
            blocks.append("\n".join(current))
            current = []
    kinds = ("Invalid ", "Use of uninitialised", "Conditional jump", "Mismatched free")
    return [block for block in blocks if block.startswith(kinds)]


def test_the_shim_is_compiled_once(shim, monkeypatch):
    built_at = shim.stat().st_mtime_ns
    monkeypatch.setattr(native_wrapper, "_built", {})  # a new process: only the cache remains
    assert native_wrapper.exit_shim() == shim
    assert shim.stat().st_mtime_ns == built_at


def _prebuilt_fmu(fmu_dir: Path, tmp_path: Path) -> Path:
    """gait.fmu as pythonfmu builds it: the prebuilt wrapper as ``<id>.so``, no shim."""
    copy = tmp_path / "gait.fmu"
    with zipfile.ZipFile(fmu_dir / "gait.fmu") as src, zipfile.ZipFile(copy, "w") as dst:
        for item in src.infolist():
            if item.filename == native_wrapper.WRAPPER_MEMBER:
                continue
            data = src.read(item)
            if item.filename.startswith("binaries/linux64/"):
                data = native_wrapper.prebuilt_wrapper().read_bytes()
            dst.writestr(item, data)
    return copy


def test_install_puts_the_shim_in_front(shim, fmu_dir, tmp_path):
    """What build_fmu does: the archive gains the wrapper under its own name, ``<id>.so``
    becomes the shim, every other member stays as it was."""
    fmu = _prebuilt_fmu(fmu_dir, tmp_path)
    with zipfile.ZipFile(fmu) as archive:
        before = {item.filename: archive.read(item) for item in archive.infolist()}
    assert native_wrapper.install_exit_shim(fmu, shim.parent)
    with zipfile.ZipFile(fmu) as archive:
        after = {item.filename: archive.read(item) for item in archive.infolist()}
    member = next(name for name in before if name.startswith("binaries/linux64/"))
    assert after.pop(native_wrapper.WRAPPER_MEMBER) == before[member]
    assert after.pop(member) == shim.read_bytes()
    before.pop(member)
    assert after == before
    assert not native_wrapper.install_exit_shim(fmu, shim.parent)  # once only


@pytest.mark.parametrize("cause, setup", [
    ("no C compiler", lambda mp: (mp.setenv("CC", "/nonexistent/cc"),
                                  mp.setattr(shutil, "which", lambda name: None))),
    ("another pythonfmu", lambda mp: mp.setattr(native_wrapper, "PYTHONFMU_VERSION", "0.6.9")),
])
def test_without_the_shim_the_prebuilt_wrapper_stays(fmu_dir, tmp_path, monkeypatch, cause,
                                                     setup):
    """No compiler (or an unchecked pythonfmu): one warning, ``None``, FMU untouched."""
    fmu = _prebuilt_fmu(fmu_dir, tmp_path)
    before = fmu.read_bytes()
    setup(monkeypatch)
    monkeypatch.setattr(native_wrapper, "_built", {})
    with pytest.warns(native_wrapper.NativeWrapperWarning) as caught:
        assert native_wrapper.exit_shim(tmp_path / "cache") is None
    assert len(caught) == 1 and "\n" not in str(caught[0].message)
    assert not (tmp_path / "cache").exists()

    monkeypatch.setattr(native_wrapper, "_built", {})
    with pytest.warns(native_wrapper.NativeWrapperWarning):
        assert not native_wrapper.install_exit_shim(fmu, tmp_path / "cache")
    assert fmu.read_bytes() == before


def test_an_fmu_without_the_prebuilt_binary_is_left_alone(fmu_dir, tmp_path, monkeypatch):
    """Already shimmed (or not pythonfmu's binary): nothing is rewritten, nothing compiled."""
    if native_wrapper.exit_shim() is None:
        pytest.skip("the exit shim cannot be built here: the FMUs hold the prebuilt wrapper")
    fmu = tmp_path / "gait.fmu"
    shutil.copyfile(fmu_dir / "gait.fmu", fmu)
    before = fmu.read_bytes()
    monkeypatch.setattr(native_wrapper, "_built", {})
    assert not native_wrapper.install_exit_shim(fmu, tmp_path / "cache")
    assert fmu.read_bytes() == before and not (tmp_path / "cache").exists()
