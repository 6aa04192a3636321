"""The device commands: ``device-sim`` (emulated devices on pseudo-terminals), ``runtime``
(the controller FMU hosted on the devices), ``hil`` (both at once) and ``report`` (a run log
as a simulation's files). See ``docs/runtime.md``."""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from dropfoot.cli.options import (
    SIMULATED_CYCLES,
    Bounds,
    add_fmu_dir_option,
    add_number,
    add_params_option,
    component_assignments,
    set_command,
)
from dropfoot.errors import UserError
from dropfoot.runtime import CLOCK_SCALES

__all__ = ["add_parsers", "HIL_FAULTS"]

CLOCK_SCALE = Bounds(*CLOCK_SCALES)
"""Device seconds per wall second (:data:`dropfoot.runtime.CLOCK_SCALES`)."""
SECONDS = Bounds(0.0, 86400.0)
NOISE_DEG = Bounds(0.0, 10.0)
LATENCY = Bounds(0.0, 0.5)
RECORD_INTERVAL = Bounds(0.001, 1.0)
SWITCH_INTERVAL_S = 2e-4
"""device-sim's GIL switch interval [s] (Python's default: 5 ms; see _cmd_device_sim)."""
FAULT_AT = Bounds(0.0, 3600.0)

HIL_FAULTS: dict[str, str] = {
    "port-closed": "the I/O board closes its port",
    "garbage": "the I/O board sends random bytes",
    "crc": "the I/O board corrupts the CRC of every frame",
    "seq-gap": "the I/O board skips sequence numbers",
    "sensor-silence": "the I/O board stops sending sensor frames",
    "stimulator-no-ack": "the stimulator stops acknowledging",
    "stimulator-error": "the stimulator answers with an error code",
    "controller-raise": "the controller process raises",
    "controller-nan": "the controller returns NaN",
    "controller-sleep": "the controller sleeps past its budget",
    "controller-abort": "the controller process calls abort()",
    "sigterm": "the runtime receives SIGTERM",
}
"""``dropfoot hil --fault KIND``: what goes wrong, ``--fault-at`` seconds after the board's
session starts (the runtime's connection)."""


# ---------------------------------------------------------------------------------- device-sim
def _board_faults(args: argparse.Namespace):
    from dropfoot.devicesim.board import BoardFaults
    from dropfoot.errors import SettingsError

    items = list(args.board_fault)
    items += [f"latency={args.latency}", f"jitter={args.jitter}", f"seed={args.seed}"]
    try:
        return BoardFaults.parse(items)
    except SettingsError as exc:
        raise UserError(f"--board-fault: {exc}") from None


def _stimulator_faults(args: argparse.Namespace):
    from dropfoot.devicesim.rehastim import StimulatorFaults
    from dropfoot.errors import SettingsError

    try:
        return StimulatorFaults.parse(args.stimulator_fault)
    except SettingsError as exc:
        raise UserError(f"--stimulator-fault: {exc}") from None


def _patient(args: argparse.Namespace):
    from dropfoot.devicesim.patient import PatientOptions, VirtualPatient
    from dropfoot.errors import SettingsError
    from dropfoot.fmi.library import ensure_fmus

    fmu_dir = ensure_fmus(args.fmu_dir, announce=lambda m: print(m, file=sys.stderr))
    overrides = {"muscle": component_assignments(args.muscle, "--muscle", "muscle")}
    try:
        options = PatientOptions(fmu_dir=fmu_dir, parameter_set=args.params,
                                 overrides={k: v for k, v in overrides.items() if v},
                                 mode=args.mode, standing_time=args.standing_time,
                                 calibrated_current_mA=args.current_ma,
                                 **_shared_patient_options(args))
        return VirtualPatient.from_options(options)
    except SettingsError as exc:
        raise UserError(str(exc)) from None


def _shared_patient_options(args: argparse.Namespace) -> dict[str, Any]:
    """The :class:`~dropfoot.devicesim.patient.PatientOptions` fields of the options that
    device-sim and hil share (:func:`_add_patient_options`)."""
    import math

    return {"clock_scale": args.clock_scale, "noise_amplitude": math.radians(args.noise_deg),
            "seed": args.seed, "record_interval": args.record_interval}


