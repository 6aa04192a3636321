"""The exported SSP archive runs in libcosim (OSP's C++ master) and agrees with our master.

Two comparisons over two hybrid gait cycles at the same 1 ms step:

* with our master in libcosim's algorithm (Jacobi, outputs read after each step only:
  ``Master(feedthrough=False)``) the results are the same to round-off: the FMUs, the wiring,
  the parameter bindings and the experiment in the archive are read the same way by both;
* against ``dropfoot simulate``'s co-simulation (direct feedthrough resolved, so the sampled
  controller acts at its sampling instant) libcosim lags by one macro step wherever an output
  depends directly on an input; the difference in ankle angle is bounded by
  :data:`ONE_STEP_LAG_TOL` (measured: see ``docs/cosimulation.md``).
"""
from __future__ import annotations

import zipfile

import numpy as np
import pandas as pd
import pytest

from cosim.libcosim import LibcosimError, libcosim_available, run_libcosim
from cosim.master import Master
from cosim.ssp_archive import open_ssp
from dropfoot.sim.ssp_export import export_orthosis_ssp
from dropfoot.system.scenario import Scenario

pytestmark = pytest.mark.skipif(
    not libcosim_available(),
    reason="libcosimpy is not installed (pip install -e '.[libcosim]'; Linux x86_64 wheels)")

CYCLES = 2
STOP = 2.2
RECORD = ["ankle.theta", "ankle.theta_dot", "controller.pulse_width", "controller.valve_inflate",
          "pam_valve.pressure", "muscle.torque", "gait.cycle_time"]
SAME_ALGORITHM_TOL = 1e-9
"""rad: the same algorithm on the same FMUs differs by round-off only."""
ONE_STEP_LAG_TOL = np.deg2rad(0.5)
"""rad: libcosim's one-macro-step lag of the feedthrough outputs against our master
(measured 0.16 deg over two hybrid cycles at 1 ms)."""


@pytest.fixture(scope="module")
def archive(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("libcosim") / "system.ssp"
    return export_orthosis_ssp(out, Scenario("hybrid", cycles=CYCLES), base_step=1e-3,
                               fmu_dir=fmu_dir)


@pytest.fixture(scope="module")
def libcosim_result(archive) -> pd.DataFrame:
    return run_libcosim(archive, STOP, RECORD)


def _on_time(frame: pd.DataFrame) -> pd.DataFrame:
    return frame.set_index(frame["time"].round(9)).drop(columns="time")


def _ours(archive, feedthrough: bool) -> pd.DataFrame:
    with open_ssp(archive) as system, Master(system, system.experiment.step_size,
                                             record=RECORD, feedthrough=feedthrough) as master:
        return master.run(system.experiment.stop_time)


def test_libcosim_runs_the_whole_experiment(libcosim_result):
    """Every macro step to the stop time; the foot moves and the controller acts."""
    assert len(libcosim_result) == round(STOP / 1e-3)
    assert libcosim_result["time"].iloc[-1] == pytest.approx(STOP)
    assert np.isfinite(libcosim_result[RECORD].to_numpy()).all()
    assert libcosim_result["controller.pulse_width"].max() > 0
    assert libcosim_result["pam_valve.pressure"].max() > 1e3  # the PAM inflated


def test_same_algorithm_gives_the_same_closed_loop(archive, libcosim_result):
    """libcosim and Master(feedthrough=False) agree to round-off on every recorded variable."""
    ours = _on_time(_ours(archive, feedthrough=False))
    theirs = _on_time(libcosim_result)
    common = theirs.index.intersection(ours.index)
    assert len(common) == len(theirs)
    theta = (ours.loc[common, "ankle.theta"] - theirs.loc[common, "ankle.theta"]).abs().max()
    assert theta < SAME_ALGORITHM_TOL
    for name in RECORD:
        scale = max(1.0, float(theirs[name].abs().max()))
        assert (ours.loc[common, name] - theirs.loc[common, name]).abs().max() < 1e-9 * scale, name


def test_libcosim_is_within_one_step_of_lag_of_our_master(archive, libcosim_result):
    """Against our standard master (feedthrough resolved): the ankle angles agree within
    ONE_STEP_LAG_TOL, and the difference is not zero (the lag is real)."""
    ours = _on_time(_ours(archive, feedthrough=True))
    theirs = _on_time(libcosim_result)
    common = theirs.index.intersection(ours.index)
    diff = (ours.loc[common, "ankle.theta"] - theirs.loc[common, "ankle.theta"]).abs()
    assert diff.max() < ONE_STEP_LAG_TOL, np.rad2deg(diff.max())
    assert diff.max() > SAME_ALGORITHM_TOL


def test_a_broken_archive_in_libcosim_is_reported(archive, tmp_path):
    """A component whose FMU is missing from the archive: a LibcosimError carrying libcosim's
    reason, not a crash of this process."""
    with zipfile.ZipFile(archive) as zf:
        members = {n: zf.read(n) for n in zf.namelist() if n != "resources/ankle.fmu"}
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(broken, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    with pytest.raises(LibcosimError, match="libcosim failed") as info:
        run_libcosim(broken, 0.01, ["ankle.theta"])
    assert "ankle" in str(info.value)


MPC_COMMAND_TOL = {"controller.pulse_width": 0.5, "controller.valve_inflate": 5e-3,
                   "controller.valve_exhaust": 5e-3}
"""The MPC's commands in libcosim and in our master, the same algorithm, over one whole cycle:
equal up to the QP solver's tolerance, 0.005 of each command's scale (0.5 us, 0.005 of a duty;
as tests/control/test_mpc.py compares hpipm with qrqp). Round-off differences of the inputs
(2e-16 us of pulse width at 0.515 s) can change where the interior point stops, by up to its
tolerance. Measured with hpipm's balance mode: 1.5e-8 us of pulse, 6.5e-10 of a duty (in its
speed mode 0.0015 us and 8e-5)."""
MPC_THETA_TOL = 1e-6
"""rad: the ankle angle over the same cycle (measured 1.7e-14 rad; 1.8e-7 in hpipm's speed
mode). With the active-set qrqp the same round-off switched the plan and the angles parted by
0.0088 rad by the cycle's end."""


def test_the_mpc_fmu_runs_in_libcosim_as_in_our_master(fmu_dir, tmp_path):
    """The third-party master runs the MPC controller FMU (casadi inside) over the exported
    archive, step for step as our master does in libcosim's algorithm."""
    from dropfoot.fmi.build import build_mpc_fmu

    mpc = build_mpc_fmu(tmp_path / "fmus")
    scenario = Scenario(str(mpc), cycles=1)
    archive = export_orthosis_ssp(tmp_path / "mpc.ssp", scenario, base_step=1e-3,
                                  fmu_dir=fmu_dir)
    tolerances = {"ankle.theta": MPC_THETA_TOL, **MPC_COMMAND_TOL}
    record = list(tolerances)
    cycle = float(scenario.gait.cycle_period)
    theirs = _on_time(run_libcosim(archive, cycle, record))
    with open_ssp(archive) as system, Master(system, system.experiment.step_size,
                                             record=record, feedthrough=False) as master:
        ours = _on_time(master.run(cycle))
    common = theirs.index.intersection(ours.index)
    assert len(common) >= 0.99 * cycle / 1e-3
    assert theirs.loc[common, "controller.pulse_width"].max() > 100.0  # the MPC stimulates
    for column, tol in tolerances.items():
        np.testing.assert_allclose(theirs.loc[common, column], ours.loc[common, column],
                                   rtol=0, atol=tol, err_msg=column)
