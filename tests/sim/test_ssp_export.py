"""``dropfoot export-ssp`` / ``run-ssp``: a self-contained SSP archive that other masters run.

The agreement with libcosim (the Open Simulation Platform's C++ master) is in
``test_libcosim.py``; here: the archive's contents, the experiment annotations libcosim and
OMSimulator read, schema validity, and clear refusals of broken archives.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import fmpy
import pytest
from lxml import etree

from cosim import WiringError
from cosim.master import Master
from cosim.results import read_csv
from cosim.ssp import ANNOTATION_NS, NSMAP, Experiment, read_ssd, write_ssd
from cosim.ssp_archive import SSD_NAME, extract_ssp, open_ssp, write_ssp
from dropfoot.cli.app import main
from dropfoot.sim.ssp_export import export_orthosis_ssp
from dropfoot.system.scenario import Scenario

SCHEMA = Path(fmpy.__file__).parent / "ssp" / "schema" / "SystemStructureDescription.xsd"
NS = {**NSMAP, **ANNOTATION_NS}


@pytest.fixture(scope="module")
def archive(fmu_dir, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ssp") / "system.ssp"
    return export_orthosis_ssp(out, Scenario("hybrid", {"muscle": {"tau_fat": 25.0}}, cycles=1),
                               base_step=1e-3, fmu_dir=fmu_dir)


def _ssd_root(archive: Path):
    with zipfile.ZipFile(archive) as zf:
        return etree.fromstring(zf.read(SSD_NAME))


def test_archive_holds_the_ssd_and_every_fmu(archive):
    """SystemStructure.ssd at the root; each component's FMU under resources/, sources relative."""
    with zipfile.ZipFile(archive) as zf:
        names = set(zf.namelist())
    assert SSD_NAME in names
    root = _ssd_root(archive)
    sources = {c.get("name"): c.get("source")
               for c in root.findall("ssd:System/ssd:Elements/ssd:Component", NS)}
    assert set(sources) == {"gait", "muscle", "pam_valve", "ankle", "controller"}
    assert all(s.startswith("resources/") and s in names for s in sources.values())
    assert sources["controller"] == "resources/controller_hybrid.fmu"


def test_ssd_is_valid_and_carries_both_masters_step(archive):
    """Valid SSP 1.0; the OSP base step (libcosim) and OMSimulator's fixed step are the step
    given; stopTime is the cycles; the bound parameter is there with its unit."""
    root = _ssd_root(archive)
    schema = etree.XMLSchema(file=str(SCHEMA))
    assert schema.validate(root), schema.error_log
    osp = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation"
                    "[@type='com.opensimulationplatform']/osp:Algorithm/osp:FixedStepAlgorithm",
                    NS)
    oms = root.find("ssd:System/ssd:Annotations/ssc:Annotation[@type='org.openmodelica']/"
                    "oms:Annotations/oms:SimulationInformation/oms:FixedStepMaster", NS)
    assert float(osp.get("baseStepSize")) == 1e-3
    assert float(oms.get("stepSize")) == 1e-3 and oms.get("description") == "oms-ma"
    default = root.find("ssd:DefaultExperiment", NS)
    assert float(default.get("startTime")) == 0.0 and float(default.get("stopTime")) == 1.1
    tau = root.find(".//ssd:Component[@name='muscle']//ssv:Parameter[@name='tau_fat']/ssv:Real",
                    NS)
    assert float(tau.get("value")) == 25.0 and tau.get("unit") == "s"


def test_experiment_round_trips(fmu_dir, tmp_path):
    """write_ssd/read_ssd keep the experiment; the OMSimulator step alone is read too."""
    system = read_ssd(write_ssd(_one_ankle(fmu_dir, Experiment(0.0, 2.5, 2e-3)),
                                tmp_path / SSD_NAME))
    assert system.experiment == Experiment(0.0, 2.5, 2e-3)
    root = etree.parse(str(tmp_path / SSD_NAME)).getroot()
    default = root.find("ssd:DefaultExperiment", NS)
    default.remove(default.find("ssd:Annotations", NS))  # only OMSimulator's step left
    etree.ElementTree(root).write(str(tmp_path / SSD_NAME))
    assert read_ssd(tmp_path / SSD_NAME).experiment == Experiment(0.0, 2.5, 2e-3)


def _one_ankle(fmu_dir, experiment=None):
    from cosim.ssp import Component, System

    return System("one", {"ankle": Component("ankle", str(fmu_dir / "ankle.fmu"))}, [],
                  experiment=experiment)


def test_our_master_runs_the_archive_as_dropfoot_simulate_does(archive, fmu_dir, tmp_path):
    """The archive's system, at its own step and stop time, gives the ankle angle of the
    co-simulation that `dropfoot simulate` runs (controller at 40 Hz there, at the base step
    with its own zero-order hold here)."""
    from dropfoot.sim.cosimulation import SimulationSettings, run_simulation

    rc = main(["run-ssp", str(archive), "--out", str(tmp_path / "run")])
    assert rc == 0
    ours = read_csv(tmp_path / "run" / "timeseries.csv")
    assert ours.attrs["units"]["ankle.theta"] == "rad"
    run = run_simulation(SimulationSettings("hybrid", 1, base_step=1e-3, record_interval=1e-3,
                                            parameters={"muscle": {"tau_fat": 25.0}}), fmu_dir)
    ref = run.timeseries.set_index(run.timeseries["time"].round(9))["ankle.theta"]
    got = ours.set_index(ours["time"].round(9))["ankle.theta"]
    common = ref.index.intersection(got.index)
    assert len(common) == 1101
    assert (ref[common] - got[common]).abs().max() < 1e-9


