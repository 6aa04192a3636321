"""The two evaluation engines (monolithic reference, FMU co-simulation) score alike."""
from __future__ import annotations

import pytest

from dropfoot.sim.evaluation import evaluate
from dropfoot.system.scenario import Scenario


@pytest.mark.parametrize("controller", ["hybrid", "fes", "pam", "none"])
def test_reference_and_cosimulation_engines_agree(fmu_dir, controller):
    """Per-cycle accuracy within 2 percentage points and mean J within 2 % (hybrid, pam, none).
    The FES-only PID (kp = 1000 us/deg) is bang-bang: a 1 ms coupling error can move one of its
    0/300 us switches by a 25 ms sample, so its accuracy is compared within 5 points and its
    small J not at all."""
    fast = evaluate(Scenario(controller, cycles=2))
    full = evaluate(Scenario(controller, cycles=2), engine="cosim", fmu_dir=fmu_dir)
    assert list(fast.cycles["cycle"]) == list(full.cycles["cycle"]) == [0, 1]
    tolerance = 5.0 if controller == "fes" else 2.0
    assert abs(fast.cycles["accuracy"] - full.cycles["accuracy"]).max() < tolerance
    if controller != "fes":
        assert fast.J == pytest.approx(full.J, rel=0.02)


def test_unknown_engine_is_refused():
    """A mistyped engine is a clear error."""
    with pytest.raises(ValueError, match="engine"):
        evaluate(Scenario("none", cycles=1), engine="fast")


def test_both_engines_refuse_exhaust_before_inflation():
    """t_pc > t_pr is refused, naming both: by the scenario every engine takes, and by the
    reference itself when called without one."""
    from dropfoot.model.parameters import ParameterError
    from dropfoot.sim.closed_loop import reference_closed_loop

    with pytest.raises(ParameterError, match="t_pc.*t_pr"):
        Scenario("pam", {"controller": {"t_pc": 0.8, "t_pr": 0.3}}, cycles=1)
    with pytest.raises(ParameterError, match="t_pc.*t_pr"):
        reference_closed_loop("pam", 1, controller_params={"t_pc": 0.8, "t_pr": 0.3})


def test_a_foreign_controller_is_not_scored_by_the_reference():
    with pytest.raises(ValueError, match="our controllers"):
        evaluate(Scenario("/nowhere/controller.fmu", cycles=1))
