"""Figures of a closed-loop run, after the paper's Figs. 7-9 (matplotlib, Agg backend).

Each function draws one figure from the tables of :mod:`dropfoot.sim.cosimulation` (the time series of
the master and the per-cycle metrics), writes it as PNG into a folder and returns the path.
The figures are drawn on :class:`matplotlib.figure.Figure` objects with an Agg canvas, so
nothing touches pyplot's global state or needs a display.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["fig7_tracking", "fig8_accuracy", "fig9_fatigue", "actuation", "all_figures", "sweep_heatmap", "new_figure", "save_figure",
           "FIGURE_FILES"]

FIGURE_FILES = ("fig7_tracking.png", "fig8_accuracy.png", "fig9_fatigue.png", "actuation.png")
"""File names written by :func:`all_figures`, in order."""
_DPI = 120


def new_figure(rows: int = 1, figsize: tuple[float, float] = (7.0, 4.2), sharex: bool = False):
    """A figure with ``rows`` stacked axes on an Agg canvas (no pyplot state, no display)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, axes


def save_figure(fig, out_dir: Path | str, name: str) -> Path:
    """Write ``fig`` as ``out_dir/name`` (PNG at the project's resolution) and return the path."""
    path = Path(out_dir) / name
    fig.savefig(path, dpi=_DPI)
    return path


def _cycle_rows(ts: pd.DataFrame, cycle: int) -> pd.DataFrame:
    """Rows of one cycle plus the first row of the next (the cycle's end)."""
    index = ts["gait.cycle_index"].to_numpy()
    rows = np.flatnonzero(index == cycle)
    after = np.flatnonzero(index > cycle)
    if after.size:
        rows = np.append(rows, after[0])
    return ts.iloc[rows]


def _reference(ts: pd.DataFrame) -> str:
    return "gait.theta_ref" if "gait.theta_ref" in ts.columns else "controller.theta_ref"