def _check_patient_options(args: argparse.Namespace) -> None:
    """The patient's options as device-sim will check them, before hil starts anything (a
    usage error then leaves no log folder behind)."""
    from dropfoot.devicesim.patient import PatientOptions, check_options
    from dropfoot.errors import SettingsError

    try:
        check_options(PatientOptions(**_shared_patient_options(args)))
    except SettingsError as exc:
        raise UserError(str(exc)) from None


def _add_patient_options(p: argparse.ArgumentParser) -> None:
    """The virtual patient's and its sensors' options (device-sim's, passed on by hil)."""
    add_number(p, "--clock-scale", CLOCK_SCALE, default=1.0,
               help="simulated (device) seconds per wall second (default: 1, real time)")
    add_number(p, "--noise-deg", NOISE_DEG, default=0.0, metavar="DEG",
               help="bound of the IMU angle error [deg] (default: 0; the paper's IMU: 1.8)")
    add_number(p, "--latency", LATENCY, default=0.0, metavar="S",
               help="delay of each sensor frame [s] (default: 0)")
    add_number(p, "--jitter", LATENCY, default=0.0, metavar="S",
               help="extra random delay of each sensor frame, up to this [s] (default: 0)")
    add_number(p, "--seed", Bounds(0, 2**31 - 1, integer=True), default=1,
               help="seed of the noise and the IMU mount offsets (default: 1)")
    add_number(p, "--record-interval", RECORD_INTERVAL, default=0.005, metavar="S",
               help="spacing of the rows of the patient's record, patient.csv [s], a "
                    "multiple of its 1 ms step (default: 0.005)")


def _cmd_device_sim(args: argparse.Namespace) -> int:
    from dropfoot.devicesim.board import BoardEmulator
    from dropfoot.devicesim.patient import write_patient_record
    from dropfoot.devicesim.rehastim import RehaStim2Emulator
    from dropfoot.devicesim.server import DeviceSim

    board_faults, stimulator_faults = _board_faults(args), _stimulator_faults(args)
    record = Path(args.record) if args.record else None
    patient = _patient(args)
    # the emulators' threads share the interpreter with the patient's stepping: with the
    # default 5 ms switch interval a command could wait that long for the GIL before it is
    # read and time-stamped, so that it acted on the patient later than it arrived
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    sim = DeviceSim(patient, RehaStim2Emulator(patient, stimulator_faults),
                    BoardEmulator(patient, faults=board_faults, wait_for_host=True))
    stop = {"why": None}

    def _stop(signum, frame):  # noqa: ARG001
        stop["why"] = signal.Signals(signum).name

    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        ports = sim.start()
        if args.ports_file:
            ports.write(args.ports_file)
        print(f"stimulator: {ports.stimulator}\nboard: {ports.board}", flush=True)
        end = time.monotonic() + args.duration if args.duration else None
        while stop["why"] is None and sim.alive() and (end is None or time.monotonic() < end):
            time.sleep(0.05)
    finally:
        sim.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
        if record is not None:
            record.mkdir(parents=True, exist_ok=True)
            write_patient_record(patient, record)
        patient.close()
    return 130 if stop["why"] == "SIGINT" else 0


