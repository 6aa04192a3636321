"""Shared fixtures: the FMUs are built once per test session from this checkout."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    """Folder with muscle.fmu, pam_valve.fmu and ankle.fmu built by ``dropfoot build``."""
    from dropfoot.fmi.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out
