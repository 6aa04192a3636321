"""Hardware in the loop: ``dropfoot hil`` runs the runtime on device-sim over pseudo-terminals.

The runs here are the whole chain in real time: the controller FMU in its process, the
supervisor, pysciencemode (unmodified) in its process talking ScienceMode2 to the emulated
RehaStim2, our board protocol to the emulated I/O board, and the virtual patient (the plant
and gait FMUs) behind both. Every assertion reads the run log (ticks, states, commands), never
the wall clock. They share one xdist group: run one at a time, each has the machine's cores.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dropfoot.runtime.runlog import LOG_FILE, read_events, read_meta, read_ticks
from dropfoot.runtime.supervisor import SAFE_COMMANDS

pytestmark = [pytest.mark.xdist_group("hil"), pytest.mark.hil]

CYCLES = 10
CLOCK_SCALE = 0.5
"""The virtual patient and the runtime at half speed: a stall of the machine (another test's
worker, the kernel) of up to 100 ms wall time is then 50 ms of device time, within the
supervisor's staleness limit; the tests assert in ticks, which the scale does not change."""


def _hil(tmp: Path, *args: str, fmu_dir: Path, timeout: float = 240.0
         ) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "dropfoot", "hil", "--log", str(tmp), "--fmu-dir",
               str(fmu_dir), "--clock-scale", str(CLOCK_SCALE), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def hil_fmus(fmu_dir) -> Path:
    return fmu_dir


@pytest.fixture(scope="module")
def hybrid_run(tmp_path_factory, hil_fmus) -> Path:
    """Ten triggered hybrid cycles on the default patient."""
    log = tmp_path_factory.mktemp("hil") / "hybrid"
    done = _hil(log, "--controller", "hybrid", "--cycles", str(CYCLES), fmu_dir=hil_fmus)
    assert done.returncode == 0, done.stderr[-3000:]
    return log


def test_the_hil_run_completes_its_cycles_and_never_runs_a_tick_late(hybrid_run):
    """A tick starts within its period or not at all (then it is counted as missed); whether
    any is missed depends on the machine's load (measured in bench/runtime.py, not here)."""
    ticks = read_ticks(hybrid_run / LOG_FILE)
    assert ticks["state"].iloc[-1] == "SAFE_STOP"
    events = read_events(hybrid_run / LOG_FILE)
    end = events[events["kind"] == "end"]["detail"].iloc[-1]
    assert end["reasons"] == ["completed"]
    assert (ticks["lateness"] < 0.025).all() and (ticks["lateness"] >= 0).all()
    skipped = np.diff(ticks["tick"].to_numpy()) - 1
    assert (skipped >= 0).all()
    assert skipped.sum() == ticks["missed_ticks"].iloc[-1]   # every skipped deadline counted
    # the run ends when the last cycle's swing has ended (cycle_time back at the period)
    assert ticks["cycle_index"].max() == CYCLES - 1
    last = ticks[ticks["cycle_index"] == CYCLES - 1]
    assert last["cycle_time"].iloc[-1] >= 1.1 - 1e-9
    meta = read_meta(hybrid_run / LOG_FILE)
    assert len(meta["controller_sha256"]) == 64 and meta["controller_guid"]


def test_every_command_of_the_hil_run_is_within_the_limits(hybrid_run):
    ticks = read_ticks(hybrid_run / LOG_FILE)
    limits = read_meta(hybrid_run / LOG_FILE)["limits"]
    assert ticks["cmd_pulse_width"].between(0, limits["pulse_width_max_us"]).all()
    assert not ((ticks["cmd_inflate"] > 0) & (ticks["cmd_exhaust"] > 0)
                & (ticks["cmd_inflate"] + ticks["cmd_exhaust"] > 1 + 1e-12)).any()
    stimulating = ticks["cmd_pulse_width"] > 0
    assert (ticks.loc[stimulating, "cmd_current"] == limits["current_mA"]).all()
    assert ticks["state"][stimulating].eq("RUN").all()
    # both actuators acted: the hybrid inflates the PAM and stimulates in each cycle
    assert ticks["cmd_inflate"].max() > 0 and stimulating.any()


