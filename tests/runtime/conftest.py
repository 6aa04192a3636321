"""Fixtures of the runtime's tests: the faulty controller FMUs and our hybrid controller FMU,
each built once per session."""
from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

import pytest

FAULTY_SOURCES = Path(__file__).parent / "faulty_controllers"
FAULTY = ("raising", "nan", "sleepy", "aborting")
FAULTY_BASE = FAULTY_SOURCES / "runtime_faulty_base.py"
"""What the four share, bundled into each as a project file."""


@pytest.fixture(scope="session")
def faulty_fmus(tmp_path_factory) -> dict[str, Path]:
    """``{kind: path}`` of the faulty controllers (``tests/runtime/faulty_controllers``), built
    with stock pythonfmu (no dropfoot code, no declared units: a controller from elsewhere)."""
    from pythonfmu.builder import FmuBuilder

    out = tmp_path_factory.mktemp("faulty_controllers")
    built = {}
    for kind in FAULTY:
        script = FAULTY_SOURCES / f"runtime_{kind}_controller.py"
        with contextlib.redirect_stdout(io.StringIO()):
            built[kind] = Path(FmuBuilder.build_FMU(script, dest=out,
                                                    project_files=[FAULTY_BASE]))
        with contextlib.suppress(ValueError):  # pythonfmu leaves the script's folder there
            sys.path.remove(str(script.parent))
    return built


@pytest.fixture(scope="session")
def hybrid_fmu(tmp_path_factory) -> Path:
    """Our hybrid controller FMU (``controller_hybrid.fmu``, ``dropfoot build``)."""
    from dropfoot.fmi.build import build_controller

    return build_controller("hybrid", tmp_path_factory.mktemp("controller"))