def _add_device_sim(sub) -> None:
    p = sub.add_parser("device-sim", help="emulate the stimulator and the I/O board on "
                                          "pseudo-terminals, a virtual patient behind them",
                       description="Open two pseudo-terminals: a RehaStim2 (ScienceMode2, "
                                   "for the unmodified pysciencemode client) and the orthosis "
                                   "I/O board (docs/board-protocol.md), acting on a virtual "
                                   "patient (the plant and gait FMUs, in real time or on a "
                                   "scaled clock). Prints the two ports and serves until "
                                   "Ctrl-C, SIGTERM or --duration.")
    add_params_option(p, help="the patient's parameter set: physiological (default), "
                              "paper-fit or an .ssv file")
    p.add_argument("--mode", choices=("seated", "walking"), default="seated",
                   help="seated: the triggered cycles of section 4.4 (default); walking: "
                        "periodic cycles with ground contact")
    _add_patient_options(p)
    add_number(p, "--standing-time", SECONDS, default=2.0, metavar="S",
               help="the patient stands this long after the runtime connects, for its "
                    "calibration [s] (default: 2)")
    add_number(p, "--current-ma", Bounds(2.0, 126.0), default=20.0, metavar="MA",
               help="the current the patient's muscle model was identified at [mA] "
                    "(default: 20, the example limits' current)")
    p.add_argument("--muscle", action="append", default=[], metavar="NAME=VALUE",
                   help="override a muscle parameter of the patient (SI), repeatable")
    p.add_argument("--board-fault", action="append", default=[], metavar="NAME=VALUE",
                   help="inject a board fault (silence_after, garbage_after, "
                        "crc_errors_after, seq_gap_after, close_after [s]), repeatable")
    p.add_argument("--stimulator-fault", action="append", default=[], metavar="NAME=VALUE",
                   help="inject a stimulator fault (no_ack_after, garbage_after, "
                        "error_ack_after [replies], error_code, latency [s]), repeatable")
    p.add_argument("--ports-file", metavar="FILE",
                   help="also write the ports as JSON to FILE (for scripts)")
    add_number(p, "--duration", SECONDS, default=0.0, metavar="S",
               help="stop after this long [s] (default: 0, until Ctrl-C or SIGTERM)")
    p.add_argument("--record", metavar="DIR",
                   help="on exit, write the patient's true trajectory to DIR/patient.csv")
    add_fmu_dir_option(p)
    set_command(p, _cmd_device_sim)


# ------------------------------------------------------------------------------------ runtime
def _require_controller(args: argparse.Namespace) -> None:
    """A usage error unless the run has a controller or a protocol to play."""
    if args.protocol is None and args.controller is None:
        raise UserError("--controller is required (or --protocol identification)")


def _limits(path: str | None):
    from dropfoot.runtime.limits import load_limits

    if path is None:
        raise UserError("--limits FILE is required: the patient's safety limits (start from "
                        "dropfoot/runtime/data/limits-example.toml; docs/runtime.md)")
    return load_limits(path)


def _controller_path(text: str, fmu_dir: str) -> Path:
    from dropfoot.errors import SettingsError
    from dropfoot.fmi.library import ensure_fmus, resolve_controller

    try:
        if text.lower().endswith(".fmu"):
            return resolve_controller(text, fmu_dir)
        return resolve_controller(text, ensure_fmus(fmu_dir))
    except SettingsError as exc:
        raise UserError(str(exc)) from None


def _parameters(items: list[str]) -> dict[str, float]:
    """``--set controller.NAME=VALUE`` items: the controller FMU's start values."""
    from dropfoot.errors import SettingsError
    from dropfoot.system.scenario import parse_assignments

    try:
        parsed = parse_assignments(items)
    except SettingsError as exc:
        raise UserError(str(exc)) from None
    others = sorted(set(parsed) - {"controller"})
    if others:
        raise UserError(f"--set: the runtime sets only the controller FMU's start values "
                        f"(controller.NAME=VALUE), not {', '.join(others)}'s")
    return parsed.get("controller", {})


