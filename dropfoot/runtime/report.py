"""A device run's log as a simulation's files: ``cycles.csv``, ``summary.json``, figures.

The run log (:mod:`.runlog`) holds what the runtime measured and sent at each tick. Its table
is renamed into the master's columns (``ankle.theta``, ``gait.cycle_time``, ...) and scored by
the same functions as a triggered co-simulation
(:func:`~dropfoot.sim.triggered_metrics.triggered_cycle_metrics`) and drawn by the same
figures, so a clinic run and a simulation compare side by side.

What a device cannot measure stays unknown: the muscle's fitness (the ``fatigue`` column is
NaN unless the controller estimates it). A hardware-in-the-loop run also leaves the virtual
patient's true trajectory (``patient.csv`` of ``dropfoot device-sim --record``); it is scored
the same way into ``cycles_true.csv``, which has the fatigue, and against which the measured
cycles are checked.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from dropfoot.io.outputs import PATIENT_CSV, PATIENT_JSON
from dropfoot.model.gait import reference_angle
from dropfoot.model.parameters import SAMPLE_PERIOD
from dropfoot.runtime.gait_events import gait_parameters
from dropfoot.runtime.runlog import LOG_FILE, read_events, read_meta, read_ticks
from dropfoot.sim.triggered_metrics import triggered_cycle_metrics

__all__ = ["pulse_delivery", "log_timeseries", "patient_timeseries", "timing_summary",
           "write_report"]


def _gait(meta: dict[str, Any]) -> Any:
    """The gait timing the run used: the loop's (``gait_used``: the settings' over the
    controller FMU's own start values); a log cut before its loop began has only the
    settings' timing."""
    used = meta.get("gait_used")
    if used is None:
        params = dict(meta.get("controller_parameters") or {})
        used = {**{k: params[k] for k in ("cycle_period", "t_swing") if k in params},
                **dict(meta.get("gait") or {})}
    return gait_parameters(used)


def _swing(cycle_time: np.ndarray, index: np.ndarray, g: Any) -> np.ndarray:
    return ((cycle_time >= g.t_swing - 1e-9) & (cycle_time < g.cycle_period)
            & (index >= 0)).astype(float)


def _frame(time: np.ndarray, index: np.ndarray, cycle_time: np.ndarray, theta: np.ndarray,
           fitness: np.ndarray, pressure: np.ndarray, pulse: np.ndarray, g: Any
           ) -> pd.DataFrame:
    """The master's columns (those the metrics and the figures read)."""
    finite = np.isfinite(cycle_time)
    ref = np.full(cycle_time.shape, math.nan)
    ref[finite] = reference_angle(cycle_time[finite], g.cycle_period)
    return pd.DataFrame({"time": time, "gait.cycle_index": index, "gait.cycle_time": cycle_time,
                         "gait.in_swing": _swing(cycle_time, index, g), "gait.theta_ref": ref,
                         "ankle.theta": theta, "muscle.fitness": fitness,
                         "pam_valve.pressure": pressure, "controller.pulse_width": pulse})


def log_timeseries(log: Path | str) -> tuple[pd.DataFrame, Any]:
    """The measured run as the master's table: a row per tick from the first cycle's start,
    and the gait parameters it was run with.

    ``time`` is the controller's time (tick times the sample period); ``ankle.theta`` the
    angle the runtime measured; ``controller.pulse_width`` the pulse width sent (after the
    supervisor); ``muscle.fitness`` NaN (not measurable).
    """
    path = _log_file(log)
    meta = read_meta(path)
    g = _gait(meta)
    ticks = read_ticks(path)
    ticks = ticks[ticks["cycle_index"].fillna(-1) >= 0]
    period = float(meta.get("sample_period", SAMPLE_PERIOD))
    n = len(ticks)
    df = _frame(ticks["tick"].to_numpy(float) * period, ticks["cycle_index"].to_numpy(float),
                ticks["cycle_time"].to_numpy(float), ticks["theta"].to_numpy(float),
                np.full(n, math.nan), ticks["pressure"].to_numpy(float),
                ticks["cmd_pulse_width"].to_numpy(float), g)
    return df.reset_index(drop=True), g


def patient_timeseries(csv: Path | str, g: Any) -> pd.DataFrame:
    """The virtual patient's true trajectory (``patient.csv``) as the master's table."""
    p = pd.read_csv(csv)
    p = p[p["standing"] == 0] if "standing" in p else p
    return _frame(p["time"].to_numpy(float), p["cycle_index"].to_numpy(float),
                  p["cycle_time"].to_numpy(float), p["theta"].to_numpy(float),
                  p["fitness"].to_numpy(float), p["pressure"].to_numpy(float),
                  p["pulse_width"].to_numpy(float), g).reset_index(drop=True)


def _stats(values: pd.Series) -> dict[str, float]:
    v = values.dropna().to_numpy(float)
    if v.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)),
            "max": float(v.max())}


def timing_summary(log: Path | str) -> dict[str, Any]:
    """Tick lateness, controller call, tick work, sensor age and the stimulator's round trip
    (p50 / p99 / max [s]), missed ticks, and how the run ended."""
    path = _log_file(log)
    ticks = read_ticks(path)
    events = read_events(path)
    ends = events[events["kind"] == "end"]["detail"].tolist()
    end = ends[-1] if ends else {}
    if isinstance(end, str):
        end = json.loads(end)
    return {
        "ticks": int(len(ticks)),
        "missed_ticks": int(ticks["missed_ticks"].max()) if len(ticks) else 0,
        "lateness_s": _stats(ticks["lateness"]),
        "controller_call_s": _stats(ticks["controller_call"]),
        "tick_work_s": _stats(ticks["tick_work"]),
        "sensor_age_s": _stats(ticks["sensor_age"]),
        "stimulator_round_trip_s": _stats(ticks["stim_ack_latency"]),
        "end_latency_s": _stats(ticks["sensor_age"] + ticks["tick_work"]),
        "final_state": str(ticks["state"].iloc[-1]) if len(ticks) else None,
        "end": end,
    }


