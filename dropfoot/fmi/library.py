"""The folder of built FMUs: is it current (built from this code), and which controller FMU a
name or path means."""
from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Callable
from xml.etree import ElementTree as ET

from dropfoot.control.laws import CONTROLLER_NAMES
from dropfoot.errors import SettingsError

REQUIRED_FMUS = ("muscle", "pam_valve", "ankle", "gait",
                 *(f"controller_{n}" for n in CONTROLLER_NAMES))
"""Stems of the FMUs :func:`ensure_fmus` keeps up to date."""
DEFAULT_SAMPLE_PERIOD = 0.025
"""Controller period assumed for a foreign controller FMU without ``sample_period`` [s]."""


def fmu_build_commit(fmu: Path | str) -> str | None:
    """The commit stamped by ``dropfoot build`` in an FMU's modelDescription, if any.

    Parameters
    ----------
    fmu
        Path of the ``.fmu``.

    Returns
    -------
    str or None
        ``VendorAnnotations/Tool[@name="dropfoot"]/Build/@commit``; None when the file is not a
        readable FMU or carries no such stamp.
    """
    try:
        with zipfile.ZipFile(fmu) as zf:
            root = ET.fromstring(zf.read("modelDescription.xml"))
    except (OSError, KeyError, zipfile.BadZipFile, ET.ParseError):
        return None
    for tool in root.iterfind("VendorAnnotations/Tool"):
        if tool.get("name") == "dropfoot":
            build = tool.find("Build")
            if build is not None:
                return build.get("commit")
    return None


def ensure_fmus(fmu_dir: Path | str, announce: Callable[[str], None] | None = None) -> Path:
    """Make sure ``fmu_dir`` holds every FMU of this checkout; build them if not.

    The FMUs are (re)built with :func:`dropfoot.fmi.build.build_all` when any of
    :data:`REQUIRED_FMUS` is missing or carries a build commit other than
    :func:`~dropfoot.fmi.build.source_commit`. A work tree with uncommitted changes is stamped
    ``<commit>-dirty`` whatever the changes, so edits made after a build in a dirty tree are not
    detected: rebuild with ``dropfoot build`` then.

    Parameters
    ----------
    fmu_dir
        Folder of the FMUs (created if needed).
    announce
        Called with a one-line message before a build (builds take a while).

    Returns
    -------
    Path
        ``fmu_dir``.
    """
    from dropfoot.fmi.build import source_commit

    fmu_dir = Path(fmu_dir)
    commit = source_commit()
    stale = [name for name in REQUIRED_FMUS
             if fmu_build_commit(fmu_dir / f"{name}.fmu") != commit]
    if stale:
        try:
            fmu_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SettingsError(f"cannot create FMU folder '{fmu_dir}': {exc.strerror}") from None
        if announce is not None:
            announce(f"building the FMUs into {fmu_dir} ({', '.join(stale)} missing or built "
                     f"from another commit than {commit})")
        _build_complete_set(fmu_dir)
    return fmu_dir


def _build_complete_set(fmu_dir: Path) -> None:
    """Build every FMU into a staging sibling of ``fmu_dir``, then move them in: an interrupted
    build leaves the folder as it was (each FMU is moved atomically, the set within
    milliseconds)."""
    from dropfoot.fmi.build import build_all

    staging = Path(tempfile.mkdtemp(prefix=f".{fmu_dir.name}.build-{os.getpid()}-",
                                    dir=fmu_dir.parent))
    try:
        for built in build_all(staging):
            os.replace(built, fmu_dir / built.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def resolve_controller(controller: str, fmu_dir: Path | str) -> Path:
    """The controller FMU: ``fmu_dir/controller_<name>.fmu`` for our names, else a path.

    Raises
    ------
    SettingsError
        If the FMU file does not exist, naming the path.
    """
    if controller in CONTROLLER_NAMES:
        path = Path(fmu_dir) / f"controller_{controller}.fmu"
    else:
        path = Path(controller).expanduser()
        if path.suffix.lower() != ".fmu":
            raise SettingsError(f"controller '{controller}' is neither one of "
                                f"{', '.join(CONTROLLER_NAMES)} nor a path to an .fmu file")
    if not path.is_file():
        raise SettingsError(f"controller FMU '{path}' does not exist")
    return path


def controller_sample_period(fmu: Path | str) -> float | None:
    """Start value of the FMU's ``sample_period`` parameter [s]; None when it has none.

    Raises
    ------
    SettingsError
        When the file is not a readable FMU.
    """
    from fmpy import read_model_description

    try:
        md = read_model_description(str(fmu))
    except Exception as exc:  # fmpy raises plain Exceptions for broken archives/XML
        raise SettingsError(f"cannot read controller FMU '{fmu}': {exc}") from None
    for variable in md.modelVariables:
        if variable.name == "sample_period" and variable.start is not None:
            return float(variable.start)
    return None
