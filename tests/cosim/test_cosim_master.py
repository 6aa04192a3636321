"""The master's mechanics: FMI call pattern, multi-rate schedule, errors, resources, CSV."""
from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim import ALGORITHMS, CosimError, Master, read_csv, write_csv
from dropfoot.model.plant import CONTACT_COMMANDS
from dropfoot.system.plant import PLANT_COMMANDS, plant_system

INPUTS = {"muscle.pulse_width": lambda t: 250.0 if t >= 0.02 - 1e-9 else 0.0,
          "pam_valve.valve_inflate": 1.0, "pam_valve.valve_exhaust": 0.0,
          "ankle.torque_ext": 0.0}


class CallLog:
    """Collects the FMI calls fmpy makes, per instance: ``calls[instance] = [(function, text)]``."""

    def __init__(self):
        self.calls: dict[str, list[tuple[str, str]]] = defaultdict(list)

    def __call__(self, instance: str, message: str) -> None:
        self.calls[instance].append((message.split("(", 1)[0], message))

    def functions(self, instance: str) -> list[str]:
        return [f for f, _ in self.calls[instance]]


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_one_batched_set_and_get_per_fmu_and_step(fmu_dir, algorithm):
    """Each step of each FMU is one batched SetReal, DoStep, GetReal, plus one GetReal of the
    direct-feedthrough outputs right after the set; healthy FMUs are terminated and freed."""
    log = CallLog()
    with Master(plant_system(fmu_dir), 1e-3, algorithm=algorithm, inputs=INPUTS,
                fmi_call_logger=log) as master:
        master.run(0.01)
    for name in ("muscle", "pam_valve", "ankle"):
        functions = log.functions(name)
        assert functions[:4] == ["fmi2Instantiate", "fmi2SetupExperiment",
                                 "fmi2EnterInitializationMode", "fmi2ExitInitializationMode"]
        if name == "ankle":  # no direct feedthrough: set, step, get
            step = ["fmi2SetReal", "fmi2DoStep", "fmi2GetReal"]
            tail = []
        else:  # torques depend directly on theta: set, read them at once, step, get
            # (in this order nothing stepped earlier changes their inputs, so Gauss-Seidel does
            # not set them twice)
            step = ["fmi2SetReal", "fmi2GetReal", "fmi2DoStep", "fmi2GetReal"]
            tail = ["fmi2SetReal", "fmi2GetReal"]  # the feedthrough pass at t_end
        first = functions.index("fmi2DoStep") - step.index("fmi2DoStep")
        assert functions[first:] == step * 10 + tail + ["fmi2Terminate", "fmi2FreeInstance"], name
    set_ankle = [text for f, text in log.calls["ankle"] if f == "fmi2SetReal"][-1]
    assert "nvr=3" in set_ankle  # torque_fes, torque_pam and torque_ext in one call


def test_multi_rate_schedule_and_held_outputs(fmu_dir):
    """With multiples {muscle: 5}: the muscle steps every 5 ms by 5 ms, the others every 1 ms,
    and the recorded muscle torque is held between its communication points."""
    log = CallLog()
    with Master(plant_system(fmu_dir), 1e-3, multiples={"muscle": 5}, inputs=INPUTS,
                fmi_call_logger=log) as master:
        df = master.run(0.1)
    steps = [text for f, text in log.calls["muscle"] if f == "fmi2DoStep"]
    assert len(steps) == 20 and all("communicationStepSize=0.005" in s for s in steps)
    assert "currentCommunicationPoint=0.095" in steps[-1]
    assert log.functions("ankle").count("fmi2DoStep") == 100
    torque = df["muscle.torque"].to_numpy()
    assert torque.max() > 0.1, "stimulation must produce torque within 0.1 s"
    changes = np.flatnonzero(np.diff(torque)) + 1  # rows where the value changed
    assert changes.size > 5 and all(df["time"][i] * 1e3 % 5 < 1e-6 or
                                    df["time"][i] * 1e3 % 5 > 5 - 1e-6 for i in changes)


def test_units_and_default_record(fmu_dir):
    """Every output is recorded by default; units come from the model descriptions."""
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS) as master:
        units = master.units()
        df = master.run(0.005)
    assert list(df.columns) == list(units)
    assert units["time"] == "s" and units["ankle.theta"] == "rad"
    assert units["pam_valve.pressure"] == "Pa" and units["muscle.torque"] == "N.m"
    assert len(df) == 6 and df.attrs["units"] == units


def test_parameter_bindings_from_an_ssd_reach_the_fmus(fmu_dir, tmp_path):
    """A Master built from a .ssd path applies its bindings (ankle starts at theta_start)."""
    from cosim import write_ssd

    system = plant_system(fmu_dir, {"ankle": {"theta_start": 0.1},
                                    "muscle": {"fitness_start": 0.8}})
    path = write_ssd(system, tmp_path / "SystemStructure.ssd")
    with Master(path, 1e-3, inputs=INPUTS, record=["ankle.theta", "muscle.fitness"]) as master:
        df = master.run(0.002)
    assert df["ankle.theta"][0] == 0.1 and df["muscle.fitness"][0] == 0.8