def _cmd_runtime(args: argparse.Namespace) -> int:
    from dropfoot.runtime.board_link import BoardLink
    from dropfoot.runtime.controller_host import ControllerHostError
    from dropfoot.runtime.loop import RuntimeSettings, RuntimeStartError, run_runtime
    from dropfoot.runtime.runlog import LOG_FILE
    from dropfoot.runtime.stimulator import StimulatorProcess

    limits = _limits(args.limits)
    _require_controller(args)
    controller = None if args.protocol else _controller_path(args.controller, args.fmu_dir)
    sequence = _sequence(args, limits) if args.protocol else None
    log_dir = Path(args.log)
    if (log_dir / LOG_FILE).exists():
        raise UserError(f"--log {log_dir}: a run log is already there; choose a new folder")
    for port, option in ((args.stimulator, "--stimulator"), (args.board, "--board")):
        if not os.path.exists(port):
            raise UserError(f"{option} {port}: no such port")
    try:   # the settings' own checks; a ValueError of the run itself is no user mistake
        settings = RuntimeSettings(controller=controller, limits=limits, cycles=args.cycles,
                                   parameters=_parameters(args.set),
                                   cycle_source=args.cycle_source,
                                   clock_scale=args.clock_scale,
                                   controller_budget=args.budget,
                                   controller_fault=_injected_fault(args))
        stimulator = StimulatorProcess(args.stimulator, channel=args.channel,
                                       current_mA=limits.current_mA)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    try:
        outcome = run_runtime(settings, stimulator, lambda: BoardLink(args.board), log_dir,
                              {"stimulator": args.stimulator, "board": args.board}, sequence)
    except ControllerHostError as exc:   # the FMU refused its parameters, or did not load
        raise UserError(str(exc)) from None
    except RuntimeStartError as exc:
        print(f"dropfoot runtime: {exc}", file=sys.stderr)
        return 1
    if sequence is not None and outcome.completed:   # a cut-short protocol writes no files
        _write_protocol_files(log_dir, args)
    done = f"{len(sequence.trials)} trials" if sequence else f"{outcome.cycles} cycles"
    print(f"{done}, {outcome.ticks} ticks, {outcome.missed_ticks} missed; "
          f"{outcome.state}: {'; '.join(outcome.reasons)}; log {outcome.log}")
    if outcome.completed:
        return 0
    return 130 if any("SIGINT" in r for r in outcome.reasons) else 1


def _sequence(args: argparse.Namespace, limits):
    from dropfoot.identification.rig import rig_trials
    from dropfoot.runtime.sequence import SequencePlayer

    tests = [t.strip() for t in (args.tests or "").split(",") if t.strip()] or None
    try:
        trials = rig_trials(tests) if tests else rig_trials()
    except ValueError as exc:
        raise UserError(f"--tests: {exc}") from None
    for trial in trials:   # refused before anything starts, not clamped mid-test
        if trial.stimulated_s > limits.per_cycle_max_s + 1e-9 or \
                trial.longest_burst_s > limits.continuous_max_s + 1e-9:
            raise UserError(
                f"--limits {args.limits}: the {trial.test} trial {trial.index} stimulates "
                f"{trial.stimulated_s:g} s ({trial.longest_burst_s:g} s without rest), but the "
                f"limits allow per_cycle_max_s = {limits.per_cycle_max_s:g} s and "
                f"continuous_max_s = {limits.continuous_max_s:g} s; an identification session "
                f"needs its own limits (start from "
                f"dropfoot/runtime/data/limits-identification.toml)")
    return SequencePlayer(trials)


def _write_protocol_files(log_dir: Path, args: argparse.Namespace) -> None:
    from dropfoot.identification.rig import write_rig_files
    from dropfoot.runtime.runlog import LOG_FILE, read_ticks

    files = write_rig_files(read_ticks(log_dir / LOG_FILE), log_dir / "tests",
                            {"log": log_dir / LOG_FILE, "limits": args.limits})
    print(f"test files: {', '.join(str(f) for f in files)} (dropfoot identify "
          f"{log_dir / 'tests'})")


def _injected_fault(args: argparse.Namespace) -> tuple[str, float] | None:
    if not getattr(args, "inject_controller_fault", None):
        return None
    kind, _, at = args.inject_controller_fault.partition("@")
    return kind, float(at or 0.0)


