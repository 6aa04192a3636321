"""The numbers the paper publishes, as data (``data/paper_results.json``), for the calibration,
the results page and the tests: the §4.1 sizing, Table 3's optimum, the Table 4 and Table 5
grids of J, the Fig. 9 fatigue plateaus, the Fig. 8 accuracy trends, Table 6's tracking
accuracies and Table 7's probe responses. Nothing here is computed; each entry names where in
the paper it is printed."""
from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

__all__ = ["paper_results", "PaperGrid", "paper_grid", "spearman", "median_abs_log_ratio"]


@functools.cache
def paper_results() -> dict[str, Any]:
    """The whole file, as read (a cached dict: do not modify it)."""
    text = resources.files("dropfoot.studies.data").joinpath("paper_results.json").read_text()
    return json.loads(text)


@dataclass(frozen=True)
class PaperGrid:
    """One of the paper's J grids (Table 4 or 5): ``J[i][j]`` at ``rows = row_values[i]``,
    ``columns = column_values[j]``; NaN where the paper prints N/A."""

    table: str
    controller: str
    rows: str
    columns: str
    row_values: tuple[float, ...]
    column_values: tuple[float, ...]
    fixed: dict[str, float]
    J: np.ndarray

    def cells(self) -> list[tuple[float, float, float]]:
        """``(row value, column value, J)`` of every numeric cell, row by row."""
        return [(r, c, float(self.J[i, j])) for i, r in enumerate(self.row_values)
                for j, c in enumerate(self.column_values) if not math.isnan(self.J[i, j])]

    def diagonal_cell(self) -> tuple[float, float, float]:
        """The first numeric cell whose row and column values are equal (Table 5's t_pc =
        t_pr: no inflation, the unassisted J)."""
        return next(cell for cell in self.cells() if cell[0] == cell[1])


def paper_grid(table: int) -> PaperGrid:
    """Table 4 (FES-only J over kp x kd) or Table 5 (PAM-only J over t_pc x t_pr)."""
    if table not in (4, 5):
        raise ValueError(f"the paper's J grids are tables 4 and 5, not {table!r}")
    entry = paper_results()[f"table{table}"]
    J = np.array([[math.nan if v is None else v for v in row] for row in entry["J"]], float)
    return PaperGrid(f"table{table}", entry["controller"], entry["rows"], entry["columns"],
                     tuple(entry["row_values"]), tuple(entry["column_values"]),
                     dict(entry["fixed"]), J)


def spearman(ours: np.ndarray, paper: np.ndarray) -> float:
    """Spearman's rank correlation of two equal-length vectors, NaN pairs left out (NaN when
    fewer than 3 pairs remain or one side is constant)."""
    from scipy.stats import spearmanr

    ours, paper = np.asarray(ours, float).ravel(), np.asarray(paper, float).ravel()
    keep = ~(np.isnan(ours) | np.isnan(paper))
    if keep.sum() < 3 or np.ptp(ours[keep]) == 0 or np.ptp(paper[keep]) == 0:
        return math.nan
    return float(spearmanr(ours[keep], paper[keep]).statistic)


def median_abs_log_ratio(ours: np.ndarray, paper: np.ndarray) -> float:
    """Median of |log(ours / paper)| over the cells where both are positive numbers."""
    ours, paper = np.asarray(ours, float).ravel(), np.asarray(paper, float).ravel()
    keep = (ours > 0) & (paper > 0)
    if not keep.any():
        return math.nan
    return float(np.median(np.abs(np.log(ours[keep] / paper[keep]))))
