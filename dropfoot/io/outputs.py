"""The files of a run: their names, strict JSON, an output folder checked and claimed early, and
staged writes that leave nothing half-written.

A run is anything with ``timeseries``, ``cycles``, ``summary``, ``settings`` (``controller``,
``parameters``) and ``system`` attributes, e.g. :class:`dropfoot.sim.cosimulation.SimulationRun`.
"""
from __future__ import annotations

import atexit
import glob
import json
import math
import os
import secrets
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no locking
    fcntl = None  # type: ignore[assignment]

import numpy as np

from dropfoot import _interrupt
from dropfoot.control.laws import CONTROLLER_NAMES
from dropfoot.errors import SettingsError

TIMESERIES_CSV = "timeseries.csv"
CYCLES_CSV = "cycles.csv"
SUMMARY_JSON = "summary.json"
SYSTEM_SSD = "SystemStructure.ssd"
"""The wiring of the run as SSP 1.0, readable by other SSP tools and by ``cosim.read_ssd``."""
PATIENT_CSV = "patient.csv"
"""The virtual patient's true trajectory (``device-sim --record``; ``report`` scores it)."""
PATIENT_JSON = "patient.json"
"""Its clock: ``t0_monotonic`` (wall time of its time 0), ``clock_scale``, ``base_step``,
``record_interval``, ``standing_time``, ``overruns`` and the ``stimulation_lateness`` of
:attr:`dropfoot.devicesim.patient.VirtualPatient.command_lateness` (count, p50, p99, max).
With the run log's ``clock`` meta (the runtime's device time 0) the two records share one
time axis: ``patient time = device time + (monotonic0 - t0_monotonic) * clock_scale``."""


def json_safe(value: Any) -> Any:
    """``value`` for strict JSON: NaN and infinities as None, numpy scalars and tuples as plain
    values, mapping keys as strings."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_provenance(path: Path, info: Mapping[str, Any]) -> Path:
    """Write ``info`` (the settings of a run, e.g. its parameter set's provenance) as strict
    JSON into ``path``, with the source commit and package version added; returns ``path``."""
    from dropfoot._version import __version__
    from dropfoot.fmi.build import source_commit

    record = {**dict(info), "commit": source_commit(), "version": __version__}
    path.write_text(json.dumps(json_safe(record), indent=2, allow_nan=False) + "\n",
                    encoding="utf-8")
    return path


def _timeseries_files(run: Any, folder: Path) -> list[Path]:
    """``timeseries.csv`` and its units in ``folder``: written from memory, or the files a
    streamed run wrote (moved there unless it streamed into ``folder`` itself)."""
    from cosim.results import units_path, write_csv

    streamed = getattr(run, "timeseries_file", None)
    target = folder / TIMESERIES_CSV
    if streamed is None:
        write_csv(run.timeseries, target)
    elif Path(streamed).resolve() != target.resolve():
        shutil.copyfile(streamed, target)
        shutil.copyfile(units_path(streamed), units_path(target))
    return [target, units_path(target)]


def write_run_files(run: Any, folder: Path) -> list[Path]:
    """Write every file of a run into ``folder`` as it is (no staging: see
    :func:`write_outputs`); returns them."""
    from cosim.ssp import write_ssd
    from dropfoot.io import plots

    paths = _timeseries_files(run, folder)
    if run.system is not None:
        paths.append(write_ssd(run.system, folder / SYSTEM_SSD))
    run.cycles.to_csv(folder / CYCLES_CSV, index=False)
    paths.append(folder / CYCLES_CSV)
    text = json.dumps(json_safe(run.summary), indent=2, allow_nan=False) + "\n"
    (folder / SUMMARY_JSON).write_text(text, encoding="utf-8")
    paths.append(folder / SUMMARY_JSON)
    gait = _gait(run.settings)
    drawn = getattr(run, "preview", None)
    paths += plots.all_figures(run.timeseries if drawn is None else drawn, run.cycles, folder,
                               label=_controller_label(run.settings.controller),
                               cycle_period=gait.cycle_period, t_swing=gait.t_swing)
    return paths


def _controller_label(controller: str) -> str:
    return controller if controller in CONTROLLER_NAMES else Path(controller).stem


def _gait(settings: Any) -> Any:
    from dropfoot.model.parameters import GAIT, make_params

    return make_params(GAIT, settings.parameters.get("gait"))


# ------------------------------------------------------------------------ the output folder
# A run claims its output folder with an exclusive lock, ``<parent>/.<name>.lock``, from
# prepare_output_dir (before the long part) to the end of the write. A second run into the same
# folder fails at once, naming the first one: waiting instead could block for hours behind a
# long run, and two runs into one folder are a mistake (the second would overwrite the first's
# files). The kernel drops the lock when its process ends, even by kill -9.
#
# Files are written into ``<parent>/.<name>.staging-<pid>-<random>`` and then moved into place.
# Under the lock, a staging folder whose process is dead was left by a killed run: removed.

_LOCKS: dict[Path, int] = {}
"""The lock files this process holds, and their descriptors."""

_STAGING: set[Path] = set()
"""The staging folders of this process: covered by their output folder's lock (a function that
claims the folder it is given, e.g. run_study, may be given one)."""


def _target(out_dir: Path) -> Path:
    """The folder's absolute path, through symbolic links (two spellings, one lock)."""
    return Path(os.path.realpath(out_dir))


def _lock_path(target: Path) -> Path:
    return target.parent / f".{target.name}.lock"


