"""The plant FMUs' generated integrators: compiled at build time, loaded with ctypes at run time.

* the compiled library gives the pure-Python path's numbers bit for bit (every subsystem, held
  and ramped inputs, random parameters, chunked calls, a long chained run);
* the FMUs built with it say so in their log and give exactly the co-simulation results of FMUs
  built without it (no C compiler at build time: one warning, no library, the Python path);
* a corrupt, foreign or stale library is refused at run time (one warning in the FMU's log) and
  the FMU runs in Python with the same results;
* the bundled FMU still needs only numpy: tests/system/test_validate.py runs it in a bare
  interpreter and checks that it used its library.
"""
from __future__ import annotations

import dataclasses
import importlib
import re
import shutil
import subprocess
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract
from fmu_harness import Driven, scenario
from rk4_cases import random_inputs, random_parameters, random_state

from cosim import Master
from dropfoot.fmi import rk4_build
from dropfoot.fmi.build import (
    PLANT_FMUS,
    REQUIREMENTS_FILE,
    build_fmu,
    default_experiment,
    subsystem_starts,
    subsystem_units,
)
from dropfoot.fmi.rk4_library import GeneratedIntegrator, library_member
from dropfoot.fmi.slave import SubsystemSlave
from dropfoot.model.codegen import find_compiler
from dropfoot.model.parameters import make_params
from dropfoot.model.rk4 import GENERATED_CHUNK, integrate
from dropfoot.model.rk4_codegen import compile_integrator
from dropfoot.model.subsystems import SUBSYSTEMS
from dropfoot.system.orthosis import controller_multiple, orthosis_system

NAMES = [source.name for source in PLANT_FMUS]
USED = "RK4 substeps in the generated integrator"
PYTHON = "RK4 substeps in Python"


@pytest.fixture(scope="module")
def libraries() -> dict[str, Path]:
    if find_compiler() is None:
        pytest.skip("no C compiler")
    return {name: compile_integrator(SUBSYSTEMS[name]) for name in NAMES}


# -- the library against the Python path --------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("held", [True, False], ids=["held", "ramped"])
def test_compiled_library_equals_the_python_path_bit_for_bit(libraries, name, held):
    sub = SUBSYSTEMS[name]
    rng = np.random.default_rng(len(name) + 100 * held)
    for case, n in enumerate((1, 2, 5, GENERATED_CHUNK, GENERATED_CHUNK + 1,
                              3 * GENERATED_CHUNK + 2) * 3):
        p = random_parameters(sub, rng)
        generated = GeneratedIntegrator(libraries[name], sub, p)
        x, (u0, du) = random_state(sub, p, rng), random_inputs(sub, rng)
        du_or_none = None if held else du
        dt = float(rng.uniform(1e-4, 1e-3))
        python = integrate(sub, x, u0, du_or_none, p, dt, n)
        assert generated(x, u0, du_or_none, dt, n) == python, (case, n)


@pytest.mark.parametrize("name", NAMES)
def test_a_long_chained_run_stays_identical(libraries, name):
    """2 s of 1 ms steps, each from the state the last one left, with changing ramped inputs:
    not a single bit apart at the end (round-off cannot accumulate into a drift)."""
    sub = SUBSYSTEMS[name]
    rng = np.random.default_rng(11)
    p = make_params(sub.parameters)
    generated = GeneratedIntegrator(libraries[name], sub, p)
    a = b = [float(v) for v in sub.initial_state(p)]
    for _ in range(2000):
        u0, du = random_inputs(sub, rng)
        a, b = generated(a, u0, du, 5e-4, 2), integrate(sub, b, u0, du, p, 5e-4, 2)
    assert a == b


def test_a_library_built_from_other_equations_is_refused(libraries, tmp_path):
    """Same name and sizes, other derivatives: the self-check refuses it."""
    real = SUBSYSTEMS["ankle"]
    other = dataclasses.replace(real, derivatives=lambda x, u, p, ops: [x[1], u[0] - x[1]])
    stale = compile_integrator(other, cache=tmp_path)
    with pytest.raises(ValueError, match="built from other code"):
        GeneratedIntegrator(stale, real, make_params(real.parameters))


def test_a_library_of_another_subsystem_is_refused(libraries):
    with pytest.raises(ValueError, match="lacks a symbol"):
        GeneratedIntegrator(libraries["muscle"], SUBSYSTEMS["ankle"],
                            make_params(SUBSYSTEMS["ankle"].parameters))


