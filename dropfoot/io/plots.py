"""Figures of a closed-loop run, after the paper's Figs. 7-9 (matplotlib, Agg backend).

Each ``*_figure`` function draws one figure and returns the :class:`matplotlib.figure.Figure`
(so tests and callers can inspect or extend it); :func:`save_figure` writes it as PNG. The
writers :func:`fig7_tracking`, :func:`fig8_accuracy`, :func:`fig9_fatigue`, :func:`actuation`
and :func:`all_figures` draw from the tables of a run (the master's time series and the
per-cycle metrics of ``cycles.csv``) and return the paths written. The figures use Agg canvases,
so nothing touches pyplot's global state or needs a display.

Conventions
-----------
Cycle numbers are 0-based everywhere, as the ``cycle`` column of ``cycles.csv`` and
``gait.cycle_index`` of ``timeseries.csv``: the first gait cycle is cycle 0. A plotted point
or a title's "cycle 997" is thus the row with that number in the tables, with no ``+ 1`` to
remember (an off-by-one between plot and CSV is the error this avoids); cycle axes are labelled
:data:`CYCLE_LABEL` to say so.

The time-series figures draw a bounded window, so that they stay readable for runs of any
length (a 1000-cycle run drawn whole is a solid block of colour):

* :func:`actuation_figure` draws the last ``count`` (default 3) complete cycles against time,
  all of them when the run has fewer; the title names the cycles shown. The per-cycle peaks of
  the whole run are in ``cycles.csv`` (``peak_pressure_kPa``, ``peak_pulse_width_us``).
* :func:`tracking_figure` overlays the first and the last cycle against the time in the cycle
  (as the paper's Fig. 7), whatever the length of the run.

Legends are placed outside the data (:func:`place_legend`): to the right of the axes, or under
the figure for long labels, so they cannot cover a trace such as the pressure at its 600 kPa
limit. Units are written out, e.g.
``µs`` for microseconds.

Per-cycle line figures (a value per cycle for one or several series) share
:func:`per_cycle_figure`.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from dropfoot.model.parameters import PRESSURE_LIMITS_PA, PULSE_WIDTH_LIMITS_US

__all__ = ["fig7_tracking", "fig8_accuracy", "fig9_fatigue", "actuation", "all_figures",
           "tracking_figure", "actuation_figure", "per_cycle_figure", "HLine", "last_cycles",
           "place_legend", "sweep_heatmap", "new_figure", "save_figure", "FIGURE_FILES",
           "CYCLE_LABEL"]

FIGURE_FILES = ("fig7_tracking.png", "fig8_accuracy.png", "fig9_fatigue.png", "actuation.png")
"""File names written by :func:`all_figures`, in order."""
CYCLE_LABEL = "gait cycle (0 = first, as cycles.csv)"
"""Label of the cycle axis of the per-cycle figures (cycle numbers are 0-based)."""
_DPI = 120
_MARKER_LIMIT = 60  # more cycles than this: lines without markers


def new_figure(rows: int = 1, figsize: tuple[float, float] = (7.0, 4.2), sharex: bool = False):
    """A figure with ``rows`` stacked axes on an Agg canvas (no pyplot state, no display).

    Returns
    -------
    tuple
        The :class:`~matplotlib.figure.Figure` and a 1-D array of its axes.
    """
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


def place_legend(ax, below: bool = False) -> None:
    """Put the legend of ``ax`` outside the data: to the right of the axes, or below the figure.

    Parameters
    ----------
    ax
        Axes whose labelled artists make the legend.
    below
        Draw it under the figure in two columns (for long labels, which would squeeze the axes
        on the right); meant for figures with one axes, as it replaces the figure's legends.

    Notes
    -----
    Call it again after adding labelled artists to redraw the legend with them.
    """
    fig = ax.figure
    for old in [*fig.legends, *([ax.legend_] if ax.legend_ else [])]:
        old.remove()
    if below:
        handles, labels = ax.get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize="small")
    else:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
                  fontsize="small")


# ---------------------------------------------------------------------- time-series windows
def _cycle_numbers(timeseries: pd.DataFrame) -> np.ndarray:
    """``gait.cycle_index`` of every row as integers."""
    return np.rint(timeseries["gait.cycle_index"].to_numpy(dtype=float)).astype(int)


def _cycle_rows(ts: pd.DataFrame, cycle: int) -> pd.DataFrame:
    """Rows of one cycle plus the first row of the next (the cycle's end)."""
    index = _cycle_numbers(ts)
    rows = np.flatnonzero(index == cycle)
    after = np.flatnonzero(index > cycle)
    if after.size:
        rows = np.append(rows, after[0])
    return ts.iloc[rows]


def _triggered_rows(ts: pd.DataFrame, cycle: int, swing_end: float) -> pd.DataFrame:
    """Rows of one triggered cycle from its trigger to its swing's end (its next rows rest at
    the period until the next trigger)."""
    index = _cycle_numbers(ts)
    return ts[(index == cycle) & (ts["time"].to_numpy() <= swing_end)]


def _complete_cycles(timeseries: pd.DataFrame) -> np.ndarray:
    """The cycle numbers of the time series, without a trailing single row (the sample that
    closes the last cycle, at the start of the next)."""
    index = _cycle_numbers(timeseries)
    numbers = np.unique(index)
    if numbers.size > 1 and np.count_nonzero(index == numbers[-1]) == 1:
        numbers = numbers[:-1]
    return numbers


def last_cycles(timeseries: pd.DataFrame, count: int = 3) -> pd.DataFrame:
    """Rows of the last ``count`` complete cycles of ``timeseries`` plus the row closing them.

    Parameters
    ----------
    timeseries
        Master output with ``gait.cycle_index`` (0-based).
    count
        Number of cycles to keep (all when the series has fewer).

    Returns
    -------
    pandas.DataFrame
        The selected rows, in order.
    """
    numbers = _complete_cycles(timeseries)
    if numbers.size == 0:
        return timeseries.iloc[:0]
    first, last = numbers[max(numbers.size - count, 0)], numbers[-1]
    index = _cycle_numbers(timeseries)
    rows = np.flatnonzero((index >= first) & (index <= last))
    after = np.flatnonzero(index > last)
    if after.size:
        rows = np.append(rows, after[0])
    return timeseries.iloc[rows]


def _reference(ts: pd.DataFrame) -> str:
    return "gait.theta_ref" if "gait.theta_ref" in ts.columns else "controller.theta_ref"


def _suffix(label: str) -> str:
    return f" ({label})" if label else ""


# ----------------------------------------------------------------------------- Fig. 7
def tracking_figure(timeseries: pd.DataFrame, cycles: pd.DataFrame, *, label: str = "",
                    cycle_period: float | None = None, t_swing: float | None = None):
    """Ankle angle against the reference over the first and the last cycle (as Fig. 7).

    Parameters
    ----------
    timeseries
        Master output with ``time``, ``gait.cycle_index``, ``ankle.theta`` and a reference.
    cycles
        Per-cycle metrics (``cycle``, ``t_start``, ``accuracy``), as ``cycles.csv``; those of
        triggered cycles (:func:`~dropfoot.sim.triggered_metrics.triggered_cycle_metrics`, with
        ``t_swing_end``) are drawn from their trigger to their swing's end against
        ``gait.cycle_time``, since they start at swing onset, not at 0.
    label
        Controller name for the title.
    cycle_period, t_swing
        Gait timing [s]; ``t_swing`` shades the swing phase when given.

    Returns
    -------
    matplotlib.figure.Figure
        One axes; x is the time since the start of each cycle, so only the two cycles'
        rows are drawn however long the run.
    """
    fig, (ax,) = new_figure(figsize=(8.5, 4.2))
    reference = _reference(timeseries)
    numbers = [int(c) for c in cycles["cycle"]] if len(cycles) else []
    chosen = sorted({numbers[0], numbers[-1]}) if numbers else []
    triggered = "t_swing_end" in cycles.columns
    for k, cycle in enumerate(chosen):
        row = cycles.loc[cycles["cycle"] == cycle].iloc[0]
        if triggered:
            seg = _triggered_rows(timeseries, cycle, row["t_swing_end"])
            t = seg["gait.cycle_time"].to_numpy()
        else:
            seg = _cycle_rows(timeseries, cycle)
            t = seg["time"].to_numpy() - row["t_start"]
        if k == 0:
            ax.plot(t, np.degrees(seg[reference].to_numpy()), "k--", lw=1.5,
                    label=r"reference $\theta_{ref}$")
        ax.plot(t, np.degrees(seg["ankle.theta"].to_numpy()), lw=1.4,
                label=fr"$\theta$, cycle {cycle} (accuracy {row['accuracy']:.1f} %)")
    if t_swing is not None:
        ax.axvspan(t_swing, cycle_period if cycle_period else ax.get_xlim()[1],
                   color="0.9", zorder=0, label="swing phase")
    ax.set_xlabel("time in gait cycle [s]")
    ax.set_ylabel("ankle angle, dorsiflexion + [deg]")
    names = " and ".join(str(c) for c in chosen)
    which = f"cycles {names} (first and last)" if len(chosen) == 2 else f"cycle {names}"
    ax.set_title(f"Tracking{_suffix(label)}: {which}")
    ax.grid(True, alpha=0.3)
    place_legend(ax)
    return fig


def fig7_tracking(timeseries: pd.DataFrame, cycles: pd.DataFrame, out_dir: Path | str, *,
                  label: str = "", cycle_period: float | None = None,
                  t_swing: float | None = None) -> Path:
    """Write :func:`tracking_figure` as ``out_dir/fig7_tracking.png``; return the path."""
    fig = tracking_figure(timeseries, cycles, label=label, cycle_period=cycle_period,
                          t_swing=t_swing)
    return save_figure(fig, out_dir, FIGURE_FILES[0])


# ------------------------------------------------------------------------ per-cycle figures
@dataclass(frozen=True)
class HLine:
    """A horizontal reference line of :func:`per_cycle_figure`.

    Attributes
    ----------
    y
        Value on the y axis.
    label
        Legend entry ("" for none).
    start
        First cycle (0-based) the line spans, to the last cycle drawn; None spans the axes.
    colour
        Matplotlib colour; None takes the axes' next one.
    style
        Line style.
    """

    y: float
    label: str = ""
    start: float | None = None
    colour: str | None = None
    style: str = "--"


def _xy(data) -> tuple[np.ndarray, np.ndarray]:
    """Cycle numbers and values of a series given as a Series (index = cycle) or a pair."""
    if isinstance(data, pd.Series):
        return data.index.to_numpy(), data.to_numpy(dtype=float)
    cycles, values = data
    return np.asarray(cycles), np.asarray(values, dtype=float)


def per_cycle_figure(series: Mapping[str, pd.Series | tuple], ylabel: str, *,
                     title: str | None = None, hlines: Sequence[HLine] = (),
                     colours: Mapping[str, str] | None = None, xlabel: str = CYCLE_LABEL,
                     figsize: tuple[float, float] = (8.5, 4.2), legend_below: bool = False):
    """Line figure of one value per gait cycle for one or several series.

    Parameters
    ----------
    series
        Legend label -> data: a :class:`pandas.Series` indexed by the cycle number (e.g.
        ``cycles.set_index("cycle")["accuracy"]``) or a pair ``(cycle numbers, values)``.
        Cycle numbers are drawn as given (0-based as ``cycles.csv``).
    ylabel
        Label of the y axis, with the unit.
    title
        Axes title; none when None.
    hlines
        Horizontal reference lines (:class:`HLine`), e.g. limits or plateaus.
    colours
        Legend label -> colour; labels not in it take the default cycle.
    xlabel
        Label of the cycle axis.
    figsize
        Figure size [in].
    legend_below
        Legend under the figure instead of to the right of the axes (:func:`place_legend`).

    Returns
    -------
    matplotlib.figure.Figure
        One axes, with integer cycle ticks and the legend outside the data. Add artists to
        ``fig.axes[0]`` and call :func:`place_legend` again to extend it; write it with
        :func:`save_figure`.
    """
    from matplotlib.ticker import MaxNLocator

    fig, (ax,) = new_figure(figsize=figsize)
    colours = colours or {}
    last = None
    for name, data in series.items():
        x, y = _xy(data)
        marker = "o" if x.size <= _MARKER_LIMIT else None
        ax.plot(x, y, marker=marker, ms=3, lw=1.2, color=colours.get(name), label=name)
        if x.size:
            last = x.max() if last is None else max(last, x.max())
    for line in hlines:
        kwargs = dict(color=line.colour, ls=line.style, lw=1.1, label=line.label or None)
        if line.start is None or last is None:
            ax.axhline(line.y, **kwargs)
        else:
            ax.plot([line.start, last], [line.y, line.y], **kwargs)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    place_legend(ax, below=legend_below)
    return fig


def _cycle_series(cycles: pd.DataFrame, column: str) -> pd.Series:
    return cycles.set_index("cycle")[column]


def fig8_accuracy(cycles: pd.DataFrame, out_dir: Path | str, *, label: str = "") -> Path:
    """Tracking accuracy of eq. (23) per gait cycle (as Fig. 8); returns the PNG path."""
    fig = per_cycle_figure({label or "accuracy": _cycle_series(cycles, "accuracy")},
                           "tracking accuracy (eq. 23) [%]",
                           title=f"Tracking accuracy over gait cycles{_suffix(label)}")
    return save_figure(fig, out_dir, FIGURE_FILES[1])


def fig9_fatigue(cycles: pd.DataFrame, out_dir: Path | str, *, label: str = "") -> Path:
    """Fatigue ``1 - fitness`` at the end of each gait cycle (as Fig. 9); returns the path."""
    fig = per_cycle_figure({label or "fatigue": _cycle_series(cycles, "fatigue")},
                           "fatigue 1 - fitness (end of cycle) [1]",
                           title=f"Muscle fatigue over gait cycles{_suffix(label)}")
    return save_figure(fig, out_dir, FIGURE_FILES[2])


# ---------------------------------------------------------------------------- actuation
def actuation_figure(timeseries: pd.DataFrame, *, label: str = "", count: int = 3,
                     total: int | None = None):
    """PAM pressure [kPa] and stimulation pulse width [µs] against time, stacked axes.

    Parameters
    ----------
    timeseries
        Master output with ``time``, ``gait.cycle_index``, ``pam_valve.pressure`` [Pa gauge]
        and ``controller.pulse_width`` [µs].
    label
        Controller name for the title.
    count
        Number of cycles drawn: the last ``count`` complete ones (:func:`last_cycles`), all
        when the run has fewer. The title names them.
    total
        Complete cycles of the whole run, for the title (default: those in ``timeseries``,
        which may hold only some of them for a run streamed to disk).

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing the time axis [s].
    """
    numbers = _complete_cycles(timeseries)
    window = last_cycles(timeseries, count)
    shown = numbers[-count:]
    fig, (top, bottom) = new_figure(2, figsize=(9.0, 5.0), sharex=True)
    t = window["time"].to_numpy()
    top.plot(t, window["pam_valve.pressure"].to_numpy() / 1e3, color="tab:blue", lw=0.9,
             label="PAM pressure (gauge)")
    p_max = PRESSURE_LIMITS_PA[1] / 1e3
    top.axhline(p_max, color="tab:red", ls=":", lw=1.0, label=f"limit {p_max:g} kPa (eq. 18)")
    top.set_ylabel("pressure [kPa]")
    bottom.plot(t, window["controller.pulse_width"].to_numpy(), color="tab:orange", lw=0.9,
                label="FES pulse width")
    u_max = PULSE_WIDTH_LIMITS_US[1]
    bottom.axhline(u_max, color="tab:red", ls=":", lw=1.0, label=f"limit {u_max:g} µs (eq. 18)")
    bottom.set_ylabel("pulse width [µs]")
    bottom.set_xlabel("time [s]")
    if shown.size == 0:
        which = ""
    elif shown.size == numbers.size:
        which = f": cycles {shown[0]}-{shown[-1]} (all)"
    else:
        which = (f": cycles {shown[0]}-{shown[-1]} (last {shown.size} of "
                 f"{numbers.size if total is None else total})")
    top.set_title(f"Actuation{_suffix(label)}{which}")
    for ax in (top, bottom):
        ax.grid(True, alpha=0.3)
        place_legend(ax)
    return fig


def actuation(timeseries: pd.DataFrame, out_dir: Path | str, *, label: str = "",
              count: int = 3, total: int | None = None) -> Path:
    """Write :func:`actuation_figure` as ``out_dir/actuation.png``; return the path."""
    figure = actuation_figure(timeseries, label=label, count=count, total=total)
    return save_figure(figure, out_dir, FIGURE_FILES[3])


def all_figures(timeseries: pd.DataFrame, cycles: pd.DataFrame, out_dir: Path | str, *,
                label: str = "", cycle_period: float | None = None,
                t_swing: float | None = None) -> list[Path]:
    """Write the four figures of :data:`FIGURE_FILES` into ``out_dir``.

    Parameters
    ----------
    timeseries, cycles
        The run's time series and per-cycle metrics (``cycles.csv``).
    out_dir
        Existing folder to write into.
    label
        Controller name for the titles and legends.
    cycle_period, t_swing
        Gait timing [s] for the swing shading of Fig. 7.

    Returns
    -------
    list of Path
        The files written, in the order of :data:`FIGURE_FILES`.
    """
    return [fig7_tracking(timeseries, cycles, out_dir, label=label, cycle_period=cycle_period,
                          t_swing=t_swing),
            fig8_accuracy(cycles, out_dir, label=label),
            fig9_fatigue(cycles, out_dir, label=label),
            actuation(timeseries, out_dir, label=label, total=len(cycles))]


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