def _add_runtime(sub) -> None:
    p = sub.add_parser("runtime", help="host a controller FMU on the stimulator and the I/O "
                                       "board, behind the safety supervisor",
                       description="Run a controller FMU (any FMU that honours the "
                                   "controller interface) at 40 Hz on a RehaStim2 and the "
                                   "orthosis I/O board, behind the safety supervisor, for "
                                   "--cycles gait cycles; every tick goes to the run log "
                                   "(LOG/run.sqlite). Exit code 0 when the cycles completed, "
                                   "1 when a fault stopped the run, 130 on Ctrl-C.")
    p.add_argument("--controller", metavar="NAME|PATH.fmu",
                   help="hybrid, fes, pam, none (from --fmu-dir) or a controller FMU "
                        "(required unless --protocol)")
    p.add_argument("--protocol", choices=("identification",),
                   help="identification: play the tests the orthosis can record (the "
                        "Section 4.2 irc_free test and the section 4.5 probe) through the "
                        "supervisor instead of a controller, and write their files to "
                        "LOG/tests for 'dropfoot identify'")
    p.add_argument("--tests", metavar="NAME,...",
                   help="with --protocol: the tests to play (default: irc_free,probe)")
    p.add_argument("--stimulator", required=True, metavar="PORT",
                   help="the RehaStim2's serial port")
    p.add_argument("--board", required=True, metavar="PORT", help="the I/O board's serial port")
    add_number(p, "--cycles", SIMULATED_CYCLES, default=10, help="gait cycles to run (default: 10)")
    p.add_argument("--log", required=True, metavar="DIR", help="folder of the run log")
    p.add_argument("--limits", metavar="FILE.toml",
                   help="the patient's limits (required; docs/runtime.md)")
    p.add_argument("--set", action="append", default=[], metavar="controller.NAME=VALUE",
                   help="a start value of the controller FMU (SI units), repeatable")
    p.add_argument("--cycle-source", choices=("angle", "footswitch"), default="angle",
                   help="angle: the section 4.4 trigger on the measured angle (default); "
                        "footswitch: heel strikes")
    add_number(p, "--channel", Bounds(1, 8, integer=True), default=1,
               help="the stimulator channel of the tibialis anterior (default: 1)")
    add_number(p, "--budget", Bounds(0.001, 0.025), default=0.020, metavar="S",
               help="longest controller call [s] before it is a fault (default: 0.02)")
    add_number(p, "--clock-scale", CLOCK_SCALE, default=1.0,
               help="device seconds per wall second, as device-sim's (default: 1)")
    p.add_argument("--inject-controller-fault", metavar="KIND@S", help=argparse.SUPPRESS)
    add_fmu_dir_option(p)
    set_command(p, _cmd_runtime)


def add_parsers(sub) -> None:
    """Add ``device-sim``, ``runtime``, ``hil`` and ``report``."""
    _add_device_sim(sub)
    _add_runtime(sub)
    _add_hil(sub)
    _add_report(sub)


# ---------------------------------------------------------------------------------------- hil
_BOARD_FAULTS = {"port-closed": "close_after", "garbage": "garbage_after",
                 "crc": "crc_errors_after", "seq-gap": "seq_gap_after",
                 "sensor-silence": "silence_after"}
_STIMULATOR_FAULTS = {"stimulator-no-ack": "no_ack_after", "stimulator-error": "error_ack_after"}
_STIMULATOR_REPLIES_PER_S = 10
"""The emulator's faults count replies: about 9 a second of device time in a hybrid run (the
updates of each FES window and the keep-alive); an estimate that places the fault near
``--fault-at`` (the log says when it came)."""


def _python_dropfoot() -> list[str]:
    return [sys.executable, "-m", "dropfoot"]


def _fault_options(kind: str | None, at: float, clock_scale: float
                   ) -> tuple[list[str], list[str]]:
    """(device-sim's options, runtime's options) that inject ``kind`` at ``at`` s of device
    time (the board counts wall seconds from its session's start)."""
    if kind is None:
        return [], []
    if kind in _BOARD_FAULTS:
        return ["--board-fault", f"{_BOARD_FAULTS[kind]}={at / clock_scale}"], []
    if kind in _STIMULATOR_FAULTS:
        replies = max(1, round(at * _STIMULATOR_REPLIES_PER_S))
        return ["--stimulator-fault", f"{_STIMULATOR_FAULTS[kind]}={replies}"], []
    if kind.startswith("controller-"):
        return [], ["--inject-controller-fault", f"{kind.removeprefix('controller-')}@{at}"]
    return [], []   # sigterm: sent by hil itself


def _wait_for_ports(path: Path, process: subprocess.Popen, timeout: float = 120.0):
    from dropfoot.devicesim.server import DevicePorts

    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.is_file():
            return DevicePorts.read(path)
        if process.poll() is not None:
            raise UserError(f"device-sim exited with code {process.returncode} before opening "
                            f"its ports")
        time.sleep(0.05)
    raise UserError(f"device-sim did not open its ports within {timeout:g} s")


