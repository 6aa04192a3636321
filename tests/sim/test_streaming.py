"""A long run streams: its rows go to disk as they are recorded and its cycles are scored as they
complete, with the same numbers as the whole table in memory."""
from __future__ import annotations

import pandas as pd
import pytest

from dropfoot import Scenario, simulate
from dropfoot.sim.metrics import CycleScorer, cycle_metrics


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory):
    """Three hybrid cycles, in memory and streamed."""
    scenario = Scenario("hybrid", cycles=3)
    folder = tmp_path_factory.mktemp("streamed")
    return simulate(scenario, fmu_dir=fmu_dir), simulate(scenario, fmu_dir=fmu_dir,
                                                         stream_to=folder), folder


def test_a_streamed_run_gives_the_same_files_and_numbers(runs, tmp_path):
    memory, streamed, folder = runs
    assert streamed._run.frame is None  # nothing of the time series kept in memory
    pd.testing.assert_frame_equal(streamed.timeseries, memory.timeseries, check_exact=True)
    pd.testing.assert_frame_equal(streamed.cycles, memory.cycles, check_exact=True)
    assert streamed.J == memory.J
    written = {p.name for p in streamed.write_into(folder)}
    assert {"timeseries.csv", "timeseries.units.json", "cycles.csv", "summary.json",
            "actuation.png", "fig7_tracking.png"} <= written
    memory.write(tmp_path / "memory")
    assert (folder / "timeseries.csv").read_bytes() == (
        tmp_path / "memory" / "timeseries.csv").read_bytes()


@pytest.mark.parametrize("chunk", [1, 7, 220, 10_000])
def test_the_scorer_equals_the_whole_table_whatever_the_chunks(runs, chunk):
    memory, _, _ = runs
    table = memory.timeseries
    scorer = CycleScorer(memory.scenario.gait)
    for start in range(0, len(table), chunk):
        scorer.feed(table.iloc[start:start + chunk])
    expected = cycle_metrics(table, memory.scenario.gait)
    pd.testing.assert_frame_equal(scorer.finish(), expected, check_exact=True)
    preview = scorer.preview
    cycles = sorted(preview["gait.cycle_index"].unique())
    assert cycles == [0, 1, 2, 3]  # the first and last cycles, and the row closing cycle 2
    assert preview["time"].is_monotonic_increasing and preview["time"].is_unique
