"""Build every FMU of the project from one commit: ``dropfoot build [--out DIR]``.

pythonfmu packages each FMU script with the ``dropfoot`` package under ``resources/``; this module
then completes the ``modelDescription.xml`` that pythonfmu leaves incomplete:

* ``UnitDefinitions`` and a ``unit`` (and display unit: deg, kPa, ...) on every Real variable,
* ``ModelStructure/InitialUnknowns`` for the calculated outputs (``fmpy validate`` requires it),
* the ``DefaultExperiment``: one gait cycle from t = 0, at the step the FMU is meant to run at
  (the master's default macro step; a controller's own sample period),
* the project version (pythonfmu writes the class's ``version``) and, in a vendor annotation,
  the git commit the FMUs were built from (``-dirty`` when the work tree had changes) and the
  FMU's role in the system (``dropfoot validate`` checks that role's contract).

Each FMU also carries ``resources/requirements.txt``: the packages its bundled code imports at run
time, with the version ranges of ``pyproject.toml``, for ``pythonfmu deploy`` or ``pip install
-r`` on another machine (pythonfmu itself is bundled in ``resources/``).

Each plant FMU also carries its RK4 substeps as generated C, compiled at build time into
``binaries/linux64/dropfoot_<subsystem>_rk4.so`` (:mod:`dropfoot.fmi.rk4_build`; its
``requirements.txt`` says so in a comment): without a C compiler the FMU is built without it and
runs the same substeps in Python.

A controller FMU can also be built from a parameter set (:func:`build_controller`, ``dropfoot
build --controller NAME --params FILE.ssv``): its parameters then start at the set's values,
declared in the modelDescription and carried in ``resources/start_values.json`` (read by
:class:`~dropfoot.fmi.slave.TableSlave`), with the set's file as ``resources/parameters.ssv`` and
its name, path and SHA-256 in the description and the vendor annotation.

Each FMU is written to a temporary file and moved into place, so a failed build leaves no
half-written FMU behind.
"""
from __future__ import annotations

import contextlib
import importlib.metadata
import io
import json
import os
import re
import shutil
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Sequence
from xml.dom import minidom
from xml.etree import ElementTree as ET

from cosim.files import replaced_atomically
from dropfoot._version import __version__
from dropfoot.model.units import unit_def

__all__ = ["FmuSource", "PLANT_FMUS", "ENVIRONMENT_FMUS", "CONTROLLER_FMUS", "ALL_FMUS",
           "build_fmu", "build_all", "build_mpc_fmu", "MPC_FMU",
           "MPC_RUNTIME_PACKAGES", "patch_model_description", "project_root_fmus",
           "default_experiment", "runtime_requirements", "FMU_RUNTIME_PACKAGES",
           "REQUIREMENTS_FILE", "build_controller", "controller_source", "PARAMETERS_FILE"]

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def project_root_fmus() -> Path:
    """Folder holding the FMU scripts (the ``fmus`` package, installed or in the checkout)."""
    import fmus

    return Path(fmus.__file__).resolve().parent


@dataclass(frozen=True)
class FmuSource:
    """One FMU to build: output file stem, script path relative to ``fmus/``, its subsystem and
    its role in the system (a key of :data:`dropfoot.system.contracts.CONTRACTS`)."""

    name: str
    script: str
    subsystem: str
    """``module:attribute`` of the :class:`~dropfoot.model.subsystems.Subsystem` (for the unit
    table)."""
    role: str | None = None
    """``None`` for an FMU that fills no slot of the system (test FMUs)."""


PLANT_FMUS: tuple[FmuSource, ...] = (
    FmuSource("muscle", "muscle/dropfoot_muscle_fmu.py",
              "dropfoot.model.subsystems:MUSCLE_SUBSYSTEM", "muscle"),
    FmuSource("pam_valve", "pam_valve/dropfoot_pam_valve_fmu.py",
              "dropfoot.model.subsystems:PAM_VALVE_SUBSYSTEM", "pam_valve"),
    FmuSource("ankle", "ankle/dropfoot_ankle_fmu.py", "dropfoot.model.subsystems:ANKLE_SUBSYSTEM",
              "ankle"),
)
ENVIRONMENT_FMUS: tuple[FmuSource, ...] = (
    FmuSource("gait", "gait/dropfoot_gait_fmu.py", "dropfoot.model.gait_environment:GAIT_SPEC",
              "gait"),
)
CONTROLLER_FMUS: tuple[FmuSource, ...] = tuple(
    FmuSource(f"controller_{n}", f"controller/dropfoot_controller_{n}_fmu.py",
              f"dropfoot.control.laws:{n.upper()}_SPEC", "controller")
    for n in ("hybrid", "fes", "pam", "none"))
