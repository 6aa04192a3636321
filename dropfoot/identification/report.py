"""The identification report: the accuracy tables (the analogues of the paper's Tables 1-2),
the parameters with their confidence intervals, and a residual plot per test."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from dropfoot.identification.data import FORMATS
from dropfoot.identification.procedure import Identification

__all__ = ["accuracy_table", "parameter_table", "plot_residuals", "write_report",
           "ACCURACY_CSV", "PARAMETERS_CSV"]

ACCURACY_CSV = "accuracy.csv"
PARAMETERS_CSV = "parameters.csv"


def accuracy_table(ident: Identification) -> pd.DataFrame:
    """One row per test: eq. (22) fitting and prediction accuracy [%] on the split, the
    accuracy of the final fit to all rows, samples and residual RMS."""
    rows = []
    for name, r in ident.results.items():
        fmt = FORMATS[name]
        rows.append({"test": fmt.test, "name": name, "scored_on": fmt.score,
                     "fitting_accuracy": r.fit_accuracy,
                     "prediction_accuracy": r.prediction_accuracy,
                     "accuracy_all": r.accuracy_all, "split": r.split,
                     "samples": int(r.measured.size), "residual_rms": r.fit.rms,
                     "unit": r.unit, "file": r.source})
    return pd.DataFrame(rows)


def _status(value: float, half: float) -> str:
    if not math.isfinite(half):
        return "not identifiable"
    if half > 0.5 * abs(value):
        return "poorly identified"
    return "identified"


def parameter_table(ident: Identification) -> pd.DataFrame:
    """One row per fitted value (nuisances included): value, 95 % CI (``ci`` says how it was
    found: the Jacobian's, or a bootstrap's, percentile and possibly asymmetric) and whether
    the data determine it (``identified``, ``poorly identified``: CI wider than +-50 %, or
    ``not identifiable``: a near-null direction of the Jacobian)."""
    rows = []
    for name, r in ident.results.items():
        for key in r.fit.names:
            v, h = r.fit.values[key], r.fit.half_width[key]
            low, high = r.fit.interval(key)
            rows.append({"parameter": key, "test": name, "value": v, "ci_low": low,
                         "ci_high": high, "half_width": h, "status": _status(v, h),
                         "ci": r.fit.ci, "written": "." in key})
    return pd.DataFrame(rows)


def plot_residuals(result, path: Path) -> Path:
    """Measured and modelled score signal and their residual for one test (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 5), sharex=True,
                                      gridspec_kw={"height_ratios": [2, 1]})
    x = np.arange(result.measured.size)
    top.plot(x, result.measured, ".", ms=1.5, color="0.5", label="measured")
    top.plot(x, result.model, "-", lw=1.0, color="C0", label="model")
    bottom.plot(x, result.measured - result.model, ".", ms=1.5, color="C3")
    for edge in np.flatnonzero(np.diff(result.trial)) + 0.5:
        for ax in (top, bottom):
            ax.axvline(edge, color="k", lw=0.5, ls=":")
    score = FORMATS[result.name].score
    top.set_ylabel(f"{score} [{result.unit}]")
    bottom.set_ylabel("residual")
    bottom.set_xlabel("sample (trials separated by dotted lines)")
    top.set_title(f"{result.name}: fit {result.fit_accuracy:.1f} %, prediction "
                  f"{result.prediction_accuracy:.1f} % (eq. 22; {result.split})", fontsize=9)
    top.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(ident: Identification, folder: Path) -> list[Path]:
    """``accuracy.csv``, ``parameters.csv`` and ``residuals_<test>.png`` into ``folder``."""
    written = [folder / ACCURACY_CSV, folder / PARAMETERS_CSV]
    accuracy_table(ident).to_csv(written[0], index=False)
    parameter_table(ident).to_csv(written[1], index=False)
    for name, result in ident.results.items():
        written.append(plot_residuals(result, folder / f"residuals_{name}.png"))
    return written