def _broken_copy(archive: Path, tmp_path: Path, edit) -> Path:
    with zipfile.ZipFile(archive) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    root = etree.fromstring(members[SSD_NAME])
    edit(root)
    members[SSD_NAME] = etree.tostring(root, xml_declaration=True, encoding="UTF-8")
    out = tmp_path / "broken.ssp"
    with zipfile.ZipFile(out, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return out


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_broken_connection_is_refused_with_a_clear_message(archive, tmp_path, capsys):
    """A connection to a connector the FMU lacks: exit 2, naming the connection, nothing run."""
    def rename(root):
        conn = root.find(".//ssd:Connection[@endElement='muscle'][@endConnector='pulse_width']",
                         NS)
        conn.set("endConnector", "pulse_widht")

    broken = _broken_copy(archive, tmp_path, rename)
    rc = main(["run-ssp", str(broken), "--out", str(tmp_path / "out")])
    err = _error_line(capsys)
    assert rc == 2
    assert "pulse_widht" in err and "muscle" in err and str(broken) in err
    assert not (tmp_path / "out").exists()


def test_archive_without_ssd_or_not_a_zip_is_refused(tmp_path):
    empty = tmp_path / "empty.ssp"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("resources/readme.txt", "nothing")
    with pytest.raises(WiringError, match="no SystemStructure.ssd"):
        extract_ssp(empty, tmp_path / "x")
    text = tmp_path / "text.ssp"
    text.write_text("not a zip")
    with pytest.raises(WiringError, match="not a zip"):
        with open_ssp(text):
            pass


def test_member_outside_the_archive_is_refused(tmp_path):
    evil = tmp_path / "evil.ssp"
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr(SSD_NAME, "<x/>")
        zf.writestr("../escape.txt", "no")
    with pytest.raises(WiringError, match="outside"):
        extract_ssp(evil, tmp_path / "x")
    assert not (tmp_path / "escape.txt").exists()


def test_one_fmu_used_twice_is_packed_once(fmu_dir, tmp_path):
    """Two instances of the same FMU share one resources/ file."""
    from cosim.ssp import Component, System

    src = str(fmu_dir / "ankle.fmu")
    system = System("two", {"a": Component("a", src), "b": Component("b", src, {"damping": 1.0})},
                    [], experiment=Experiment(0.0, 0.01, 1e-3))
    path = write_ssp(system, tmp_path / "two.ssp")
    with zipfile.ZipFile(path) as zf:
        assert [n for n in zf.namelist() if n.endswith(".fmu")] == ["resources/ankle.fmu"]
    with open_ssp(path) as back, Master(back, 1e-3, inputs={
            f"{c}.{i}": 0.0 for c in ("a", "b") for i in ("torque_fes", "torque_pam",
                                                          "torque_ext")}) as master:
        frame = master.run(0.01)
    assert frame["a.theta"].iloc[-1] != frame["b.theta"].iloc[-1]  # damping differs


@pytest.mark.parametrize("argv, needle", [
    (["--out", "x.zip"], ".ssp"),
    (["--out", "{tmp}/a.ssp", "--set", "muscle.tau_fat=-1"], "tau_fat"),
    (["--out", "{tmp}/a.ssp", "--base-step", "0.007"], "multiple"),
    (["--out", "{tmp}/a.ssp", "--controller", "/no/such.fmu"], "/no/such.fmu"),
    (["--out", "{tmp}/a.ssp", "--set", "gait.cycle_period=1.10005"], "cycle_period"),
    (["--out", "{tmp}/a.ssp", "--set", "controller.t_pc=0.8", "--set", "controller.t_pr=0.3"],
     "t_pr"),
])
def test_export_refuses_bad_input_in_one_line(argv, needle, fmu_dir, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc = main(["export-ssp", "--fmu-dir", str(fmu_dir), *argv])
    err = _error_line(capsys)
    assert rc == 2 and needle in err
    assert len([line for line in err.splitlines() if line.strip()]) == 1, err
    assert not (tmp_path / "a.ssp").exists()


def test_export_onto_a_folder_fails_cleanly(fmu_dir, tmp_path, capsys):
    """--out naming an existing folder: one line, exit 2, no staged file left behind."""
    (tmp_path / "d.ssp").mkdir()
    rc = main(["export-ssp", "--fmu-dir", str(fmu_dir), "--out", str(tmp_path / "d.ssp")])
    assert rc == 2 and "d.ssp" in _error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.ssp"]


def test_run_ssp_takes_an_extracted_folder(archive, tmp_path):
    """The folder of an extracted archive runs as the archive does."""
    extract_ssp(archive, tmp_path / "x")
    assert main(["run-ssp", str(tmp_path / "x"), "--out", str(tmp_path / "a")]) == 0
    assert main(["run-ssp", str(archive), "--out", str(tmp_path / "b")]) == 0
    a, b = (read_csv(tmp_path / n / "timeseries.csv") for n in "ab")
    assert a.equals(b)


def test_run_ssp_refuses_a_start_time_it_cannot_honour(archive, tmp_path, capsys):
    """startTime 1 s: refused in one line rather than silently run from 0."""
    def late(root):
        root.find("ssd:DefaultExperiment", NS).set("startTime", "1.0")

    rc = main(["run-ssp", str(_broken_copy(archive, tmp_path, late)), "--out",
               str(tmp_path / "out")])
    err = _error_line(capsys)
    assert rc == 2 and "startTime" in err