DELIVERY_WINDOW_S = (-5e-3, 0.05)
"""Where :func:`pulse_delivery` looks for a command in the patient's record, from its tick [s]
of device time: from a record step before it (the record's grid) to two samples after."""


def pulse_delivery(log: Path | str) -> pd.DataFrame | None:
    """When each change of the pulse width the runtime sent reached the virtual patient.

    Needs the patient's record and its clock beside the run log (``hil`` writes them; the
    record's own spacing, ``--record-interval``, is the resolution). The run log's ``clock``
    meta and ``patient.json`` put both on one time axis
    (:data:`~dropfoot.io.outputs.PATIENT_JSON`).

    Returns
    -------
    pandas.DataFrame or None
        Per change: ``t`` (the tick, device time [s]), ``pulse_width`` [us], ``delivered``
        (from the tick to the first record row with it [s]; NaN when not found within
        :data:`DELIVERY_WINDOW_S`) and ``reported`` (the controller's ``last_send_delay`` at
        the next tick [s], NaN when it has none). None without the records.
    """
    path = _log_file(log)
    clock_file, record_file = path.parent / PATIENT_JSON, path.parent / PATIENT_CSV
    clock = read_meta(path).get("clock")
    if clock is None or not clock_file.is_file() or not record_file.is_file():
        return None
    patient = json.loads(clock_file.read_text(encoding="utf-8"))
    shift = (clock["monotonic0"] - patient["t0_monotonic"]) * patient["clock_scale"]
    rows = pd.read_csv(record_file)
    times, widths = rows["time"].to_numpy(float), rows["pulse_width_command"].to_numpy(float)
    ticks = read_ticks(path).dropna(subset=["cmd_pulse_width"]).reset_index(drop=True)
    sent = ticks["cmd_pulse_width"].round()
    reported = (ticks["in_last_send_delay"] if "in_last_send_delay" in ticks
                else pd.Series(math.nan, index=ticks.index)).shift(-1)
    changed = ticks.index[sent.diff().abs() > 0.5]
    out = []
    for k in changed:
        at = ticks.at[k, "t"] + shift
        near = (times >= at + DELIVERY_WINDOW_S[0]) & (times <= at + DELIVERY_WINDOW_S[1])
        took = np.flatnonzero(near & (np.abs(widths - sent[k]) < 0.5))
        out.append((ticks.at[k, "t"], sent[k], times[took[0]] - at if took.size else math.nan,
                    reported[k]))
    return pd.DataFrame(out, columns=["t", "pulse_width", "delivered", "reported"])


def _log_file(log: Path | str) -> Path:
    path = Path(log)
    return path / LOG_FILE if path.is_dir() else path


def _cycle_summary(cycles: pd.DataFrame) -> dict[str, Any]:
    if not len(cycles):
        return {"cycles": 0}
    return {"cycles": int(len(cycles)),
            "accuracy_mean": float(cycles["accuracy"].mean()),
            "J_tracking_mean": float(cycles["J_tracking"].mean()),
            "fatigue_final": float(cycles["fatigue"].iloc[-1]),
            "peak_pulse_width_us": float(cycles["peak_pulse_width_us"].max()),
            "peak_pressure_kPa": float(cycles["peak_pressure_kPa"].max()),
            "violations": int(cycles["violations"].sum())}


def write_report(log: Path | str, out_dir: Path | str, figures: bool = True) -> list[Path]:
    """Write ``cycles.csv``, ``summary.json`` (and ``cycles_true.csv`` when the log folder
    has the virtual patient's ``patient.csv``) and the figures of ``simulate`` into
    ``out_dir`` (created).

    Returns
    -------
    list of Path
        The files written.
    """
    from dropfoot.io import plots
    from dropfoot.io.outputs import json_safe

    out = Path(out_dir)
    path = _log_file(log)
    meta = read_meta(path)
    df, g = log_timeseries(path)
    out.mkdir(parents=True, exist_ok=True)   # only once the log has been read
    cycles = triggered_cycle_metrics(df, g)
    written = [out / "cycles.csv"]
    cycles.to_csv(written[0], index=False)
    summary: dict[str, Any] = {"source": str(path), "measured": _cycle_summary(cycles),
                               "timing": timing_summary(path),
                               "controller_fmu": meta.get("controller_fmu"),
                               "controller_sha256": meta.get("controller_sha256"),
                               "limits": meta.get("limits")}
    truth_file = path.parent / PATIENT_CSV
    if truth_file.is_file():
        truth = triggered_cycle_metrics(patient_timeseries(truth_file, g), g)
        truth.to_csv(out / "cycles_true.csv", index=False)
        written.append(out / "cycles_true.csv")
        summary["true"] = _cycle_summary(truth)
    delivery = pulse_delivery(path)
    if delivery is not None:
        summary["timing"]["pulse_delivery_s"] = _stats(delivery["delivered"])
        summary["timing"]["pulse_delivery_after_report_s"] = _stats(
            delivery["delivered"] - delivery["reported"])
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False)
                                      + "\n", encoding="utf-8")
    written.append(out / "summary.json")
    if figures and len(cycles):
        written += [plots.fig7_tracking(df, cycles, out, label="device run",
                                        cycle_period=g.cycle_period, t_swing=g.t_swing),
                    plots.fig8_accuracy(cycles, out, label="device run"),
                    plots.actuation(df, out, label="device run", total=len(cycles))]
    return written
