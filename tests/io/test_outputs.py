"""Output folders: staged writes, leftovers of killed runs, the lock against two runs into one
folder, and the folder's mode (dropfoot.io.outputs)."""
from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dropfoot.errors import SettingsError
from dropfoot.io import outputs
from dropfoot.io.outputs import prepare_output_dir, release_output_dir, staged_output


@pytest.fixture(autouse=True)
def _release_all():
    yield
    outputs.release_output_dirs()


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def _helper(code: str) -> subprocess.Popen:
    """A Python process that runs ``code`` and then prints 'ready' and waits to be killed."""
    script = textwrap.dedent(code) + "\nprint('ready', flush=True)\nimport time\ntime.sleep(120)\n"
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# ------------------------------------------------------------------------------ staged writes
@pytest.mark.parametrize("umask, mode", [(0o022, 0o755), (0o027, 0o750), (0o002, 0o775)])
def test_a_new_folder_gets_the_mode_of_mkdir(tmp_path, umask, mode):
    """Not 0700 (what tempfile.mkdtemp gives): the umask decides, as for mkdir."""
    old = os.umask(umask)
    try:
        with staged_output(tmp_path / "out") as staging:
            (staging / "a.txt").write_text("a")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "out").stat().st_mode) == mode
    assert (tmp_path / "out" / "a.txt").read_text() == "a"
    assert _hidden(tmp_path) == []  # no staging folder, no lock file


def test_an_existing_folder_keeps_its_other_files(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("keep")
    (out / "a.txt").write_text("old")
    with staged_output(out) as staging:
        (staging / "a.txt").write_text("new")
    assert (out / "notes.txt").read_text() == "keep" and (out / "a.txt").read_text() == "new"
    assert _hidden(tmp_path) == []


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), KeyboardInterrupt])
def test_a_failed_or_interrupted_write_leaves_nothing(tmp_path, error):
    with pytest.raises(type(error) if isinstance(error, BaseException) else error):
        with staged_output(tmp_path / "out") as staging:
            (staging / "a.txt").write_text("half")
            raise error
    assert list(tmp_path.iterdir()) == []


def test_a_file_never_replaces_a_folder(tmp_path):
    out = tmp_path / "out"
    (out / "a.txt").mkdir(parents=True)
    (out / "b.txt").write_text("old")
    with pytest.raises(SettingsError, match="it is a folder"):
        with staged_output(out) as staging:
            (staging / "a.txt").write_text("new")
            (staging / "b.txt").write_text("new")
    assert (out / "b.txt").read_text() == "old"  # checked before anything was replaced
    assert _hidden(tmp_path) == []


def test_the_staging_folder_is_named_after_the_folder_and_the_process(tmp_path):
    with staged_output(tmp_path / "out") as staging:
        assert staging.parent == tmp_path.resolve()
        assert staging.name.startswith(f".out.staging-{os.getpid()}-")


# ------------------------------------------------------------------------- killed runs' leftovers
def test_stale_staging_folders_of_dead_runs_are_removed(tmp_path):
    stale = tmp_path / f".out.staging-{_dead_pid()}-0123abcd"
    (stale / "sub").mkdir(parents=True)
    (stale / "timeseries.csv").write_text("half-written")
    live = tmp_path / f".out.staging-{os.getppid()}-89abcdef"  # a process that is running
    live.mkdir()
    other = tmp_path / f".other.staging-{_dead_pid()}-0123abcd"  # another folder's
    other.mkdir()
    prepare_output_dir(tmp_path / "out")
    assert not stale.exists()
    assert live.is_dir() and other.is_dir()


