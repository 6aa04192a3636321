"""Controller tuning: sweeps (Tables 4-5) and the optimiser against brute force."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dropfoot.studies.executor import LocalExecutor
from dropfoot.studies.tuning import (
    TABLE5,
    TUNED,
    Task,
    evaluate_task,
    hybrid_starts,
    optimize,
    search_range,
    sweep,
    tuned_names,
)


@pytest.fixture(scope="module")
def executor():
    with LocalExecutor(workers=2) as ex:
        yield ex


def test_table5_grid_has_na_and_equal_diagonal(executor):
    """t_pc > t_pr is N/A; t_pc = t_pr never inflates, so every diagonal cell has the same J
    (the paper's Table 5 shows the same: 1815 on its diagonal)."""
    grid = sweep("pam", TABLE5["x"], TABLE5["y"], cycles=1, executor=executor)
    na = grid["t_pc"] > grid["t_pr"]
    assert grid.loc[na, "J"].isna().all() and grid.loc[~na, "J"].notna().all()
    diagonal = grid.loc[np.isclose(grid["t_pc"], grid["t_pr"]), "J"].to_numpy()
    assert len(diagonal) == 3 and np.ptp(diagonal) < 1e-9 * abs(diagonal[0])
    # A vented PAM holds only the few pascals the moving ankle squeezes into it.
    assert (grid.loc[np.isclose(grid["t_pc"], grid["t_pr"]), "J_pressure"] < 1e-3).all()


def test_optimizer_finds_the_brute_force_optimum(executor):
    """PAM with t_pc fixed at 0.6 s: the optimiser's t_pr does at least as well as the best
    point of a fine grid (within 0.5 %), and lies near it."""
    grid_t = np.linspace(0.6, 1.1, 26)
    tasks = [Task.of("pam", 1, {"t_pc": 0.6, "t_pr": float(t)}) for t in grid_t]
    J = np.array([r["J"] for r in executor.map(evaluate_task, tasks)])
    best = int(np.argmin(J))
    result = optimize("pam", 1, executor=executor, fixed={"t_pc": 0.6}, popsize=5, maxiter=6)
    assert result.J <= J[best] * 1.005, (result.parameters, J[best], grid_t[best])
    assert abs(result.parameters["t_pr"] - grid_t[best]) <= 2 * (grid_t[1] - grid_t[0])
    assert result.parameters["t_pc"] == 0.6


def test_optimizer_keeps_valve_order_and_bounds(executor):
    """Any optimum respects t_pc <= t_pr <= T and the gain bounds."""
    result = optimize("hybrid", 1, executor=executor, popsize=2, maxiter=1)
    p = result.parameters
    assert 0.0 <= p["t_pc"] <= p["t_pr"] <= 1.1
    assert all(0.0 <= p[k] for k in tuned_names("hybrid") if k not in ("t_pc", "t_pr"))
    assert math.isfinite(result.J)


def test_hybrid_law_contains_the_single_actuator_laws(executor):
    """Eq. (21) with no inflation is the FES-only law, and with zero gains the PAM-only law:
    the hybrid starts built from the two optima cost exactly what the optima cost."""
    fes = {"pid_form": 0.0, "kp": 800.0, "ki": 7.0, "kd": 300.0}  # the continuous form
    pam = {"t_pc": 0.75, "t_pr": 0.95}
    no_inflation, no_stimulation, both = hybrid_starts(fes, pam, pid_form=0.0)
    tasks = [Task.of("fes", 1, fes),
             Task.of("hybrid", 1, no_inflation),
             Task.of("pam", 1, pam),
             Task.of("hybrid", 1, no_stimulation),
             Task.of("hybrid", 1, both)]
    J_fes, J_h_fes, J_pam, J_h_pam, J_both = [r["J"] for r in executor.map(evaluate_task, tasks)]
    assert J_h_fes == pytest.approx(J_fes, rel=1e-9)
    assert J_h_pam == pytest.approx(J_pam, rel=1e-9)
    assert J_both != pytest.approx(J_fes, rel=1e-3)  # the combination is a different point


def test_optimizer_never_ends_worse_than_a_start(executor):
    """Starts are members of the first population and the best member is kept."""
    start = {"t_pc": 0.75, "t_pr": 0.95}
    J_start = evaluate_task(Task.of("pam", 1, start))["J"]
    result = optimize("pam", 1, executor=executor, starts=[start], popsize=2, maxiter=1)
    assert result.J <= J_start * (1 + 1e-12)


def test_a_start_with_t_pc_fixed_keeps_its_t_pr(executor):
    """With t_pc fixed, a start's t_pr is measured from that t_pc: the start's J is kept."""
    start = {"t_pc": 0.7, "t_pr": 0.9}
    J_start = evaluate_task(Task.of("pam", 1, start))["J"]
    result = optimize("pam", 1, executor=executor, starts=[start], fixed={"t_pc": 0.7},
                      popsize=3, maxiter=0)
    assert result.J <= J_start * (1 + 1e-12)


def test_t_pc_fixed_at_the_cycle_end_is_no_inflation(executor):
    """t_pc = T leaves no inflation to search: the optimiser still runs (zero-width bound)."""
    result = optimize("pam", 1, executor=executor, fixed={"t_pc": 1.1}, popsize=2, maxiter=0)
    assert result.parameters["t_pr"] == pytest.approx(1.1)


def test_unknown_controller_is_refused():
    """'none' has nothing to tune."""
    with pytest.raises(ValueError, match="controller"):
        optimize("none", 1)


def test_searches_run_on_the_compiled_engine_and_agree_with_the_reference():
    """Tasks default to the compiled closed loop; on the same point it scores J as the scipy
    reference does, to 1e-5 relative (docs/engines.md)."""
    fast = Task.of("hybrid", 1, {"kp": 10.0, "ki": 5.0, "kd": 500.0, "t_pc": 0.7, "t_pr": 0.9})
    assert fast.engine == "compiled"
    truth = Task(fast.scenario, engine="reference")
    assert evaluate_task(fast)["J"] == pytest.approx(evaluate_task(truth)["J"], rel=1e-5)


def test_per_sample_pid_form_tunes_the_per_sample_gains(executor):
    """With pid_form = 1 the law reads ki_sample, kd_sample: those are the ones searched (over
    the same numbers as ki, kd), and the optimum holds them, never the unused ki, kd."""
    assert tuned_names("fes", 1.0) == ("kp", "ki_sample", "kd_sample")
    assert tuned_names("hybrid", 0.0) == TUNED["hybrid"]
    assert search_range("fes", "kd_sample", 1.1) == search_range("fes", "kd", 1.1)
    start = {"kp": 10.0, "ki_sample": 5.0, "kd_sample": 500.0}
    J_start = evaluate_task(Task.of("fes", 1, {"pid_form": 1.0, **start}))["J"]
    result = optimize("fes", 1, executor=executor, starts=[start], fixed={"pid_form": 1.0},
                      popsize=2, maxiter=1)
    assert set(result.parameters) == {"pid_form", "kp", "ki_sample", "kd_sample"}
    assert result.J <= J_start * (1 + 1e-12)


def test_per_sample_hybrid_starts_contain_the_single_actuator_laws(executor):
    """hybrid_starts names the gains of the form asked for; the identities of eq. (21) hold."""
    fes = {"kp": 10.0, "ki_sample": 5.0, "kd_sample": 500.0}
    pam = {"t_pc": 0.75, "t_pr": 0.95}
    no_inflation, no_stimulation, _ = hybrid_starts(fes, pam, pid_form=1.0)
    assert set(no_stimulation) == {"pid_form", "kp", "ki_sample", "kd_sample", "t_pc", "t_pr"}
    form = {"pid_form": 1.0}
    tasks = [Task.of("fes", 1, {**form, **fes}), Task.of("hybrid", 1, {**form, **no_inflation}),
             Task.of("pam", 1, pam), Task.of("hybrid", 1, {**form, **no_stimulation})]
    J_fes, J_h_fes, J_pam, J_h_pam = [r["J"] for r in executor.map(evaluate_task, tasks)]
    assert J_h_fes == pytest.approx(J_fes, rel=1e-9)
    assert J_h_pam == pytest.approx(J_pam, rel=1e-9)


def test_optimizer_minimises_the_chosen_J_horizon(executor):
    """The first cycle of a 2-cycle run is the whole of a 1-cycle run, so minimising the
    ``first``-cycle J over 2 cycles sees the same objective as the mean over 1 cycle: the
    same seeded search ends at the same optimum, and it records the reading it minimised."""
    search = {"executor": executor, "fixed": {"t_pc": 0.6}, "popsize": 3, "maxiter": 2}
    first = optimize("pam", 2, J_horizon="first", **search)
    one_cycle = optimize("pam", 1, **search)
    assert first.parameters == one_cycle.parameters
    assert first.J == one_cycle.J
    assert first.J_horizon == "first" and first.row()["J_horizon"] == "first"
    assert "'first'" in first.search
    total = evaluate_task(Task.of("pam", 2, first.parameters, J_horizon="sum"))["J"]
    assert total > first.J  # the sum adds the second cycle's positive cost


def test_an_unknown_J_horizon_is_refused():
    with pytest.raises(ValueError, match="J_horizon"):
        optimize("pam", 1, J_horizon="median")
