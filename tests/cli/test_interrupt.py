"""Ctrl-C: one line, ``dropfoot: interrupted``, exit code 130, at any moment, nothing left
behind, and no worker process left running."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import dropfoot.cli
from dropfoot.cli import app

SCRIPT = Path(sys.executable).parent / "dropfoot"
# 4 grid points x 5 cycles on the reference: some 15 s, never done before the Ctrl-C.
SWEEP = ["sweep", "--table", "5", "--x", "t_pc=0.3,0.5", "--y", "t_pr=0.5,0.9", "--cycles", "5",
         "--engine", "reference"]  # the slow engine: long enough to be interrupted


def _as_in_a_terminal() -> None:
    """Child set-up: SIGINT at its default disposition, as under an interactive shell. A test
    run started in the background of a script inherits SIGINT ignored, and a process started
    so keeps ignoring it (Python's rule, and ours: test_an_inherited_ignored_sigint_is_kept)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


PACKAGE_INIT = ("/bin/dropfoot", "/dropfoot/__init__.py")
"""The console script and the package's __init__: they run before dropfoot.cli.main exists."""


def _outcome(proc: subprocess.CompletedProcess) -> str:
    """What a Ctrl-C did: 'ours' (130, one line), 'before-python' (the interpreter was killed
    before it set up its handler: no output at all), 'python-startup' (it arrived while the
    interpreter imported its own start-up modules, before any dropfoot code: Python's fatal
    error, which no program can catch), 'package-init' (in the imports of dropfoot/__init__.py,
    before the entry point exists; see test_the_package_imports_nothing_before_the_entry_point),
    or 'wrong'."""
    err = proc.stderr
    if proc.returncode == 130 and err.strip().splitlines()[-1:] == ["dropfoot: interrupted"] \
            and "Traceback" not in err:
        return "ours"
    if proc.returncode == -signal.SIGINT and err == "":
        return "before-python"
    frames = [f for f in re.findall(r'File "([^"]+)"', err)
              if "/dropfoot/" in f or "/cosim/" in f or f.endswith("/bin/dropfoot")]
    if err.startswith("Fatal Python error: init_") and not frames:
        return "python-startup"
    if frames and all(f.endswith(PACKAGE_INIT) for f in frames) \
            and err.rstrip().endswith("KeyboardInterrupt"):
        return "package-init"
    return "wrong"


def test_ctrl_c_while_importing_or_building_the_parser_exits_130(monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(app, "build_parser", interrupted)
    assert dropfoot.cli.main(["params"]) == 130
    monkeypatch.setattr(app, "main", interrupted)  # as if in the imports before it
    assert dropfoot.cli.main(["params"]) == 130
    assert capsys.readouterr().err == "dropfoot: interrupted\n" * 2


def test_ctrl_c_in_a_command_exits_130(monkeypatch, capsys):
    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(app, "_cmd_params", interrupted)
    assert app.main(["params"]) == 130
    assert capsys.readouterr().err == "dropfoot: interrupted\n"


def _ctrl_c_swallowed(turned_into: type[BaseException] | None):
    """A command during which a Ctrl-C comes and a library catches it: it is lost
    (``turned_into`` None) or re-raised as another error, as pybind11 does while it initialises
    an extension (``ImportError: initialization failed``)."""
    def command(argv):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            if turned_into is not None:
                raise turned_into("initialization failed") from None
        return 0
    return command


@pytest.fixture
def terminal_sigint():
    """Python's SIGINT handler, as an interactive run has it (a test run started in the
    background of a script inherits SIGINT ignored, which the entry point keeps)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("turned_into", [None, ImportError])
def test_a_ctrl_c_that_a_library_swallows_still_exits_130(monkeypatch, capsys, turned_into,
                                                          terminal_sigint):
    monkeypatch.setattr(app, "main", _ctrl_c_swallowed(turned_into))
    before = signal.getsignal(signal.SIGINT)
    assert dropfoot.cli.main(["params"]) == 130
    assert capsys.readouterr().err == "dropfoot: interrupted\n"
    assert signal.getsignal(signal.SIGINT) is before  # the host's handler is back


def test_a_swallowed_ctrl_c_publishes_no_output(tmp_path, monkeypatch, capsys,
                                                terminal_sigint):
    from dropfoot.io.outputs import staged_output

    def command(argv):
        with staged_output(tmp_path / "out") as staging:
            (staging / "result.csv").write_text("1\n")
            _ctrl_c_swallowed(None)(argv)
        return 0

    monkeypatch.setattr(app, "main", command)
    assert dropfoot.cli.main(["params"]) == 130
    assert list(tmp_path.iterdir()) == []


def _imported_by(module: str) -> list[str]:
    code = (f"import sys; before = set(sys.modules); import {module}; "
            f"print(sorted(set(sys.modules) - before))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    return eval(done.stdout)


def test_the_console_script_imports_nothing_before_main_can_catch_ctrl_c():
    """dropfoot.cli (where the console script's main lives) must stay free of imports."""
    assert [m for m in _imported_by("dropfoot.cli") if m.startswith("dropfoot")] == [
        "dropfoot", "dropfoot._version", "dropfoot.cli"]


def test_the_package_imports_nothing_before_the_entry_point():
    assert [m for m in _imported_by("dropfoot") if not m.startswith("dropfoot")] == []


@pytest.mark.parametrize("delays", [(0.0, 0.01, 0.02, 0.04, 0.07, 0.1, 0.15),
                                    (0.2, 0.3, 0.5, 0.8, 1.2, 2.0)])
def test_ctrl_c_right_after_start_never_shows_a_traceback(tmp_path, delays):
    """SIGINT at several moments, from the interpreter's start-up through the imports, the
    parser and the run: exit 130 with one line as soon as dropfoot code runs, nothing written."""
    outcomes = []
    for i, delay in enumerate(delays):
        out = tmp_path / f"out{i}"
        proc = subprocess.Popen([str(SCRIPT), *SWEEP, "--workers", "1", "--out", str(out)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=_as_in_a_terminal)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
        done = subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)
        outcomes.append(_outcome(done))
        assert outcomes[-1] != "wrong", (delay, proc.returncode, stderr[-3000:])
        assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # no staging folder, no lock file
    if delays[0] >= 0.2:  # past the interpreter's and the package's start-up: all ours
        assert set(outcomes) == {"ours"}, outcomes


def test_ctrl_c_stops_the_worker_processes_at_once(tmp_path):
    """A Ctrl-C in a terminal reaches the whole process group: the workers ignore it, the
    parent kills them, no traceback from any of them."""
    proc = subprocess.Popen([str(SCRIPT), *SWEEP, "--workers", "2", "--out",
                             str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True,  # its own process group, as in a shell
                            preexec_fn=_as_in_a_terminal)
    try:
        assert proc.stderr.readline().startswith("table 5: evaluating 4 grid points")
        time.sleep(3.0)  # the workers are started and evaluating
        workers = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)],
                                 capture_output=True, text=True).stdout.split()
        assert len(workers) >= 2
        started = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert time.monotonic() - started < 10  # not after the running evaluations
    assert proc.returncode == 130, stderr
    assert stderr.strip() == "dropfoot: interrupted" and "Traceback" not in stderr
    time.sleep(1.0)
    alive = [pid for pid in workers if Path(f"/proc/{pid}").exists()
             and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()]
    assert alive == []
    assert list(tmp_path.iterdir()) == []


def test_a_ctrl_c_python_swallowed_in_a_callback_still_exits_130(monkeypatch, capsys):
    """A KeyboardInterrupt raised inside a callback (e.g. of the import machinery) reaches
    sys.unraisablehook instead of the program: main reports it and does not run the command."""
    import types

    import dropfoot.cli as cli_package
    from dropfoot.cli import app

    ran = []

    def swallowed_during_the_run(argv):
        sys.unraisablehook(types.SimpleNamespace(exc_value=KeyboardInterrupt(), exc_type=None,
                                                 exc_traceback=None, err_msg=None, object=None))
        ran.append(argv)
        return 0

    monkeypatch.setattr(app, "main", swallowed_during_the_run)
    monkeypatch.setattr(sys, "unraisablehook", sys.unraisablehook)
    monkeypatch.setattr(cli_package, "_swallowed", [])
    assert cli_package.main(["params"]) == 130
    assert ran == [["params"]]
    assert capsys.readouterr().err.strip().splitlines()[-1] == "dropfoot: interrupted"


def test_an_inherited_ignored_sigint_is_kept(monkeypatch, capsys):
    """A process started with SIGINT ignored (a background job of a script, nohup) keeps
    ignoring it: the entry point installs no handler of its own, and puts nothing back."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        monkeypatch.setattr(app, "main", lambda argv: 0)
        assert dropfoot.cli.main(["params"]) == 0
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