def test_a_failing_compiler_builds_without_the_library(monkeypatch):
    monkeypatch.setattr(rk4_build, "find_compiler", lambda: "/bin/false")
    with pytest.warns(rk4_build.GeneratedIntegratorWarning, match="false failed"):
        assert rk4_build.integrator_library(SUBSYSTEMS["ankle"]) is None


# -- the FMUs ----------------------------------------------------------------------------------
def _build_plants(out: Path) -> dict[str, Path]:
    built = {}
    for source in PLANT_FMUS:
        sub = SUBSYSTEMS[source.name]
        built[source.name] = build_fmu(source, out, subsystem_units(sub),
                                       dependencies=sub.direct_dependencies(),
                                       starts=subsystem_starts(sub),
                                       experiment=default_experiment(sub))
    return built


@pytest.fixture(scope="module")
def without_compiler(tmp_path_factory) -> tuple[dict[str, Path], list[warnings.WarningMessage]]:
    """The plant FMUs built where no C compiler is found, and the warnings of that build."""
    out = tmp_path_factory.mktemp("python_plant")
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mp.setattr(rk4_build, "find_compiler", lambda: None)
        built = _build_plants(out)
    return built, [w for w in caught if w.category is rk4_build.GeneratedIntegratorWarning]


@pytest.mark.parametrize("name", NAMES)
def test_the_fmus_carry_and_use_their_library(fmu_dir, name):
    with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as archive:
        assert library_member(SUBSYSTEMS[name]) in archive.namelist()
        requirements = archive.read(f"resources/{REQUIREMENTS_FILE}").decode()
    assert f"# {library_member(SUBSYSTEMS[name])}" in requirements
    fmu = Driven(fmu_dir / f"{name}.fmu", "plant").initialize()
    fmu.close()
    assert fmu.messages == [(0, f"plant: {USED} {library_member(SUBSYSTEMS[name])}")]


def test_without_a_compiler_one_warning_per_fmu_and_no_library(without_compiler):
    built, caught = without_compiler
    assert [str(w.message).split()[0] for w in caught] == NAMES
    assert all("no C compiler found" in str(w.message) for w in caught)
    for name, fmu in built.items():
        with zipfile.ZipFile(fmu) as archive:
            assert library_member(SUBSYSTEMS[name]) not in archive.namelist()
            assert "rk4" not in archive.read(f"resources/{REQUIREMENTS_FILE}").decode()
        driven = Driven(fmu, "plant").initialize()
        driven.close()
        assert [(s, m.split(" (")[0]) for s, m in driven.messages] == [(0, f"plant: {PYTHON}")]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("h", [1e-3, 5e-3])
def test_fmus_with_and_without_the_library_give_identical_outputs(fmu_dir, without_compiler,
                                                                  name, h):
    """Outputs and states after every step, bit for bit (5 ms: several substeps per call)."""
    sub = SUBSYSTEMS[name]
    inputs, outputs = [s.name for s in sub.inputs], [s.name for s in sub.outputs]
    outputs += ["state." + s.name for s in sub.states]
    _, u = scenario(name, 1.0, h)
    runs = []
    for fmu in (fmu_dir / f"{name}.fmu", without_compiler[0][name]):
        driven = Driven(fmu).initialize()
        runs.append(driven.run(u, inputs, outputs, h))
        driven.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_cosimulation_is_identical_with_and_without_the_libraries(fmu_dir, without_compiler,
                                                                  tmp_path):
    """The whole orthosis, one gait cycle of the hybrid controller at 1 ms and 5 ms: every
    recorded column equal."""
    python_dir = tmp_path / "python"
    shutil.copytree(fmu_dir, python_dir)
    for name, fmu in without_compiler[0].items():
        shutil.copyfile(fmu, python_dir / f"{name}.fmu")
    for h in (1e-3, 5e-3):
        results = []
        for folder in (fmu_dir, python_dir):
            system = orthosis_system(folder, folder / "controller_hybrid.fmu")
            with Master(system, h, multiples={"controller": controller_multiple(0.025, h)},
                        record_interval=5e-3) as master:
                results.append(master.run(1.1))
        assert results[0].columns.tolist() == results[1].columns.tolist()
        np.testing.assert_array_equal(results[0].to_numpy(), results[1].to_numpy())


