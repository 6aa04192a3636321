"""The issue's claim over 10 cycles: the MPC's closed-loop J below the optimised PID hybrid's,
with both actuators used (issue 13).

Same patient (the default set), plant (the reference, scipy at tight tolerance), cost (eq. 20
through :func:`dropfoot.sim.metrics.cycle_metrics`), horizon reading (the mean per cycle) and
cycles for both. The PID hybrid is optimised over these 10 cycles by the study's own tuning
(:func:`dropfoot.studies.study.obtain_parameters` with its default budget: FES and PAM first,
then the hybrid started from Table 3 and from their optima, seed 1, compiled engine). The
60-cycle comparison, on ``paper-fit`` and a cohort too, is ``bench/mpc.py`` (docs/mpc.md).
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("casadi")

from dropfoot.control.mpc.controller import MpcController  # noqa: E402
from dropfoot.model.parameters import GAIT, MUSCLE, make_params  # noqa: E402
from dropfoot.sim.closed_loop import reference_closed_loop  # noqa: E402
from dropfoot.sim.evaluation import reference_table  # noqa: E402
from dropfoot.sim.metrics import PAM_WORKING_KPA, cycle_metrics, horizon_cost  # noqa: E402
from dropfoot.sim.mpc_loop import sampled_closed_loop  # noqa: E402

CYCLES = 10
GAIT_P = make_params(GAIT)


def _mpc_table(overrides: dict[str, float]):
    controller = MpcController(overrides)
    result, _ = sampled_closed_loop(controller.sample, CYCLES)
    return reference_table(result)


@pytest.fixture(scope="module")
def mpc_table():
    """10 cycles of the MPC with its defaults on the default patient."""
    return _mpc_table({})


@pytest.fixture(scope="module")
def pid_optimum():
    """The PID hybrid optimised over the same 10 cycles by the study's tuning."""
    from dropfoot.studies.study import obtain_parameters

    return obtain_parameters(("fes", "pam", "hybrid"), optimize_cycles=CYCLES, seed=1)["hybrid"]


def _cost(table) -> dict[str, float]:
    return horizon_cost(cycle_metrics(table, GAIT_P))


def test_mpc_J_is_below_the_optimised_pid_hybrids_over_10_cycles(mpc_table, pid_optimum):
    """J (mean per cycle, eq. 20) of the MPC below that of the PID hybrid optimised on the same
    patient and cycles, both scored on the reference plant."""
    pid_table = reference_table(reference_closed_loop(
        "hybrid", CYCLES, controller_params=pid_optimum.parameters))
    mpc, pid = _cost(mpc_table), _cost(pid_table)
    assert pid["J"] == pytest.approx(pid_optimum.J_tuning, rel=0.05)  # the engines agree
    print(f"MPC {mpc}, PID hybrid {pid}, gains {pid_optimum.parameters}")
    assert mpc["J"] < pid["J"], (mpc, pid, pid_optimum.parameters)


def test_the_mpc_uses_both_actuators_in_swing(mpc_table):
    """Pulses above the recruitment threshold (below it the pulse does nothing) and an inflated
    PAM (inflate valve open, pressure past 10 kPa), each in swing."""
    swing = mpc_table["gait.in_swing"].to_numpy() > 0.5
    pulse = mpc_table["controller.pulse_width"].to_numpy()[swing]
    inflate = mpc_table["controller.valve_inflate"].to_numpy()[swing]
    kpa = mpc_table["pam_valve.pressure"].to_numpy()[swing] / 1e3
    assert np.any(pulse > make_params(MUSCLE).u_threshold), pulse.max()
    assert np.any(inflate > 0.0) and kpa.max() > PAM_WORKING_KPA, (inflate.max(), kpa.max())


def test_the_fatigue_cost_to_go_leaves_the_muscle_less_tired(mpc_table):
    """The cost-to-go charges the fatigue a plan leaves beyond the horizon: with it (the
    default) the muscle ends the 10 cycles less tired than under eq. (19) as written
    (``w_fatigue_to_go`` = 0), and the fatigue term of J is smaller."""
    plain = _mpc_table({"w_fatigue_to_go": 0.0})
    with_to_go, without = cycle_metrics(mpc_table, GAIT_P), cycle_metrics(plain, GAIT_P)
    assert with_to_go["fatigue"].iloc[-1] < without["fatigue"].iloc[-1]
    assert with_to_go["J_fatigue"].mean() < without["J_fatigue"].mean()