def _log_time(log: Path) -> float:
    """The newest tick's device time in a run log being written (0 before any)."""
    import sqlite3

    from dropfoot.runtime.runlog import LOG_FILE

    try:
        with sqlite3.connect(f"file:{log / LOG_FILE}?mode=ro", uri=True, timeout=0.1) as db:
            # the newest row, not MAX(t): the same value (ticks are appended in time order)
            # without a scan of the unindexed table every 20 ms
            row = db.execute("SELECT t FROM ticks ORDER BY rowid DESC LIMIT 1").fetchone()
            return float(row[0] or 0.0) if row else 0.0
    except sqlite3.Error:
        return 0.0


def _die_with_parent() -> None:
    """In a child of ``hil``: Linux sends it SIGTERM when ``hil`` dies, however it dies (a
    device-sim left behind would hold its patient and its terminals forever)."""
    import ctypes

    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass


def _exit_on_sigterm(signum, frame) -> None:  # noqa: ARG001
    raise SystemExit(128 + signal.SIGTERM)


def _send_sigterm_after(runtime: subprocess.Popen, log: Path, at: float) -> None:
    """SIGTERM to the runtime once its ticks reach ``at`` seconds of device time."""
    while runtime.poll() is None:
        if _log_time(log) >= at:
            runtime.send_signal(signal.SIGTERM)
            return
        time.sleep(0.02)


def _cmd_hil(args: argparse.Namespace) -> int:
    from dropfoot.fmi.library import ensure_fmus
    from dropfoot.runtime.report import write_report
    from dropfoot.runtime.runlog import LOG_FILE

    log = Path(args.log)
    if (log / LOG_FILE).exists():
        raise UserError(f"--log {log}: a run log is already there; choose a new folder")
    default_limits = "limits-identification.toml" if args.protocol else "limits-example.toml"
    limits_file = args.limits or str(Path(__file__).parents[1] / "runtime" / "data"
                                      / default_limits)
    limits = _limits(limits_file)
    _require_controller(args)
    _check_patient_options(args)
    fmu_dir = ensure_fmus(args.fmu_dir, announce=lambda m: print(m, file=sys.stderr))
    what = ["--protocol", args.protocol] if args.protocol else \
        ["--controller", str(_controller_path(args.controller, str(fmu_dir)))]
    sim_faults, runtime_faults = _fault_options(args.fault, args.fault_at, args.clock_scale)
    log.mkdir(parents=True, exist_ok=True)
    ports_file = Path(tempfile.mkdtemp(prefix="dropfoot_hil_")) / "ports.json"
    sim_cmd = _python_dropfoot() + [
        "device-sim", "--ports-file", str(ports_file), "--record", str(log),
        "--params", args.params, "--clock-scale", str(args.clock_scale),
        "--noise-deg", str(args.noise_deg), "--latency", str(args.latency),
        "--jitter", str(args.jitter), "--current-ma", str(limits.current_mA),
        "--record-interval", str(args.record_interval),
        "--fmu-dir", str(fmu_dir), "--seed", str(args.seed)] + sim_faults
    sim = subprocess.Popen(sim_cmd, stdout=subprocess.DEVNULL, preexec_fn=_die_with_parent)
    runtime = None
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)   # so the finally runs
    try:
        ports = _wait_for_ports(ports_file, sim)
        runtime_cmd = _python_dropfoot() + ["runtime"] + what + [
            "--stimulator", ports.stimulator,
            "--board", ports.board, "--cycles", str(args.cycles), "--log", str(log),
            "--limits", limits_file, "--clock-scale", str(args.clock_scale),
            "--fmu-dir", str(fmu_dir)] + [f"--set={item}" for item in args.set] + runtime_faults
        runtime = subprocess.Popen(runtime_cmd, preexec_fn=_die_with_parent)
        if args.fault == "sigterm":
            _send_sigterm_after(runtime, log, args.fault_at)
        code = runtime.wait()
    finally:
        # the runtime first (it stops the stimulation safely on SIGTERM), then the devices
        for process in (runtime, sim):
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait()
        signal.signal(signal.SIGTERM, previous)
        shutil.rmtree(ports_file.parent, ignore_errors=True)
    if (log / LOG_FILE).exists() and not args.protocol:
        files = write_report(log, log / "report")
        summary = json.loads((log / "report" / "summary.json").read_text(encoding="utf-8"))
        measured = summary["measured"]
        print(f"report: {len(files)} files in {log / 'report'}; "
              f"{measured.get('cycles', 0)} cycles measured"
              + (f", accuracy {measured['accuracy_mean']:.1f} %, J_tracking "
                 f"{measured['J_tracking_mean']:.2f}" if measured.get("cycles") else ""))
    return code