def _with_member(fmu: Path, target: Path, member: str, data: bytes) -> Path:
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, data if item.filename == member else src.read(item))
    return target


@pytest.mark.parametrize("defect", ["corrupt", "another subsystem's"])
def test_a_bad_library_in_the_fmu_falls_back_to_python_with_one_warning(
        fmu_dir, without_compiler, tmp_path, defect):
    """The FMU logs why it does not use the library (fmi2Warning, once) and gives exactly the
    outputs of the FMU built without one."""
    member = library_member(SUBSYSTEMS["ankle"])
    with zipfile.ZipFile(fmu_dir / "muscle.fmu") as archive:
        foreign = archive.read(library_member(SUBSYSTEMS["muscle"]))
    data = b"\x7fELF, but not really" if defect == "corrupt" else foreign
    broken = _with_member(fmu_dir / "ankle.fmu", tmp_path / "ankle.fmu", member, data)
    sub = SUBSYSTEMS["ankle"]
    inputs, outputs = [s.name for s in sub.inputs], [s.name for s in sub.outputs]
    _, u = scenario("ankle", 0.5, 1e-3)
    runs, logs = [], []
    for fmu in (broken, without_compiler[0]["ankle"]):
        driven = Driven(fmu, "ankle").initialize()
        runs.append(driven.run(u, inputs, outputs, 1e-3))
        driven.close()
        logs.append(driven.messages)
    [(status, message)] = logs[0]
    assert status == 1  # fmi2Warning
    assert message.startswith(f"ankle: generated integrator {member} not used (")
    assert message.endswith(f"); {PYTHON}")
    assert [status for status, _ in logs[1]] == [0]
    np.testing.assert_array_equal(runs[0], runs[1])


# -- the slave in-process: inputs ramped over the step (the seam _input_ramp) -------------------
def _slave_class(source) -> type[SubsystemSlave]:
    module = importlib.import_module("fmus." + source.script[:-3].replace("/", "."))
    return next(c for c in vars(module).values() if isinstance(c, type)
                and issubclass(c, SubsystemSlave) and c.__module__ == module.__name__)


@pytest.mark.parametrize("source", PLANT_FMUS, ids=NAMES)
def test_ramped_inputs_give_identical_steps_in_the_library_and_in_python(fmu_dir, tmp_path,
                                                                         source):
    """A subclass that ramps its inputs over each step (as an extrapolating FMU does): the
    slave with its library and the slave without give the same states step after step."""
    rng = np.random.default_rng(5)
    rates = random_inputs(SUBSYSTEMS[source.name], rng)[1]

    class Ramped(_slave_class(source)):
        def _input_ramp(self, step_size):
            return list(self._u), rates

    resources = Path(extract(str(fmu_dir / f"{source.name}.fmu"), str(tmp_path))) / "resources"
    slaves = [Ramped(instance_name="a", resources=str(resources)),
              Ramped(instance_name="b", resources=None)]
    for slave in slaves:
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
    assert [s.integrator for s in slaves] == ["generated", "python"]
    for k in range(200):
        u = random_inputs(SUBSYSTEMS[source.name], rng)[0]
        for slave in slaves:
            slave._u = list(u)
            assert slave.do_step(k * 2e-3, 2e-3)
        assert slaves[0]._x == slaves[1]._x, k


@pytest.mark.parametrize("name", NAMES)
def test_the_library_needs_only_the_c_library(libraries, name):
    """Its only dependencies are libc and libm, with no newer glibc than pythonfmu's wrapper
    needs (the FMU's floor stays the wrapper's)."""
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf not installed")
    from dropfoot.fmi.native_wrapper import prebuilt_wrapper

    def read(*options, binary):
        return subprocess.run([readelf, "-W", *options, str(binary)], capture_output=True,
                              text=True, check=True).stdout

    def glibc(binary):
        found = re.findall(r"GLIBC_(\d+(?:\.\d+)+)", read("-V", binary=binary))
        return max(tuple(map(int, v.split("."))) for v in found)

    needed = set(re.findall(r"\(NEEDED\).*\[(.+)\]", read("-d", binary=libraries[name])))
    assert needed <= {"libc.so.6", "libm.so.6"}
    assert glibc(libraries[name]) <= glibc(prebuilt_wrapper())
