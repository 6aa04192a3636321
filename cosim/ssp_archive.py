"""Self-contained SSP archives: ``SystemStructure.ssd`` at the root, the FMUs under ``resources/``.

An ``.ssp`` file is a zip archive (SSP 1.0, §4). :func:`write_ssp` copies every component's FMU
into ``resources/`` and writes the ``.ssd`` with sources relative to it, so the archive runs
anywhere: in this master (:func:`open_ssp`), in libcosim (``CosimExecution.from_ssp_file``) and
in OMSimulator. The ``.ssd`` must be named ``SystemStructure.ssd``: the standard's default
name, and the only one libcosim looks for.
"""
from __future__ import annotations

import contextlib
import shutil
import tempfile
import zipfile
from dataclasses import replace
from pathlib import Path, PurePosixPath
from typing import Iterator

from cosim.errors import WiringError
from cosim.files import replaced_atomically
from cosim.ssp import System, read_ssd, write_ssd

__all__ = ["SSD_NAME", "RESOURCES", "write_ssp", "extract_ssp", "open_ssp"]

SSD_NAME = "SystemStructure.ssd"
RESOURCES = "resources"


def _resource_names(system: System) -> dict[str, str]:
    """``{component: resources/<file>.fmu}``: one copy per distinct FMU, names made unique."""
    by_path: dict[Path, str] = {}
    names: dict[str, str] = {}
    taken: set[str] = set()
    for name in system.components:
        source = system.source_path(name).resolve()
        if source not in by_path:
            stem, k = source.stem, 1
            candidate = f"{stem}.fmu"
            while candidate in taken:
                k += 1
                candidate = f"{stem}_{k}.fmu"
            taken.add(candidate)
            by_path[source] = f"{RESOURCES}/{candidate}"
        names[name] = by_path[source]
    return names


def write_ssp(system: System, path: Path | str) -> Path:
    """Write ``system`` and its FMUs as one ``.ssp`` archive.

    Parameters
    ----------
    system
        The system; each component's source must be a readable FMU file.
    path
        The archive to write; replaced atomically (a failure leaves no partial archive).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    WiringError
        A component's FMU does not exist, naming the component and the file.
    """
    path = Path(path)
    missing = [f"component '{n}': FMU '{system.source_path(n)}' does not exist"
               for n in system.components if not system.source_path(n).is_file()]
    if missing:
        raise WiringError(missing, system=system.name)
    names = _resource_names(system)
    packed = replace(system, components={
        n: replace(c, source=names[n]) for n, c in system.components.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ssp_") as tmp:
        stage = Path(tmp)
        (stage / RESOURCES).mkdir()
        copied: set[str] = set()
        for name, resource in names.items():
            if resource not in copied:
                shutil.copyfile(system.source_path(name), stage / resource)
                copied.add(resource)
        write_ssd(packed, stage / SSD_NAME)  # after the copies: connectors come from the FMUs
        with replaced_atomically(path) as staged, zipfile.ZipFile(staged, "w") as zf:
            zf.write(stage / SSD_NAME, SSD_NAME, compress_type=zipfile.ZIP_DEFLATED)
            for resource in sorted(copied):  # an FMU is a zip already: store it as it is
                zf.write(stage / resource, resource, compress_type=zipfile.ZIP_STORED)
    return path


def extract_ssp(path: Path | str, into: Path | str) -> Path:
    """Extract an ``.ssp`` archive into ``into``; return the path of its ``SystemStructure.ssd``.

    Raises
    ------
    WiringError
        Not a zip archive, no ``SystemStructure.ssd`` at its root, or a member that would land
        outside ``into`` (an absolute path or ``..``).
    """
    path, into = Path(path), Path(into)
    try:
        with zipfile.ZipFile(path) as zf:
            members = zf.namelist()
            bad = [m for m in members
                   if PurePosixPath(m).is_absolute() or ".." in PurePosixPath(m).parts]
            if bad:
                raise WiringError([f"archive member '{bad[0]}' points outside the archive"],
                                  origin=str(path))
            if SSD_NAME not in members:
                raise WiringError([f"no {SSD_NAME} at the root of the archive (found: "
                                   f"{', '.join(members[:5]) or 'nothing'})"], origin=str(path))
            zf.extractall(into)
    except FileNotFoundError:
        raise WiringError([f"no such SSP archive: {path}"], origin=str(path)) from None
    except zipfile.BadZipFile:
        raise WiringError(["not an SSP archive (not a zip file)"], origin=str(path)) from None
    return into / SSD_NAME


@contextlib.contextmanager
def open_ssp(path: Path | str) -> Iterator[System]:
    """The system of an ``.ssp`` archive, extracted into a temporary folder for the ``with``.

    Also accepts an extracted archive (a folder holding ``SystemStructure.ssd``) or a plain
    ``.ssd`` file, read in place. Sources resolve inside the archive, so
    :class:`cosim.master.Master` runs the system as it is.

    Raises
    ------
    WiringError
        From :func:`extract_ssp` or :func:`cosim.ssp.read_ssd`; also for a folder without
        ``SystemStructure.ssd``.
    """
    path = Path(path)
    if path.is_dir():
        if not (path / SSD_NAME).is_file():
            raise WiringError([f"no {SSD_NAME} in the folder"], origin=str(path))
        yield read_ssd(path / SSD_NAME)
        return
    if path.suffix.lower() == ".ssd":
        yield read_ssd(path)
        return
    with tempfile.TemporaryDirectory(prefix="ssp_") as tmp:
        system = read_ssd(extract_ssp(path, tmp))
        yield system