def _add_hil(sub) -> None:
    p = sub.add_parser("hil", help="hardware-in-the-loop: device-sim and the runtime together "
                                   "over pseudo-terminals",
                       description="Start 'dropfoot device-sim' (the emulated RehaStim2 and "
                                   "I/O board, a virtual patient behind them) and 'dropfoot "
                                   "runtime' on its ports, run --cycles cycles, then write "
                                   "the report of the run log (LOG/report). The demo and the "
                                   "tests' entry point. Faults by name: "
                                   + "; ".join(f"{k}: {v}" for k, v in HIL_FAULTS.items()))
    p.add_argument("--controller", metavar="NAME|PATH.fmu",
                   help="hybrid, fes, pam, none (from --fmu-dir) or a controller FMU "
                        "(required unless --protocol)")
    p.add_argument("--protocol", choices=("identification",),
                   help="identification: the runtime plays the orthosis's identification "
                        "tests instead of a controller (their files in LOG/tests)")
    add_number(p, "--cycles", SIMULATED_CYCLES, default=10, help="gait cycles (default: 10)")
    p.add_argument("--log", required=True, metavar="DIR", help="folder of the run log")
    p.add_argument("--fault", choices=list(HIL_FAULTS), help="inject this fault")
    add_number(p, "--fault-at", FAULT_AT, default=4.0, metavar="S",
               help="when the fault comes, after the runtime's first tick [s] (default: 4)")
    p.add_argument("--limits", metavar="FILE.toml",
                   help="the patient's limits (default: the example limits, or the "
                        "identification example with --protocol)")
    add_params_option(p, help="the virtual patient's parameter set (default: physiological)")
    p.add_argument("--set", action="append", default=[], metavar="controller.NAME=VALUE",
                   help="a start value of the controller FMU, repeatable")
    _add_patient_options(p)
    add_fmu_dir_option(p)
    set_command(p, _cmd_hil)


# ------------------------------------------------------------------------------------- report
def _cmd_report(args: argparse.Namespace) -> int:
    from dropfoot.runtime.report import write_report
    from dropfoot.runtime.runlog import LOG_FILE

    log = Path(args.log)
    path = log / LOG_FILE if log.is_dir() else log
    if not path.is_file():
        raise UserError(f"{args.log}: no run log ({LOG_FILE}) there")
    out = Path(args.out) if args.out else path.parent / "report"
    import sqlite3

    try:
        files = write_report(path, out)
    except (KeyError, ValueError, sqlite3.Error) as exc:
        raise UserError(f"{path}: not a readable run log ({exc})") from None
    print(f"{len(files)} files in {out}")
    return 0


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="turn a device run's log into cycles.csv, summary.json "
                                      "and figures",
                       description="Score a run log (LOG/run.sqlite of 'dropfoot runtime' or "
                                   "'dropfoot hil') as 'simulate' scores a simulation: "
                                   "cycles.csv (eq. 23 accuracy and the tracking term per "
                                   "triggered cycle), summary.json (with the tick timing) and "
                                   "the figures; with the virtual patient's patient.csv also "
                                   "cycles_true.csv.")
    p.add_argument("log", metavar="LOG", help="the run's log folder or its run.sqlite")
    p.add_argument("--out", metavar="DIR", help="output folder (default: LOG/report)")
    set_command(p, _cmd_report)