def test_invalid_parameter_ends_the_run_with_the_fmus_log(fmu_dir):
    """pam_valve r0 = -1 is refused at initialisation: CosimError names the instance, the time,
    the FMI function and carries the FMU's log line about r0; the healthy instances are
    terminated and freed, the fatal one receives no further call (FMI 2.0)."""
    log = CallLog()
    master = Master(plant_system(fmu_dir, {"pam_valve": {"r0": -1.0}}), 1e-3, inputs=INPUTS,
                    fmi_call_logger=log)
    with master, pytest.raises(CosimError) as info:
        master.run(0.1)
    err = info.value
    text = str(err)
    assert err.instance == "pam_valve" and "'pam_valve'" in text
    assert err.function == "fmi2ExitInitializationMode" and err.time == 0.0
    assert "t = 0 s" in text and "fmi2ExitInitializationMode" in text
    assert any("'r0'" in line and "allowed" in line for line in err.log), err.log
    assert "parameter 'r0' = -1.0 is out of range" in text
    assert log.functions("muscle")[-2:] == ["fmi2Terminate", "fmi2FreeInstance"]
    assert log.functions("pam_valve")[-1] == "fmi2ExitInitializationMode"  # nothing after fatal
    assert "ankle" not in log.calls  # never loaded: the run stopped at the first failure


def test_failing_step_reports_the_time_and_the_run_can_be_repeated(fmu_dir):
    """A NaN input at t = 0.05 s makes the muscle's fmi2DoStep fail: the error names the time
    and the FMU's message; the master is reusable afterwards (fresh instances)."""
    inputs = dict(INPUTS, **{"muscle.pulse_width": lambda t: math.nan if t > 0.05 - 1e-9
                             else 100.0})
    log = CallLog()
    with Master(plant_system(fmu_dir), 1e-3, inputs=inputs, fmi_call_logger=log) as master:
        with pytest.raises(CosimError) as info:
            master.run(0.1)
        after_failure = {name: log.functions(name)[-2:] for name in log.calls}
        ok = master.run(0.04)
    # a discarded step still allows fmi2Terminate; every instance is freed
    assert after_failure == {name: ["fmi2Terminate", "fmi2FreeInstance"]
                             for name in ("muscle", "pam_valve", "ankle")}
    err = info.value
    assert (err.instance, err.function, err.status) == ("muscle", "fmi2DoStep", 2)  # discard
    assert "status 2, discard" in str(err)
    assert err.time == pytest.approx(0.05, abs=1e-12)
    assert any("not finite" in line for line in err.log), err.log
    assert len(ok) == 41 and np.isfinite(ok.to_numpy()).all()


def test_temporary_folder_and_sys_path_are_cleaned_on_close(fmu_dir):
    """One temporary folder per master, removed on leaving ``with``; the resources folders
    the pythonfmu FMUs add to sys.path go with it."""
    before = list(sys.path)
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS) as master:
        master.run(0.002)
        master.run(0.002)
        folder = Path(master._tmp.name)
        assert sorted(p.name for p in folder.iterdir()) == ["0_muscle", "1_pam_valve",
                                                            "2_ankle"]
    assert not folder.exists()
    assert sys.path == before


def test_csv_round_trip_keeps_values_and_units(fmu_dir, tmp_path):
    """write_csv writes plain headers (df["time"] works with pandas alone) and the units in a
    sidecar; read_csv gives the same table and units back."""
    with Master(plant_system(fmu_dir), 1e-3, inputs=INPUTS, record_interval=5e-3,
                record=["ankle.theta", "pam_valve.pressure", "muscle.pulse_width",
                        "ankle.state.theta_dot"]) as master:
        df = master.run(0.05)
    path = write_csv(df, tmp_path / "run.csv")
    header = path.read_text().splitlines()[0]
    assert header == "time,ankle.theta,pam_valve.pressure,muscle.pulse_width,ankle.state.theta_dot"
    assert json.loads((tmp_path / "run.units.json").read_text()) == {
        "time": "s", "ankle.theta": "rad", "pam_valve.pressure": "Pa", "muscle.pulse_width": "us",
        "ankle.state.theta_dot": "rad/s"}
    assert pd.read_csv(path)["time"].iloc[-1] == df["time"].iloc[-1]
    back = read_csv(path)
    pd.testing.assert_frame_equal(back, df, check_exact=True)
    assert back.attrs["units"] == df.attrs["units"] == master.units()
    assert df["muscle.pulse_width"].iloc[-1] == 250.0


def test_csv_of_the_older_format_is_still_read(tmp_path):
    """Files written before the sidecar, with 'name [unit]' headers, keep their units."""
    path = tmp_path / "old.csv"
    path.write_text("time [s],ankle.theta [rad],gait.cycle_index\n0.0,0.5,0\n")
    back = read_csv(path)
    assert list(back.columns) == ["time", "ankle.theta", "gait.cycle_index"]
    assert back.attrs["units"] == {"time": "s", "ankle.theta": "rad", "gait.cycle_index": None}
    # every command is driven; the ankle's contact inputs stay at 0 (the plant alone: no ground)
    assert set(PLANT_COMMANDS) - set(CONTACT_COMMANDS) == set(INPUTS)