def test_kill_9_during_the_write_leaves_staging_that_the_next_run_removes(tmp_path):
    out = tmp_path / "out"
    proc = _helper(f"""
        from pathlib import Path
        from dropfoot.io.outputs import staged_output
        writing = staged_output({str(out)!r})  # kept: its end would remove the staging
        staging = writing.__enter__()
        (staging / "timeseries.csv").write_text("half")
    """)
    _kill(proc)  # no finally runs: the staging folder and the lock file stay
    left = [p for p in tmp_path.iterdir() if ".staging-" in p.name]
    assert len(left) == 1 and str(proc.pid) in left[0].name
    prepare_output_dir(out)  # the kernel released the killed run's lock
    assert not left[0].exists()
    release_output_dir(out)
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------------- the lock
def test_a_second_run_into_the_same_folder_fails_at_once_naming_the_first(tmp_path):
    out = tmp_path / "out"
    proc = _helper(f"""
        from dropfoot.io.outputs import prepare_output_dir
        prepare_output_dir({str(out)!r})
    """)
    try:
        with pytest.raises(SettingsError) as info:
            prepare_output_dir(out)
        assert str(info.value) == (f"'{out}' is being written by another dropfoot run (pid "
                                   f"{proc.pid}); wait for it or choose another --out")
        (tmp_path / "link").symlink_to(tmp_path)
        with pytest.raises(SettingsError, match="another dropfoot run"):
            prepare_output_dir(tmp_path / "link" / "out")  # another path, the same folder
        prepare_output_dir(tmp_path / "elsewhere")  # other folders are free
    finally:
        _kill(proc)
    prepare_output_dir(out)  # free once the first run has ended, however it ended


def test_one_process_may_claim_its_folder_again(tmp_path):
    out = tmp_path / "out"
    assert prepare_output_dir(out) == out
    prepare_output_dir(out)
    with staged_output(out) as staging:  # e.g. simulate: checked early, written at the end
        (staging / "a.txt").write_text("a")
    assert _hidden(tmp_path) == []  # released, lock file removed


def test_the_command_line_refuses_a_folder_another_run_is_writing(tmp_path, capsys):
    from dropfoot.cli.app import main

    out = tmp_path / "out"
    proc = _helper(f"""
        from dropfoot.io.outputs import prepare_output_dir
        prepare_output_dir({str(out)!r})
    """)
    try:
        rc = main(["sweep", "--table", "5", "--x", "t_pc=0.3", "--y", "t_pr=0.5",
                   "--cycles", "1", "--workers", "1", "--out", str(out)])
    finally:
        _kill(proc)
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"is being written by another dropfoot run (pid {proc.pid})" in err


def test_a_file_or_an_unwritable_parent_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(SettingsError, match="exists and is not a folder"):
        prepare_output_dir(tmp_path / "file")
    with pytest.raises(SettingsError, match="cannot write output folder '/proc/forbidden'"):
        prepare_output_dir("/proc/forbidden")


# ---------------------------------------------------------------------------------- dropfoot build
def test_an_interrupted_build_leaves_the_folder_as_it_was(tmp_path, monkeypatch, capsys):
    """Ctrl-C after some FMUs were built: none of them reaches --out (exit code 130)."""
    from dropfoot.cli.app import main
    from dropfoot.fmi import build

    def interrupted_build(out_dir):
        (Path(out_dir) / "muscle.fmu").write_text("new")
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "build_all", interrupted_build)
    out = tmp_path / "fmus"
    out.mkdir()
    (out / "muscle.fmu").write_text("old")
    assert main(["build", "--out", str(out), "--no-progress"]) == 130
    assert capsys.readouterr().err.strip() == "dropfoot: interrupted"
    assert [p.name for p in out.iterdir()] == ["muscle.fmu"]
    assert (out / "muscle.fmu").read_text() == "old"
    assert _hidden(tmp_path) == []


def test_a_build_moves_the_complete_set_into_place(tmp_path, monkeypatch, capsys):
    from dropfoot.cli.app import main
    from dropfoot.fmi import build

    seen = []

    def fake_build(out_dir):
        seen.append(Path(out_dir))
        assert not (tmp_path / "fmus").exists()  # nothing in place while building
        paths = [Path(out_dir) / f"{name}.fmu" for name in ("muscle", "ankle")]
        for path in paths:
            path.write_text(path.stem)
        return paths

    monkeypatch.setattr(build, "build_all", fake_build)
    assert main(["build", "--out", str(tmp_path / "fmus"), "--no-progress"]) == 0
    assert ".fmus.staging-" in seen[0].name
    assert sorted(p.name for p in (tmp_path / "fmus").iterdir()) == ["ankle.fmu", "muscle.fmu"]
    assert f"built {tmp_path / 'fmus' / 'ankle.fmu'}" in capsys.readouterr().out
    assert _hidden(tmp_path) == []
