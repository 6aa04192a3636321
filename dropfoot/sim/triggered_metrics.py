"""Metrics of triggered gait cycles (§4.4): cycles that start at the trigger, not on a clock.

Shared by the triggered experiment (:mod:`dropfoot.studies.triggered`) and the device runtime's
report (:mod:`dropfoot.runtime.report`), which scores a clinic or hardware-in-the-loop run's log
the same way.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from dropfoot.sim.metrics import count_violations, reference_column, tracking_accuracy

__all__ = ["triggered_cycle_metrics"]

_EDGE = 1e-9
"""Round-off tolerance on cycle_time at swing onset [s]."""


def triggered_cycle_metrics(df: pd.DataFrame, gait_params: Any,
                            cycles: int | None = None) -> pd.DataFrame:
    """Per-cycle metrics of a triggered run (see the module docstring).

    Parameters
    ----------
    df
        Master table of the run (``gait.*``, ``ankle.theta``, ``muscle.fitness``,
        ``pam_valve.pressure``, ``controller.pulse_width``), recorded at every base step.
    gait_params
        Gait parameters (``cycle_period``).
    cycles
        Keep at most this many completed cycles.

    Returns
    -------
    pandas.DataFrame
        One row per completed cycle: ``cycle``, ``t_start`` (trigger), ``t_swing_end``,
        ``t_next`` (next trigger or the table's end), ``theta_onset_deg``, ``accuracy`` (eq. 23,
        %), ``J_tracking`` (integral over the swing of the error squared, deg² s),
        ``fatigue`` (``1 - fitness`` at ``t_next``), ``peak_pulse_width_us``,
        ``peak_pressure_kPa``, ``violations`` (eq. 18). A cycle without the row at which its
        swing ends is not completed.
    """

    T = gait_params.cycle_period
    t = df["time"].to_numpy()
    index = df["gait.cycle_index"].to_numpy()
    ct = df["gait.cycle_time"].to_numpy()
    # The gait FMU's in_swing can miss the trigger instant itself: there cycle_time is
    # t - (t - t_swing), which round-off may put just below t_swing. A cycle is running from
    # t_swing (within round-off) to cycle_period; between cycles cycle_time rests at T.
    swing = (ct >= gait_params.t_swing - _EDGE) & (ct < T) & (index >= 0)
    theta = df["ankle.theta"].to_numpy()
    ref = df[reference_column(df)].to_numpy()
    fitness = df["muscle.fitness"].to_numpy()
    pressure = df["pam_valve.pressure"].to_numpy()
    pulse = df["controller.pulse_width"].to_numpy()
    rows = []
    for c in range(int(index.max(initial=-1)) + 1):  # none in an empty table
        own = np.flatnonzero(index == c)
        run = own[swing[own]]
        if run.size == 0:
            break
        ended = own[(own > run[-1]) & (ct[own] >= T)]
        if ended.size == 0:
            break
        closed = np.append(run, ended[0])
        last = own[-1]
        nxt = last + 1 if last + 1 < len(t) else last
        error_deg = np.degrees(ref[closed] - theta[closed])
        rows.append({
            "cycle": c,
            "t_start": float(t[run[0]]),
            "t_swing_end": float(t[ended[0]]),
            "t_next": float(t[nxt]),
            "theta_onset_deg": math.degrees(theta[run[0]]),
            "accuracy": tracking_accuracy(theta[run], ref[run], float(theta[run[0]])),
            "J_tracking": float(np.trapezoid(error_deg ** 2, t[closed])),
            "fatigue": float(1.0 - fitness[nxt]),
            "peak_pulse_width_us": float(np.max(pulse[own])),
            "peak_pressure_kPa": float(np.max(pressure[own]) / 1e3),
            "violations": count_violations(pulse[own], pressure[own]),
        })
        if cycles is not None and len(rows) >= cycles:
            break
    return pd.DataFrame(rows, columns=["cycle", "t_start", "t_swing_end", "t_next",
                                       "theta_onset_deg", "accuracy", "J_tracking", "fatigue",
                                       "peak_pulse_width_us", "peak_pressure_kPa",
                                       "violations"])