ALL_FMUS = PLANT_FMUS + ENVIRONMENT_FMUS + CONTROLLER_FMUS
MPC_FMU = FmuSource("controller_mpc", "controller/dropfoot_controller_mpc_fmu.py",
                    "dropfoot.control.mpc.spec:MPC_SPEC", "controller")
"""The model-predictive controller (issue 13). Not in :data:`ALL_FMUS`: it needs casadi where it
runs (:data:`MPC_RUNTIME_PACKAGES`) and plugs in by path (``--controller
build/fmus/controller_mpc.fmu``); built by :func:`build_mpc_fmu`."""


def code_hash() -> str:
    """First 12 hex digits of the sha256 of the code an FMU bundles (every ``.py`` and data
    file of the package, and the FMU scripts), in a fixed order: two trees with the same hash
    build the same FMUs, whatever git says."""
    import hashlib

    digest = hashlib.sha256()
    for root in (PACKAGE_DIR, project_root_fmus()):
        for path in sorted(root.rglob("*")):
            bundled = path.suffix in {".py", ".csv"} and "__pycache__" not in path.parts
            if path.is_file() and bundled:
                digest.update(str(path.relative_to(root.parent)).encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def source_commit() -> str:
    """Git commit of the checkout being built (``unknown`` outside a git work tree) and, when
    the tree has uncommitted changes, ``-dirty-<code hash>``: FMUs built from a dirty tree are
    stale as soon as the code changes again (:func:`code_hash`)."""
    import subprocess

    def run(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=PACKAGE_DIR, capture_output=True, text=True,
                              check=True, timeout=10).stdout.strip()

    try:
        commit = run("rev-parse", "HEAD")
        dirty = bool(run("status", "--porcelain"))
    except (OSError, subprocess.SubprocessError):
        return f"unknown-{code_hash()}"
    return commit + (f"-dirty-{code_hash()}" if dirty else "")


def _load(path: str):
    module_name, attr = path.split(":")
    module = __import__(module_name, fromlist=[attr])
    return getattr(module, attr)


def subsystem_units(subsystem) -> dict[str, tuple[str, str | None]]:
    """``{fmi_name: (unit, display_unit)}`` for every variable of an FMU spec."""
    from dropfoot.fmi.slave import STATE_PREFIX

    units = {p.name: (p.unit, p.display_unit) for p in subsystem.parameters}
    units.update({s.name: (s.unit, s.display_unit) for s in subsystem.inputs + subsystem.outputs})
    locals_ = subsystem.states + getattr(subsystem, "memory", ())  # a Subsystem's FMU memory
    units.update({STATE_PREFIX + s.name: (s.unit, s.display_unit) for s in locals_})
    return units


def subsystem_starts(subsystem) -> dict[str, float]:
    """``{fmi_name: start}`` of the parameters (their defaults) and the inputs."""
    starts = {p.name: p.default for p in subsystem.parameters}
    starts.update({s.name: s.start for s in subsystem.inputs})
    return starts


DEFAULT_MACRO_STEP = 5e-3
"""The master's default macro step [s] (``dropfoot simulate --base-step``), which every FMU's
``DefaultExperiment`` declares unless the FMU samples at a period of its own: chosen as the
largest step that kept the 60-cycle hybrid run within 0.3° of the monolithic reference on issue
10's plant (0.21° at 5 ms, 1.4° at 6.25 ms), with the ankle's contact law and torque
extrapolation. On the default (plausible) plant it is 0.39° at 5 ms, 22x real time, and 0.057°
at 2.5 ms (two cycles): the PAM's braid friction couples to the ankle's speed across the FMU
boundary (docs/cosimulation.md)."""


def default_experiment(subsystem, values: Mapping[str, float] | None = None
                       ) -> dict[str, float]:
    """``DefaultExperiment`` attributes of an FMU spec: one gait cycle from t = 0.

    The step is the one the FMU is meant to run at: a spec with a ``sample_period`` parameter
    (the controllers, 40 Hz) runs at that period, every other at the master's default macro step.
    ``values`` (an FMU built from a parameter set) replace the defaults: its own cycle period
    and sample period.
    """
    from dropfoot.model.parameters import GAIT, defaults

    own = {**defaults(subsystem.parameters), **(values or {})}
    step = own.get("sample_period", DEFAULT_MACRO_STEP)
    period = own.get("cycle_period", defaults(GAIT)["cycle_period"])
    return {"startTime": 0.0, "stopTime": period, "stepSize": step}


MPC_RUNTIME_PACKAGES: tuple[str, ...] = ("numpy", "casadi")
"""What the MPC FMU's bundled code imports at run time: its prediction model and QP solver are
casadi's."""

FMU_RUNTIME_PACKAGES: tuple[str, ...] = ("numpy",)
"""Distributions the code bundled in an FMU imports at run time (``dropfoot.model.backend`` and
``dropfoot.model.gait`` import numpy); tests/system/test_validate.py runs every FMU's bundled
code alone and checks that it imports nothing else."""

REQUIREMENTS_FILE = "requirements.txt"
"""Name pythonfmu's ``deploy`` looks for in ``resources/``."""


def _normalise(name: str) -> str:
    """PEP 503 name: ``Dask_Distributed`` and ``dask-distributed`` are one distribution."""
    return re.sub(r"[-_.]+", "-", name).lower()


def runtime_requirements(packages: Iterable[str] = FMU_RUNTIME_PACKAGES,
                         notes: Sequence[str] = ()) -> str:
    """Text of the FMU's ``requirements.txt``: ``packages`` with the version ranges that
    ``pyproject.toml`` declares (read from the installed ``dropfoot`` metadata), then ``notes``
    as comment lines (what else the FMU carries, e.g. its generated integrator).

    Raises
    ------
    LookupError
        If a package is not a dependency of ``dropfoot`` (its range would be made up here).
    """
    declared = {}
    for requirement in importlib.metadata.requires("dropfoot") or []:
        if ";" in requirement:  # an extra's (tests) or a platform's: not a run-time need
            continue
        name = re.match(r"[A-Za-z0-9][A-Za-z0-9._-]*", requirement).group(0)
        declared[_normalise(name)] = requirement.strip()
    lines = [f"# Python packages the bundled dropfoot {__version__} code imports at run time.",
             "# Install them where the FMU runs: pythonfmu deploy -f THIS.fmu",
             "# or: unzip -p THIS.fmu resources/requirements.txt | pip install -r /dev/stdin"]
    for package in packages:
        key = _normalise(package)
        if key not in declared:
            raise LookupError(f"'{package}' is not a dependency of dropfoot in pyproject.toml")
        built_with = importlib.metadata.version(package)
        lines.append(f"{declared[key]}  # built with {built_with}")
    lines += [f"# {note}" for note in notes]
    return "\n".join(lines) + "\n"


def patch_model_description(xml_text: bytes, units: Mapping[str, tuple[str, str | None]],
                            version: str = __version__, commit: str = "unknown",
                            dependencies: Mapping[str, Sequence[str]] | None = None,
                            starts: Mapping[str, float] | None = None,
                            experiment: Mapping[str, float] | None = None,
                            role: str | None = None,
                            parameter_set: Mapping[str, str] | None = None) -> bytes:
    """Add unit definitions, variable units and initial unknowns to a modelDescription.xml.

    ``dependencies`` maps outputs to the inputs they depend on directly; it is written into
    ``ModelStructure/Outputs`` (absent: pythonfmu's default, every output depends on everything).
    ``starts`` rewrites start values with Python's shortest round-trip form: pythonfmu writes 16
    significant digits, which turns 0.69 into 0.6899999999999999.
    ``experiment`` replaces the ``DefaultExperiment`` attributes (see :func:`default_experiment`);
    ``role`` is recorded in the vendor annotation; so is ``parameter_set`` (``name``, ``path``,
    ``sha256`` of the set an FMU's start values came from), which the model description's
    ``description`` also states.

    Raises
    ------
    KeyError
        If a Real variable has no unit in ``units`` (every variable must declare one).
    """
    root = ET.fromstring(xml_text)
    root.set("version", version)
    if parameter_set:  # provenance in the one place every FMI tool shows
        own = (root.get("description") or "").rstrip(". ")
        root.set("description", f"{own}. Start values from parameter set "
                                f"{_set_label(parameter_set)}.".lstrip(". "))
    variables = root.find("ModelVariables")
    used: dict[str, set[str]] = {}
    output_indices = []
    for index, sv in enumerate(variables.findall("ScalarVariable"), start=1):
        name = sv.get("name")
        if sv.get("causality") == "output" and sv.get("initial") not in ("exact",):
            output_indices.append(index)
        real = sv.find("Real")
        if real is None:
            continue
        if name not in units:
            raise KeyError(f"variable '{name}' has no unit declared")
        unit, display = units[name]
        real.set("unit", unit)
        if starts and name in starts and real.get("start") is not None:
            real.set("start", repr(float(starts[name])))
        used.setdefault(unit, set())
        if display:
            if display not in unit_def(unit).display:
                raise KeyError(f"variable '{name}': display unit '{display}' not defined for "
                               f"unit '{unit}'")
            real.set("displayUnit", display)
            used[unit].add(display)

    unit_defs = ET.Element("UnitDefinitions")
    for unit in sorted(used):
        d = unit_def(unit)
        u_el = ET.SubElement(unit_defs, "Unit", name=unit)
        if d.exponents is not None:
            attrs = {k: str(v) for k, v in d.exponents.items()}
            if d.factor != 1.0:
                attrs["factor"] = repr(d.factor)
            ET.SubElement(u_el, "BaseUnit", attrs)
        for disp, (factor, offset) in d.display.items():
            attrs = {"name": disp, "factor": repr(factor)}
            if offset:
                attrs["offset"] = repr(offset)
            ET.SubElement(u_el, "DisplayUnit", attrs)
    # Schema order: ModelExchange/CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories...
    cosim_index = list(root).index(root.find("CoSimulation"))
    root.insert(cosim_index + 1, unit_defs)

    # Schema order: ... LogCategories, DefaultExperiment, VendorAnnotations, ModelVariables ...
    if experiment is not None:
        for old in root.findall("DefaultExperiment"):
            root.remove(old)
        root.insert(list(root).index(variables),
                    ET.Element("DefaultExperiment", {k: repr(float(v)) for k, v in
                                                     experiment.items()}))
    vendor = ET.Element("VendorAnnotations")
    tool = ET.SubElement(vendor, "Tool", name="dropfoot")
    build = {"version": version, "commit": commit, **({"role": role} if role else {})}
    build_element = ET.SubElement(tool, "Build", build)
    if parameter_set:  # inside Build: the schema allows one element per Tool
        ET.SubElement(build_element, "ParameterSet",
                      {k: str(v) for k, v in parameter_set.items() if v})
    root.insert(list(root).index(variables), vendor)

    structure = root.find("ModelStructure")
    if dependencies is not None:
        index_of = {sv.get("name"): i for i, sv in
                    enumerate(variables.findall("ScalarVariable"), start=1)}
        by_index = {i: n for n, i in index_of.items()}
        for unknown in structure.findall("Outputs/Unknown"):
            inputs = dependencies[by_index[int(unknown.get("index"))]]
            unknown.set("dependencies", " ".join(str(index_of[n]) for n in inputs))
            unknown.set("dependenciesKind", " ".join("dependent" for _ in inputs))
    for old in structure.findall("InitialUnknowns"):
        structure.remove(old)
    if output_indices:
        initial = ET.SubElement(structure, "InitialUnknowns")
        for index in output_indices:
            ET.SubElement(initial, "Unknown", index=str(index))
    pretty = minidom.parseString(ET.tostring(root, encoding="utf-8")).toprettyxml(
        indent="  ", encoding="UTF-8")
    return b"\n".join(line for line in pretty.splitlines() if line.strip())


def _set_label(parameter_set: Mapping[str, str]) -> str:
    """``'tuned' (tuned.ssv, sha256 1a2b3c4d5e6f...)``: how a description names a set."""
    where = [parameter_set[k] for k in ("path",) if parameter_set.get(k)]
    if parameter_set.get("sha256"):
        where.append(f"sha256 {parameter_set['sha256'][:12]}...")
    return f"'{parameter_set.get('name')}'" + (f" ({', '.join(where)})" if where else "")


def _rewrite_zip_member(fmu: Path, member: str, data: bytes) -> None:
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            payload = data if item.filename == member else src.read(item.filename)
            dst.writestr(item.filename, payload)
    os.replace(tmp, fmu)


FMU_PACKAGE_PARTS = ("__init__.py", "_version.py", "errors.py", "model", "control", "fmi")
"""What of the package an FMU bundles: the layers its script imports (the model, the control
laws, the slaves), never the simulators, studies or command line (tests check that the bundle
runs alone)."""


def _runtime_package(tmp: Path) -> Path:
    """A copy of the package holding only :data:`FMU_PACKAGE_PARTS`, under ``tmp``."""
    target = tmp / "bundle" / "dropfoot"
    target.mkdir(parents=True)
    skip = shutil.ignore_patterns("__pycache__", "*.pyc")
    for part in FMU_PACKAGE_PARTS:
        source = PACKAGE_DIR / part
        if source.is_dir():
            shutil.copytree(source, target / part, ignore=skip)
        else:
            shutil.copy2(source, target / part)
    return target


def _plant_subsystem(source: FmuSource):
    """The :class:`~dropfoot.model.subsystems.Subsystem` of a plant FMU, None for the others."""
    from dropfoot.model.subsystems import Subsystem

    spec = _load(source.subsystem) if source.subsystem else None
    return spec if isinstance(spec, Subsystem) else None


def build_fmu(source: FmuSource, out_dir: Path, units: Mapping[str, tuple[str, str | None]],
              extra_project_files: Iterable[Path] = (), commit: str | None = None,
              dependencies: Mapping[str, Sequence[str]] | None = None,
              starts: Mapping[str, float] | None = None,
              experiment: Mapping[str, float] | None = None,
              generated_integrator: bool = True,
              packages: Sequence[str] = FMU_RUNTIME_PACKAGES,
              parameter_set: Mapping[str, str] | None = None,
              file_name: str | None = None) -> Path:
    """Build one FMU into ``out_dir/<file_name or name>.fmu`` and return its path.

    ``resources/requirements.txt`` (:func:`runtime_requirements`) goes in with the project files.
    A plant FMU gets its generated integrator (:mod:`dropfoot.fmi.rk4_build`) unless
    ``generated_integrator`` is False or it cannot be compiled here (one warning).
    """
    from pythonfmu.builder import FmuBuilder

    from dropfoot.fmi.rk4_build import install_integrator, integrator_library, requirements_note

    script = project_root_fmus() / source.script
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plant = _plant_subsystem(source) if generated_integrator else None
    library = integrator_library(plant) if plant is not None else None
    notes = requirements_note(plant) if library is not None else []
    with tempfile.TemporaryDirectory(prefix="dropfoot_build_") as tmp:
        # A top-level project file lands in resources/, where `pythonfmu deploy` looks for it.
        requirements = Path(tmp, "project") / REQUIREMENTS_FILE
        requirements.parent.mkdir()
        requirements.write_text(runtime_requirements(packages, notes=notes),
                                encoding="utf-8")
        with contextlib.redirect_stdout(io.StringIO()):
            built = FmuBuilder.build_FMU(
                script, dest=tmp,
                project_files=[_runtime_package(Path(tmp)), requirements,
                               *extra_project_files],
                canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        built = Path(built)
        with zipfile.ZipFile(built) as zf:
            xml = zf.read("modelDescription.xml")
        xml = patch_model_description(xml, units, commit=commit or source_commit(),
                                      dependencies=dependencies, starts=starts,
                                      experiment=experiment, role=source.role,
                                      parameter_set=parameter_set)
        _rewrite_zip_member(built, "modelDescription.xml", xml)
        # -- native wrapper hook: pythonfmu's prebuilt linux64 binary crashes C hosts at exit;
        # put our exit shim in front of it (native/fmi_shim/README.md).
        from dropfoot.fmi.native_wrapper import install_exit_shim
        install_exit_shim(built)
        # -- end of native wrapper hook
        if library is not None:  # the plant's RK4 substeps in generated C (docs/cosimulation.md)
            install_integrator(built, plant, library)
        target = out_dir / f"{file_name or source.name}.fmu"
        with replaced_atomically(target) as staged:
            shutil.copyfile(built, staged)
    # pythonfmu leaves the script's folder on sys.path; keep the caller's path clean.
    with contextlib.suppress(ValueError):
        sys.path.remove(str(script.parent))
    return target


def build_all(out_dir: Path | str = Path("build/fmus"),
              generated_integrators: bool = True) -> list[Path]:
    """Build every FMU (plant, gait environment, controllers) into ``out_dir``; the plant FMUs
    with their generated integrators unless ``generated_integrators`` is False."""
    out_dir = Path(out_dir)
    commit = source_commit()  # one commit for all: FMUs that bundle different code must not mix
    paths = []
    for source in ALL_FMUS:
        subsystem = _load(source.subsystem)
        paths.append(build_fmu(source, out_dir, subsystem_units(subsystem), commit=commit,
                               dependencies=subsystem.direct_dependencies(),
                               starts=subsystem_starts(subsystem),
                               experiment=default_experiment(subsystem),
                               generated_integrator=generated_integrators))
    return paths


PARAMETERS_FILE = "parameters.ssv"
"""``resources/parameters.ssv`` of an FMU built from a parameter set: the set's file as given
(provenance of every value, the plant it was tuned on)."""


def controller_source(controller: str) -> FmuSource:
    """The :class:`FmuSource` of one of our controllers (``hybrid``, ``fes``, ``pam``,
    ``none``).

    Raises
    ------
    KeyError
        An unknown name.
    """
    source = next((s for s in CONTROLLER_FMUS if s.name == f"controller_{controller}"), None)
    if source is None:
        known = ", ".join(s.name.removeprefix("controller_") for s in CONTROLLER_FMUS)
        raise KeyError(f"unknown controller '{controller}' (known: {known})")
    return source


def build_controller(controller: str, out_dir: Path | str,
                     values: Mapping[str, float] | None = None,
                     parameter_set: Mapping[str, str] | None = None,
                     parameter_file: Path | None = None, file_name: str | None = None) -> Path:
    """Build one controller FMU, its parameters starting from ``values``.

    Parameters
    ----------
    controller
        ``hybrid``, ``fes``, ``pam`` or ``none``.
    out_dir
        Folder of the FMU.
    values
        ``{FMU parameter: value}`` (gains, valve times, ``cycle_period``, ``t_swing``...): the
        start values its modelDescription declares and ``resources/start_values.json`` carries
        (the slave reads them); the others keep the table defaults. None: every default.
    parameter_set
        ``name``, ``path`` and ``sha256`` of the set ``values`` came from, recorded in the
        modelDescription (description and vendor annotation).
    parameter_file
        The set's file, bundled as ``resources/parameters.ssv``.
    file_name
        Stem of the ``.fmu`` (default ``controller_<controller>``).

    Raises
    ------
    KeyError
        An unknown controller or parameter name.
    """
    from dropfoot.fmi.slave import START_VALUES_FILE

    source = controller_source(controller)
    spec = _load(source.subsystem)
    values = {k: float(v) for k, v in (values or {}).items()}
    unknown = sorted(set(values) - {p.name for p in spec.parameters})
    if unknown:
        raise KeyError(f"controller '{controller}' has no parameter(s) {', '.join(unknown)}")
    starts = {**subsystem_starts(spec), **values}
    with tempfile.TemporaryDirectory(prefix="dropfoot_params_") as tmp:
        extra = []
        if values:
            extra.append(Path(tmp, START_VALUES_FILE))
            extra[-1].write_text(json.dumps({"parameters": values, "parameter_set": dict(
                parameter_set or {})}, indent=1) + "\n", encoding="utf-8")
        if parameter_file is not None:
            extra.append(Path(tmp, PARAMETERS_FILE))
            shutil.copyfile(parameter_file, extra[-1])
        return build_fmu(source, Path(out_dir), subsystem_units(spec), extra_project_files=extra,
                         dependencies=spec.direct_dependencies(), starts=starts,
                         experiment=default_experiment(spec, values),
                         parameter_set=parameter_set, file_name=file_name)


def build_mpc_fmu(out_dir: Path | str = Path("build/fmus")) -> Path:
    """Build ``controller_mpc.fmu`` into ``out_dir`` (:data:`MPC_FMU`): the model-predictive
    controller, whose requirements are :data:`MPC_RUNTIME_PACKAGES`."""
    spec = _load(MPC_FMU.subsystem)
    return build_fmu(MPC_FMU, Path(out_dir), subsystem_units(spec),
                     dependencies=spec.direct_dependencies(), starts=subsystem_starts(spec),
                     experiment=default_experiment(spec), generated_integrator=False,
                     packages=MPC_RUNTIME_PACKAGES)