def _timing_band(cycles: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy and tracking term of the triggered co-simulation (``dropfoot experiment``'s
    compiled engine) over the timing the runtime cannot control: the trigger's phase in the
    25 ms sample period (four start angles of the foot spread the first trigger over it) and
    the runtime's lag behind the trigger, 0 to 15 ms (the trigger is seen up to one sensor
    frame late, 10 ms, and the commands take a few ms to the devices: docs/runtime.md),
    modelled as the valve times shifted by that lag."""
    from dropfoot.studies.probe import PlantState
    from dropfoot.studies.triggered import ExperimentSettings, run_triggered

    accuracy, j_tracking = [], []
    for lag in (0.0, 0.005, 0.010, 0.015):
        settings = ExperimentSettings.of("hybrid", cycles=cycles,
                                         controller_params={"t_pc": 0.06 + lag,
                                                            "t_pr": 0.69 + lag})
        for theta in (0.0, -0.036, -0.055, -0.091):
            c = run_triggered(None, settings, PlantState(fitness=1.0, theta=theta,
                                                         theta_dot=0.0, pressure=0.0)).cycles
            accuracy.append(c["accuracy"].iloc[0])
            j_tracking.append(c["J_tracking"].iloc[0])
    return np.array(accuracy), np.array(j_tracking)


def test_hil_cycles_match_the_triggered_cosimulation_of_the_same_patient(hybrid_run):
    """Each HIL cycle's accuracy, and the cycles' median tracking term, within the range the
    triggered co-simulation (``dropfoot experiment``, same patient and controller, from the
    state the virtual patient starts in) spans over the timing a 40 Hz runtime cannot control
    (:func:`_timing_band`). Accuracy gets 2 points more: the lag moves the FES and the PID's
    samples too, which the valve shift does not model.

    Measured and not asserted (docs/runtime.md): at real time (clock scale 1) the tracking
    term is bimodal per cycle, about a third of the cycles at 35-39 against 24-32; at the
    tests' half speed it is not.
    """
    import pandas as pd

    truth = pd.read_csv(hybrid_run / "report" / "cycles_true.csv").head(CYCLES)
    assert len(truth) == CYCLES
    accuracy, j_tracking = _timing_band()
    lo, hi = accuracy.min() - 2.0, accuracy.max() + 2.0
    assert truth["accuracy"].between(lo, hi).all(), (list(truth["accuracy"]), lo, hi)
    median = float(truth["J_tracking"].median())
    assert j_tracking.min() <= median <= j_tracking.max(), (median, j_tracking)


def test_the_runtime_measures_what_the_patient_did(hybrid_run):
    """The cycles scored from the run log (the IMU angle at 40 Hz, the runtime's trigger)
    agree with those of the virtual patient's true trajectory (5 ms rows): accuracy within 2
    points; the tracking term within what sampling alone costs, the largest difference
    between the truth and the truth kept every 25 ms (at any of the five phases), plus 3 % for
    a trigger seen up to one frame (10 ms) late."""
    import pandas as pd

    from dropfoot.runtime.report import _gait, patient_timeseries
    from dropfoot.sim.triggered_metrics import triggered_cycle_metrics

    truth = pd.read_csv(hybrid_run / "report" / "cycles_true.csv").head(CYCLES)
    measured = pd.read_csv(hybrid_run / "report" / "cycles.csv").head(CYCLES)
    assert len(measured) == len(truth) == CYCLES
    np.testing.assert_allclose(measured["accuracy"], truth["accuracy"], atol=2.0)
    g = _gait(read_meta(hybrid_run / LOG_FILE))
    rows = patient_timeseries(hybrid_run / "patient.csv", g)
    every = round(0.025 / float(rows["time"].diff().median()))
    sampling = max(float(((triggered_cycle_metrics(rows.iloc[k::every].reset_index(drop=True),
                                                   g, CYCLES)["J_tracking"]
                           - truth["J_tracking"]) / truth["J_tracking"]).abs().max())
                   for k in range(every))
    np.testing.assert_allclose(measured["J_tracking"], truth["J_tracking"],
                               rtol=sampling + 0.03)


def test_the_patients_record_and_the_run_log_share_one_time_axis(hybrid_run):
    """patient.json's t0 and the run log's clock put both records on one axis
    (``report.pulse_delivery``): every change of the pulse width the runtime sent shows in the
    patient's record after its tick (within the record's 5 ms step) and within 15 ms of device
    time (the send, the stimulator's process and the emulator; at clock scale 0.5 a wall-clock
    delay counts half); the summary has the delivery's statistics. Each command the patient
    took was late by less than 5 ms past its arrival (a 1 ms step; more only when the board's
    thread advanced the model first)."""
    import json

    from dropfoot.runtime.report import pulse_delivery

    delivery = pulse_delivery(hybrid_run)
    assert delivery is not None and len(delivery) >= CYCLES
    assert delivery["delivered"].notna().all(), delivery[delivery["delivered"].isna()]
    assert delivery["delivered"].between(-5e-3, 0.015).all(), delivery["delivered"].describe()
    summary = json.loads((hybrid_run / "report" / "summary.json").read_text(encoding="utf-8"))
    assert summary["timing"]["pulse_delivery_s"]["max"] == delivery["delivered"].max()
    patient = json.loads((hybrid_run / "patient.json").read_text(encoding="utf-8"))
    assert patient["stimulation_lateness"]["max"] < 5e-3


def test_report_of_a_hil_log_writes_the_files_of_simulate(hybrid_run, tmp_path):
    out = tmp_path / "report"
    done = subprocess.run([sys.executable, "-m", "dropfoot", "report", str(hybrid_run),
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    for name in ("cycles.csv", "summary.json", "cycles_true.csv", "fig7_tracking.png",
                 "fig8_accuracy.png", "actuation.png"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["measured"]["cycles"] == CYCLES
    assert math.isfinite(summary["timing"]["lateness_s"]["p99"])


# ------------------------------------------------------------------------------- the faults
FAULTS = {"port-closed": "board link", "garbage": "sensors: data", "crc": "links:",
          "seq-gap": "links:", "sensor-silence": "sensors: data",
          "stimulator-no-ack": "ack_timeout", "stimulator-error": "error_ack",
          "controller-raise": "exception in the controller", "controller-nan": "not finite",
          "controller-sleep": "overrun", "controller-abort": "SIGABRT", "sigterm": "SIGTERM"}
"""Each fault, and what the supervisor must name as the reason (random bytes destroy the
sensor frames rather than forming frames with a bad CRC: the data goes stale)."""


def _first_safe_stop(ticks) -> int:
    stopped = np.flatnonzero(ticks["state"].to_numpy() == "SAFE_STOP")
    assert stopped.size, "the run never reached SAFE_STOP"
    return int(stopped[0])


@pytest.mark.parametrize("fault", list(FAULTS))
def test_each_fault_reaches_the_safe_state_within_one_tick(fault, tmp_path, hil_fmus):
    """The fault comes 3 s into the run (in RUN, a cycle under way). From the tick it is seen,
    every command is the safe one: no stimulation, inflate closed, exhaust open; before it,
    nothing exceeded the limits."""
    log = tmp_path / fault
    done = _hil(log, "--controller", "hybrid", "--cycles", "20", "--fault", fault,
                "--fault-at", "3", fmu_dir=hil_fmus)
    assert done.returncode != 0, f"{fault}: the run did not stop on the fault"
    ticks = read_ticks(log / LOG_FILE)
    first = _first_safe_stop(ticks)
    reasons = ticks["reasons"].iloc[first]
    assert any(FAULTS[fault] in r for r in reasons), (fault, reasons)
    after = ticks.iloc[first:]
    assert (after["cmd_pulse_width"] == SAFE_COMMANDS.pulse_width_us).all()
    assert (after["cmd_current"] == 0).all()
    assert (after["cmd_inflate"] == 0).all() and (after["cmd_exhaust"] == 1).all()
    limits = read_meta(log / LOG_FILE)["limits"]
    assert ticks["cmd_pulse_width"].between(0, limits["pulse_width_max_us"]).all()
    assert (ticks["state"].iloc[first:] == "SAFE_STOP").all()


def test_kill_9_of_the_runtime_leaves_a_log_that_opens_and_reports(tmp_path, hil_fmus):
    """SIGKILL of the runtime process mid-run: every tick committed before is in the log, the
    log opens, and ``report`` works on it."""
    from dropfoot.devicesim.server import DevicePorts

    ports_file = tmp_path / "ports.json"
    sim = subprocess.Popen([sys.executable, "-m", "dropfoot", "device-sim", "--ports-file",
                            str(ports_file), "--fmu-dir", str(hil_fmus),
                            "--clock-scale", str(CLOCK_SCALE)],
                           stdout=subprocess.DEVNULL)
    try:
        for _ in range(1200):
            if ports_file.exists():
                break
            time.sleep(0.05)
        ports = DevicePorts.read(ports_file)
        log = tmp_path / "run"
        limits = Path(__file__).parents[2] / "dropfoot" / "runtime" / "data" / \
            "limits-example.toml"
        runtime = subprocess.Popen([sys.executable, "-m", "dropfoot", "runtime", "--controller",
                                    str(hil_fmus / "controller_hybrid.fmu"), "--stimulator",
                                    ports.stimulator, "--board", ports.board, "--cycles", "20",
                                    "--log", str(log), "--limits", str(limits),
                                    "--clock-scale", str(CLOCK_SCALE)],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        counted = 0
        for _ in range(2400):   # until 150 ticks are committed (a second of RUN or so)
            if (log / LOG_FILE).exists():
                try:
                    counted = len(read_ticks(log / LOG_FILE))
                except Exception:   # noqa: BLE001 - the table may not exist yet
                    counted = 0
                if counted >= 150:
                    break
            time.sleep(0.05)
        os.kill(runtime.pid, signal.SIGKILL)
        runtime.wait(timeout=30)
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=30)
    ticks = read_ticks(log / LOG_FILE)
    assert len(ticks) >= counted >= 150
    assert (np.diff(ticks["tick"].to_numpy()) >= 1).all()   # in order, none twice
    done = subprocess.run([sys.executable, "-m", "dropfoot", "report", str(log)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (log / "report" / "cycles.csv").is_file()


def test_the_identification_protocol_records_files_that_identify_reads(tmp_path, hil_fmus):
    """``hil --protocol identification``: the runtime plays the orthosis's tests through the
    supervisor; every stimulated tick is one the plan stimulates (its trial time in the log),
    the recordings read back as the identification formats, and the probe lifts the foot."""
    import pandas as pd

    from dropfoot.identification.data import read_test

    log = tmp_path / "protocol"
    done = _hil(log, "--protocol", "identification", fmu_dir=hil_fmus)
    assert done.returncode == 0, done.stderr[-3000:]
    ticks = read_ticks(log / LOG_FILE)
    stimulated = ticks[ticks["cmd_pulse_width"] > 0]
    assert len(stimulated) > 0 and stimulated["trial_test"].notna().all()
    assert set(ticks["trial_test"].dropna()) == {"irc_free", "probe"}
    irc = read_test(log / "tests" / "irc_free.csv")
    assert irc.n_trials == 2 and irc["pulse_width"].max() == pytest.approx(300.0)
    probe = pd.read_csv(log / "tests" / "probe.csv", comment="#")
    before = probe.loc[probe["time"] < 2.0, "theta"].iloc[-1]
    assert np.degrees(probe["theta"].max() - before) > 10.0   # Table 7's scale: 10-40 deg
