"""The paper's numbers as data: the grids read as printed, the rank statistics against scipy."""
import math

import numpy as np
import pytest

from dropfoot.studies.paper import median_abs_log_ratio, paper_grid, paper_results, spearman
from dropfoot.studies.tuning import PER_SAMPLE_GAINS, TABLE4, TABLE5


@pytest.mark.parametrize("table, spec, cells", [(4, TABLE4, 12), (5, TABLE5, 13)])
def test_grids_match_the_sweep_definitions(table, spec, cells):
    grid = paper_grid(table)
    assert len(grid.cells()) == cells  # Table 4: 12 cells; Table 5: 13 (three N/A)
    assert grid.rows == spec["x"][0] and grid.row_values == tuple(spec["x"][1])
    # the sweep names the gains as the default PID form reads them (kd_sample for kd)
    assert spec["y"][0] in (grid.columns, PER_SAMPLE_GAINS.get(grid.columns))
    assert grid.column_values == tuple(spec["y"][1])
    assert grid.controller == spec["controller"]
    assert {PER_SAMPLE_GAINS.get(k, k): v for k, v in grid.fixed.items()} == {
        PER_SAMPLE_GAINS.get(k, k): v for k, v in spec["fixed"].items()}


def test_table5_na_pattern_is_t_pc_after_t_pr_and_diagonal_is_no_inflation():
    grid = paper_grid(5)
    for i, t_pc in enumerate(grid.row_values):
        for j, t_pr in enumerate(grid.column_values):
            assert math.isnan(grid.J[i, j]) == (t_pc > t_pr)
            if t_pc == t_pr:
                assert grid.J[i, j] == 1815.0


def test_table3_optimum_is_below_every_table4_cell():
    assert paper_results()["table3"]["J_hybrid"] < np.nanmin(paper_grid(4).J)


def test_spearman_is_one_for_a_monotone_map_and_skips_nan():
    paper = paper_grid(5).J
    assert spearman(np.log(paper), paper) == pytest.approx(1.0)
    assert spearman(-paper, paper) == pytest.approx(-1.0)
    assert math.isnan(spearman(np.ones(4), np.arange(4.0)))


def test_median_abs_log_ratio_of_a_scaled_grid():
    paper = paper_grid(4).J
    assert median_abs_log_ratio(paper * math.e, paper) == pytest.approx(1.0)
    assert median_abs_log_ratio(paper, paper) == 0.0


def test_table6_means_are_the_participants_means():
    table6 = paper_results()["table6"]
    for k, name in enumerate(table6["columns"]):
        values = [row[k] for row in table6["participants"]]
        assert np.mean(values) == pytest.approx(table6["mean"][name], abs=0.05)
