"""Streamed recording: Master.run(..., sink=) and CsvWriter give the in-memory table exactly."""
from __future__ import annotations

import json

import pandas as pd
import pytest

from cosim import Master, read_csv, write_csv
from cosim.results import CsvWriter, units_path
from dropfoot.system.plant import plant_system

INPUTS = {"muscle.pulse_width": lambda t: 250.0 if t >= 0.02 - 1e-9 else 0.0,
          "pam_valve.valve_inflate": 1.0, "pam_valve.valve_exhaust": 0.0,
          "ankle.torque_ext": 0.0}


@pytest.fixture(scope="module")
def runs(fmu_dir, tmp_path_factory):
    """The same 0.2 s run kept in memory, streamed to a list of chunks, and to a CsvWriter."""
    folder = tmp_path_factory.mktemp("stream")
    chunks: list[pd.DataFrame] = []
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS, record_interval=2e-3) as master:
        memory = master.run(0.2)
        assert master.run(0.2, sink=chunks.append, chunk_rows=7) is None
        with CsvWriter(folder / "streamed.csv", master.units()) as writer:
            assert master.run(0.2, sink=writer.append, chunk_rows=7) is None
    return memory, chunks, folder


def test_chunks_are_bounded_and_concatenate_to_the_in_memory_table(runs):
    memory, chunks, _ = runs
    assert len(memory) == 101
    assert [len(c) for c in chunks] == [7] * 14 + [3]
    for chunk in chunks:
        assert list(chunk.columns) == list(memory.columns)
        assert chunk.attrs["units"] == memory.attrs["units"]
    pd.testing.assert_frame_equal(pd.concat(chunks), memory, check_exact=True)


def test_streamed_csv_is_the_file_write_csv_makes(runs):
    """Same bytes as write_csv of the in-memory table, same sidecar, read back bit for bit."""
    memory, _, folder = runs
    streamed = folder / "streamed.csv"
    written = write_csv(memory, folder / "memory.csv")
    assert streamed.read_bytes() == written.read_bytes()
    assert (json.loads(units_path(streamed).read_text())
            == json.loads(units_path(written).read_text()) == memory.attrs["units"])
    back = read_csv(streamed)
    pd.testing.assert_frame_equal(back, memory, check_exact=True)
    assert back.attrs["units"] == memory.attrs["units"]


def test_csv_writer_round_trips_awkward_floats_and_checks_columns(tmp_path):
    """Floats of every magnitude come back exactly; a chunk with other columns is refused; a
    writer closed with nothing appended leaves the header of its units."""
    values = [0.1 + 0.2, 1e-310, 1.7976931348623157e308, -2.5e-7, 1 / 3, 123456789.123456789]
    df = pd.DataFrame({"time": [0.001 * k for k in range(6)], "x.y": values})
    path = tmp_path / "floats.csv"
    with CsvWriter(path, {"time": "s", "x.y": "m"}) as writer:
        writer.append(df.iloc[:4])
        writer.append(df.iloc[4:])
        with pytest.raises(ValueError, match="differ"):
            writer.append(df[["x.y", "time"]])
    back = read_csv(path)
    assert back["x.y"].tolist() == values and back["time"].tolist() == df["time"].tolist()
    assert back.attrs["units"] == {"time": "s", "x.y": "m"}
    empty = tmp_path / "empty.csv"
    CsvWriter(empty, {"time": "s", "x.y": "m"}).close()
    assert empty.read_text() == "time,x.y\n" and len(read_csv(empty)) == 0


def test_chunk_rows_must_be_positive(fmu_dir):
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS) as master:
        with pytest.raises(ValueError, match="chunk_rows"):
            master.run(0.01, sink=lambda chunk: None, chunk_rows=0)