def fig7_tracking(timeseries: pd.DataFrame, cycles: pd.DataFrame, out_dir: Path | str, *,
                  label: str = "", cycle_period: float | None = None,
                  t_swing: float | None = None) -> Path:
    """Ankle angle against the reference over the first and the last cycle (as Fig. 7).

    Parameters
    ----------
    timeseries
        Master output with ``time``, ``gait.cycle_index``, ``ankle.theta`` and a reference.
    cycles
        Per-cycle metrics (``cycle``, ``t_start``, ``accuracy``).
    out_dir
        Folder to write ``fig7_tracking.png`` into.
    label
        Controller name for the title.
    cycle_period, t_swing
        Gait timing [s]; ``t_swing`` shades the swing phase when given.

    Returns
    -------
    Path
    """
    fig, (ax,) = new_figure()
    reference = _reference(timeseries)
    numbers = list(cycles["cycle"]) if len(cycles) else []
    chosen = sorted({numbers[0], numbers[-1]}) if numbers else []
    for k, cycle in enumerate(chosen):
        seg = _cycle_rows(timeseries, cycle)
        start = cycles.loc[cycles["cycle"] == cycle, "t_start"].iloc[0]
        t = seg["time"].to_numpy() - start
        if k == 0:
            ax.plot(t, np.degrees(seg[reference].to_numpy()), "k--", lw=1.5,
                    label=r"reference $\theta_{ref}$")
        acc = cycles.loc[cycles["cycle"] == cycle, "accuracy"].iloc[0]
        ax.plot(t, np.degrees(seg["ankle.theta"].to_numpy()), lw=1.4,
                label=fr"$\theta$, cycle {cycle + 1} (accuracy {acc:.1f} %)")
    if t_swing is not None:
        ax.axvspan(t_swing, cycle_period if cycle_period else ax.get_xlim()[1],
                   color="0.9", zorder=0, label="swing phase")
    ax.set_xlabel("time in gait cycle [s]")
    ax.set_ylabel("ankle angle, dorsiflexion + [deg]")
    ax.set_title(f"Tracking, first and last cycle{f' ({label})' if label else ''}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return save_figure(fig, out_dir, FIGURE_FILES[0])


def _per_cycle(cycles: pd.DataFrame, column: str, out_dir: Path | str, name: str, ylabel: str,
               title: str, label: str) -> Path:
    fig, (ax,) = new_figure()
    from matplotlib.ticker import MaxNLocator

    ax.plot(cycles["cycle"] + 1, cycles[column], "o-", ms=3, lw=1.2, label=label or column)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("gait cycle")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return save_figure(fig, out_dir, name)


def fig8_accuracy(cycles: pd.DataFrame, out_dir: Path | str, *, label: str = "") -> Path:
    """Tracking accuracy of eq. (23) per gait cycle (as Fig. 8); returns the PNG path."""
    return _per_cycle(cycles, "accuracy", out_dir, FIGURE_FILES[1], "tracking accuracy [%]",
                      "Tracking accuracy over gait cycles (eq. 23)", label)


def fig9_fatigue(cycles: pd.DataFrame, out_dir: Path | str, *, label: str = "") -> Path:
    """Fatigue ``1 - fitness`` at the end of each gait cycle (as Fig. 9); returns the path."""
    return _per_cycle(cycles, "fatigue", out_dir, FIGURE_FILES[2], "fatigue 1 - fitness [1]",
                      "Muscle fatigue over gait cycles", label)


def actuation(timeseries: pd.DataFrame, out_dir: Path | str, *, label: str = "") -> Path:
    """PAM pressure [kPa] and stimulation pulse width [us] against time, stacked axes."""
    fig, (top, bottom) = new_figure(2, figsize=(8.0, 5.0), sharex=True)
    t = timeseries["time"].to_numpy()
    top.plot(t, timeseries["pam_valve.pressure"].to_numpy() / 1e3, color="tab:blue", lw=0.9,
             label="PAM pressure (gauge)")
    top.axhline(600.0, color="tab:red", ls=":", lw=1.0, label="limit 600 kPa (eq. 18)")
    top.set_ylabel("pressure [kPa]")
    bottom.plot(t, timeseries["controller.pulse_width"].to_numpy(), color="tab:orange", lw=0.9,
                label="FES pulse width")
    bottom.axhline(300.0, color="tab:red", ls=":", lw=1.0, label="limit 300 us (eq. 18)")
    bottom.set_ylabel("pulse width [us]")
    bottom.set_xlabel("time [s]")
    top.set_title(f"Actuation{f' ({label})' if label else ''}")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    return save_figure(fig, out_dir, FIGURE_FILES[3])


def all_figures(timeseries: pd.DataFrame, cycles: pd.DataFrame, out_dir: Path | str, *,
                label: str = "", cycle_period: float | None = None,
                t_swing: float | None = None) -> list[Path]:
    """Write the four figures of :data:`FIGURE_FILES` into ``out_dir``; return their paths."""
    return [fig7_tracking(timeseries, cycles, out_dir, label=label, cycle_period=cycle_period,
                          t_swing=t_swing),
            fig8_accuracy(cycles, out_dir, label=label),
            fig9_fatigue(cycles, out_dir, label=label),
            actuation(timeseries, out_dir, label=label)]


def sweep_heatmap(grid: pd.DataFrame, x: str, y: str, out_dir: Path | str, name: str, *,
                  title: str, value: str = "J") -> Path:
    """Heat map of ``value`` over the ``x`` x ``y`` grid of a sweep (as the paper's Tables 4-5);
    N/A cells (NaN) are left blank and every cell is annotated."""
    xs = sorted(grid[x].unique())
    ys = sorted(grid[y].unique())
    table = grid.pivot(index=x, columns=y, values=value).reindex(index=xs, columns=ys)
    fig, (ax,) = new_figure()
    image = ax.imshow(np.ma.masked_invalid(table.to_numpy(dtype=float)), cmap="viridis_r",
                      aspect="auto", origin="upper")
    ax.set_xticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set_yticks(range(len(xs)), [f"{v:g}" for v in xs])
    ax.set_xlabel(y)
    ax.set_ylabel(x)
    for i, row in enumerate(table.to_numpy(dtype=float)):
        for j, cell in enumerate(row):
            dark = not np.isnan(cell) and image.norm(cell) > 0.5  # viridis_r: high is dark
            ax.text(j, i, "N/A" if np.isnan(cell) else f"{cell:.1f}", ha="center", va="center",
                    color="w" if dark else "k", fontsize=9)
    fig.colorbar(image, ax=ax, label=f"{value} (eq. 20, mean per cycle)")
    ax.set_title(title)
    return save_figure(fig, out_dir, name)
