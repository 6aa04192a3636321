"""Figures of dropfoot.io.plots: files written, cycle numbers, bounded windows, units."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dropfoot.io import plots

PERIOD = 1.1
T_SWING = 0.66
DT = 0.05
MICRO = "\u00b5s"  # "µs", micro sign


def synthetic_run(n_cycles: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A time series of ``n_cycles`` gait cycles (plus the closing sample) and its cycles table,
    shaped as timeseries.csv and cycles.csv of ``dropfoot simulate``."""
    per_cycle = int(round(PERIOD / DT))
    steps = n_cycles * per_cycle + 1
    time = np.arange(steps) * DT
    index = np.arange(steps) // per_cycle
    cycle_time = time - index * PERIOD
    phase = 2 * np.pi * cycle_time / PERIOD
    in_swing = cycle_time >= T_SWING
    ts = pd.DataFrame({
        "time": time,
        "ankle.theta": 0.15 * np.sin(phase) + 0.01,
        "gait.theta_ref": 0.15 * np.sin(phase),
        "gait.cycle_index": index.astype(float),
        "gait.cycle_time": cycle_time,
        "gait.in_swing": in_swing.astype(float),
        "controller.pulse_width": np.where(in_swing, 300.0, 0.0),
        "pam_valve.pressure": np.where(in_swing, 0.0, 6e5),
        "muscle.fitness": np.exp(-1e-3 * time),
    })
    numbers = np.arange(n_cycles)
    cycles = pd.DataFrame({
        "cycle": numbers,
        "t_start": numbers * PERIOD,
        "accuracy": 90.0 - 0.01 * numbers,
        "fatigue": 1.0 - np.exp(-1e-3 * (numbers + 1) * PERIOD),
        "J": 10.0 + 0.1 * numbers,
    })
    return ts, cycles


def line_x(ax, label: str) -> np.ndarray:
    (line,) = [line for line in ax.get_lines() if line.get_label() == label]
    return np.asarray(line.get_xdata(), dtype=float)


def legend_texts(ax) -> list[str]:
    return [text.get_text() for text in ax.get_legend().get_texts()]


def test_all_figures_write_non_empty_pngs(tmp_path):
    ts, cycles = synthetic_run(6)
    paths = plots.all_figures(ts, cycles, tmp_path, label="hybrid", cycle_period=PERIOD,
                              t_swing=T_SWING)
    assert [p.name for p in paths] == list(plots.FIGURE_FILES)
    for path in paths:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 1000


def test_per_cycle_figures_show_the_csv_cycle_numbers(tmp_path, monkeypatch):
    """Cycle 0 of cycles.csv is drawn at x = 0 (no +1 shift) on Fig. 8 and Fig. 9."""
    _, cycles = synthetic_run(6)
    for column in ("accuracy", "fatigue"):
        fig = plots.per_cycle_figure({"hybrid": cycles.set_index("cycle")[column]}, column)
        (ax,) = fig.axes
        np.testing.assert_array_equal(line_x(ax, "hybrid"), cycles["cycle"].to_numpy())
        assert ax.get_xlabel() == plots.CYCLE_LABEL and "0 = first" in ax.get_xlabel()
    # the writers use the same numbers
    drawn = []
    original = plots.save_figure

    def capture(fig, out_dir, name):
        drawn.append(fig)
        return original(fig, out_dir, name)

    monkeypatch.setattr(plots, "save_figure", capture)
    plots.fig8_accuracy(cycles, tmp_path, label="hybrid")
    plots.fig9_fatigue(cycles, tmp_path, label="hybrid")
    assert len(drawn) == 2
    for fig in drawn:
        np.testing.assert_array_equal(line_x(fig.axes[0], "hybrid"), cycles["cycle"])


def test_per_cycle_figure_several_series_pairs_and_hlines():
    _, cycles = synthetic_run(10)
    series = {"fes": cycles.set_index("cycle")["fatigue"],
              "hybrid": (cycles["cycle"].to_numpy(), 0.5 * cycles["fatigue"].to_numpy())}
    fig = plots.per_cycle_figure(series, "fatigue [1]", title="t",
                                 colours={"fes": "tab:orange"},
                                 hlines=[plots.HLine(0.004, "plateau", start=4),
                                         plots.HLine(0.01, "asymptote", style=":")])
    (ax,) = fig.axes
    np.testing.assert_array_equal(line_x(ax, "hybrid"), np.arange(10))
    np.testing.assert_array_equal(line_x(ax, "plateau"), [4, 9])
    assert {"fes", "hybrid", "plateau", "asymptote"} <= set(legend_texts(ax))
    assert ax.get_title() == "t"


def test_long_run_actuation_draws_only_the_last_cycles(tmp_path):
    ts, cycles = synthetic_run(1000)
    fig = plots.actuation_figure(ts, label="hybrid")
    top, bottom = fig.axes
    for ax, label in ((top, "PAM pressure (gauge)"), (bottom, "FES pulse width")):
        x = line_x(ax, label)
        assert x.min() == pytest.approx(cycles["t_start"].iloc[-3])  # start of cycle 997
        assert x.max() == pytest.approx(1000 * PERIOD)  # the sample closing cycle 999
    assert "cycles 997-999" in top.get_title() and "of 1000" in top.get_title()
    assert plots.actuation(ts, tmp_path).stat().st_size > 1000