def _staging_prefix(target: Path) -> str:
    return f".{target.name}.staging-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _lock(target: Path, out_dir: Path) -> None:
    """Take the lock of ``target`` (or keep it, when this process holds it).

    Raises
    ------
    SettingsError
        Another process holds it.
    OSError
        The lock file cannot be created.
    """
    path = _lock_path(target)
    if path in _LOCKS or target in _STAGING or fcntl is None:  # no fcntl (Windows): no lock
        return
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip()
            os.close(fd)
            pid = f" (pid {holder})" if holder.isdigit() else ""
            raise SettingsError(f"'{out_dir}' is being written by another dropfoot run{pid}; "
                                f"wait for it or choose another --out") from None
        try:  # the previous holder may have removed the file between our open and flock
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    _LOCKS[path] = fd


def _unlock(path: Path) -> None:
    fd = _LOCKS.pop(path, None)
    if fd is not None:
        try:
            path.unlink()  # while still locked: a run that opened this file then retries
        except OSError:
            pass
        os.close(fd)


def release_output_dir(out_dir: Path | str) -> None:
    """Release the lock :func:`prepare_output_dir` took on ``out_dir`` (no-op if not held)."""
    _unlock(_lock_path(_target(Path(out_dir))))


@atexit.register
def release_output_dirs() -> None:
    """Release every output folder this process holds (also run at exit)."""
    for path in list(_LOCKS):
        _unlock(path)


def _remove_stale_staging(target: Path) -> None:
    """Remove the staging folders of ``target`` whose run is dead (killed while writing)."""
    prefix = _staging_prefix(target)
    for entry in target.parent.glob(glob.escape(prefix) + "*"):
        pid = entry.name[len(prefix):].partition("-")[0]
        if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
            shutil.rmtree(entry, ignore_errors=True)


def prepare_output_dir(out_dir: Path | str) -> Path:
    """Check early that results can be written to ``out_dir`` (before a long run), and claim it.

    Creates the parent folder if needed, takes the folder's lock (held until
    :func:`release_output_dir`, the end of :func:`staged_output`, or the end of the process) and
    removes what killed runs left behind.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    SettingsError
        When ``out_dir`` is a file, its parent cannot be created or written, or another
        dropfoot run is writing it.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SettingsError(f"output path '{out_dir}' exists and is not a folder")
    target = _target(out_dir)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        _lock(target, out_dir)
    except OSError as exc:
        raise SettingsError(f"cannot write output folder '{out_dir}': "
                            f"{exc.strerror or exc}") from None
    if target.exists() and not os.access(target, os.W_OK | os.X_OK):
        release_output_dir(out_dir)
        raise SettingsError(f"cannot write into '{out_dir}': permission denied")
    _remove_stale_staging(target)
    return out_dir


def _move_into_place(staging: Path, target: Path) -> None:
    """The files of ``staging`` into ``target``: the whole folder when ``target`` is new (its
    mode then follows the umask, as ``mkdir``'s), else file by file, replacing only those."""
    if not target.exists():
        os.rename(staging, target)
        return
    names = sorted(p.name for p in staging.iterdir())
    blocked = [target / n for n in names if (target / n).is_dir()]
    if blocked:  # checked before anything is replaced
        raise SettingsError(f"cannot replace '{blocked[0]}': it is a folder")
    for name in names:
        os.replace(staging / name, target / name)
    staging.rmdir()


@contextmanager
def staged_output(out_dir: Path | str) -> Iterator[Path]:
    """A fresh folder to write into; when the block ends without error its files are moved
    into ``out_dir``, and on any error (or Ctrl-C) it is removed: nothing is half-written.

    ``out_dir`` is claimed as by :func:`prepare_output_dir` for the block, and released after.
    An existing ``out_dir`` keeps its other files; only the files written here replace theirs.

    Yields
    ------
    Path
        The staging folder, a hidden sibling of ``out_dir``.

    Raises
    ------
    SettingsError
        See :func:`prepare_output_dir`; or a file would replace a folder.
    OSError
        When the files cannot be written or moved.
    """
    out_dir = prepare_output_dir(out_dir)
    target = _target(out_dir)
    staging = target.parent / f"{_staging_prefix(target)}{os.getpid()}-{secrets.token_hex(4)}"
    try:
        os.mkdir(staging)  # mode 0o777 & ~umask, like the folder it becomes
        _STAGING.add(staging)
        yield staging
        _interrupt.check()  # a Ctrl-C that a library swallowed publishes nothing
        _move_into_place(staging, target)
    finally:
        _STAGING.discard(staging)
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
        release_output_dir(out_dir)


def write_outputs(run: Any, out_dir: Path | str) -> list[Path]:
    """Write ``timeseries.csv``, ``cycles.csv``, ``summary.json``, the figures and the wiring
    (``SystemStructure.ssd``).

    Everything is first written into a staging sibling folder and then moved into place
    (:func:`staged_output`), so a failure leaves nothing half-written. An existing ``out_dir``
    keeps its other files; only the files written here are replaced.

    Parameters
    ----------
    run
        Result of :func:`run_simulation`.
    out_dir
        Target folder (created with its parents).

    Returns
    -------
    list of Path
        The files written, inside ``out_dir``.

    Raises
    ------
    OSError
        When the folder cannot be written (nothing is left behind but what was there before).
    SettingsError
        When another dropfoot run is writing ``out_dir``, or a file would replace a folder.
    """
    out_dir = Path(out_dir)
    with staged_output(out_dir) as staging:
        written = write_run_files(run, staging)
    return [out_dir / p.name for p in written]
