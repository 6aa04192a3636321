"""The device commands refuse bad input with one line and exit code 2, writing nothing."""
from __future__ import annotations

from dropfoot.cli.app import main

LIMITS = "dropfoot/runtime/data/limits-example.toml"


def test_report_of_a_file_that_is_not_a_log(tmp_path, capsys):
    (tmp_path / "run.sqlite").write_text("not a database")
    assert main(["report", str(tmp_path)]) == 2
    assert "not a readable run log" in capsys.readouterr().err
    assert not (tmp_path / "report").exists()


def test_report_of_a_folder_without_a_log(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no run log" in capsys.readouterr().err


def test_runtime_needs_existing_ports(tmp_path, capsys, fmu_dir):
    code = main(["runtime", "--controller", str(fmu_dir / "controller_hybrid.fmu"),
                 "--stimulator", str(tmp_path / "nope"), "--board", str(tmp_path / "nope"),
                 "--log", str(tmp_path / "log"), "--limits", LIMITS])
    assert code == 2 and "--stimulator" in capsys.readouterr().err
    assert not (tmp_path / "log").exists()


def test_runtime_needs_a_limits_file(tmp_path, capsys, fmu_dir):
    code = main(["runtime", "--controller", str(fmu_dir / "controller_hybrid.fmu"),
                 "--stimulator", "/dev/null", "--board", "/dev/null",
                 "--log", str(tmp_path / "log")])
    assert code == 2 and "--limits FILE is required" in capsys.readouterr().err


def test_runtime_refuses_a_controller_that_is_not_an_fmu(tmp_path, capsys):
    code = main(["runtime", "--controller", str(tmp_path / "c.txt"), "--stimulator",
                 "/dev/null", "--board", "/dev/null", "--log", str(tmp_path / "log"),
                 "--limits", LIMITS])
    assert code == 2 and "neither one of" in capsys.readouterr().err


def test_device_sim_refuses_an_unknown_fault(tmp_path, capsys):
    code = main(["device-sim", "--stimulator-fault", "explode=1", "--fmu-dir",
                 str(tmp_path / "fmus")])
    assert code == 2 and "no_ack_after" in capsys.readouterr().err


def test_hil_refuses_a_clock_the_board_cannot_keep(tmp_path, capsys):
    assert main(["hil", "--controller", "hybrid", "--clock-scale", "0.2",
                 "--log", str(tmp_path / "log")]) == 2
    assert "0.5 <= clock_scale <= 1" in capsys.readouterr().err


def test_hil_refuses_a_record_interval_off_the_patients_grid_before_it_starts(tmp_path,
                                                                              capsys):
    """Checked as device-sim would, but before anything starts: no log folder is left."""
    assert main(["hil", "--controller", "hybrid", "--record-interval", "0.0015",
                 "--log", str(tmp_path / "log"), "--fmu-dir", str(tmp_path / "fmus")]) == 2
    assert "not a multiple of base_step = 0.001 s" in capsys.readouterr().err
    assert not (tmp_path / "log").exists() and not (tmp_path / "fmus").exists()


def test_runtime_sets_only_the_controllers_start_values(tmp_path, capsys, fmu_dir):
    code = main(["runtime", "--controller", str(fmu_dir / "controller_hybrid.fmu"),
                 "--stimulator", "/dev/null", "--board", "/dev/null",
                 "--log", str(tmp_path / "log"), "--limits", LIMITS, "--set", "gait.pause=1"])
    assert code == 2 and "not gait's" in capsys.readouterr().err
    assert not (tmp_path / "log").exists()