def test_last_cycles_selects_rows_and_the_closing_sample():
    ts, _ = synthetic_run(1000)
    rows = plots.last_cycles(ts, 3)
    assert sorted(set(rows["gait.cycle_index"].astype(int))) == [997, 998, 999, 1000]
    assert (rows["gait.cycle_index"] == 1000).sum() == 1
    short, _ = synthetic_run(2)
    assert len(plots.last_cycles(short, 3)) == len(short)  # fewer cycles: all of them
    assert "(all)" in plots.actuation_figure(short).axes[0].get_title()


def test_long_run_tracking_draws_first_and_last_cycle_only(tmp_path):
    ts, cycles = synthetic_run(1000)
    fig = plots.tracking_figure(ts, cycles, label="hybrid", cycle_period=PERIOD,
                                t_swing=T_SWING)
    (ax,) = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    thetas = [label for label in labels if label.startswith(r"$\theta$")]
    assert len(thetas) == 2
    assert "cycle 0 " in thetas[0] and "cycle 999 " in thetas[1]
    for label in thetas:
        x = line_x(ax, label)
        assert x.min() >= 0.0 and x.max() == pytest.approx(PERIOD)  # time in the cycle
        assert x.size == int(round(PERIOD / DT)) + 1
    assert "0 and 999" in ax.get_title()
    assert plots.fig7_tracking(ts, cycles, tmp_path).stat().st_size > 1000


def test_units_are_microseconds_and_legends_sit_outside_the_axes():
    ts, cycles = synthetic_run(6)
    fig = plots.actuation_figure(ts)
    top, bottom = fig.axes
    assert MICRO in bottom.get_ylabel()
    assert any(MICRO in text for text in legend_texts(bottom))
    texts = [t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text"))]
    assert not any(" us" in t or "[us]" in t for t in texts)
    for f in (fig, plots.tracking_figure(ts, cycles),
              plots.per_cycle_figure({"a": cycles.set_index("cycle")["J"]}, "J")):
        f.canvas.draw()
        for ax in f.axes:
            renderer = f.canvas.get_renderer()
            legend = ax.get_legend().get_window_extent(renderer)
            assert legend.x0 >= ax.get_window_extent(renderer).x1  # right of the data


def test_legend_below_sits_under_the_axes_and_is_redrawn_with_new_artists():
    _, cycles = synthetic_run(6)
    fig = plots.per_cycle_figure({"a": cycles.set_index("cycle")["fatigue"]}, "fatigue [1]",
                                 legend_below=True)
    (ax,) = fig.axes
    ax.plot([5], [0.1], "X", label="final")
    plots.place_legend(ax, below=True)
    assert ax.get_legend() is None and len(fig.legends) == 1
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["a", "final"]
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legend = fig.legends[0].get_window_extent(renderer)
    assert legend.y1 <= ax.get_tightbbox(renderer).y0 + 1  # under the axes and their labels


def test_triggered_cycles_are_drawn_on_their_cycle_time_from_trigger_to_swing_end():
    """Triggered cycles (their metrics carry ``t_swing_end``) start at swing onset and rest at
    the period until the next trigger: each line runs over [t_swing, T], nothing wraps back."""
    from dropfoot.model.parameters import GAIT, make_params
    from dropfoot.sim.triggered_metrics import triggered_cycle_metrics

    rows = []
    t = 0.0
    for cycle in range(3):
        for ct in np.arange(T_SWING, PERIOD + 1e-9, DT):   # the swing, then 0.5 s at rest
            rows.append((t, cycle, min(ct, PERIOD)))
            t += DT
        for _ in range(10):
            rows.append((t, cycle, PERIOD))
            t += DT
    time, index, cycle_time = (np.array(c, dtype=float) for c in zip(*rows))
    ts = pd.DataFrame({"time": time, "gait.cycle_index": index, "gait.cycle_time": cycle_time,
                       "gait.theta_ref": -0.1 * np.ones_like(time), "ankle.theta": -0.2 + 0 * time,
                       "muscle.fitness": np.ones_like(time),
                       "pam_valve.pressure": np.zeros_like(time),
                       "controller.pulse_width": np.zeros_like(time)})
    cycles = triggered_cycle_metrics(ts, make_params(GAIT, {}))
    assert len(cycles) == 3
    fig = plots.tracking_figure(ts, cycles, cycle_period=PERIOD, t_swing=T_SWING)
    (ax,) = fig.axes
    for label in [line.get_label() for line in ax.get_lines()]:
        if label.startswith(r"$\theta$"):
            x = line_x(ax, label)
            assert x.min() == pytest.approx(T_SWING) and x.max() == pytest.approx(PERIOD)
            assert (np.diff(x) >= 0).all()   # no line back to the next cycle's start
