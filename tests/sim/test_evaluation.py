"""The two evaluation engines (monolithic reference, FMU co-simulation) score alike."""
from __future__ import annotations

import pytest

from dropfoot.sim.evaluation import evaluate


@pytest.mark.parametrize("controller", ["hybrid", "fes", "pam", "none"])
def test_reference_and_cosimulation_engines_agree(fmu_dir, controller):
    """Per-cycle accuracy within 2 percentage points and mean J within 2 % (hybrid, pam, none).
    The FES-only PID (kp = 1000 us/deg) is bang-bang: a 1 ms coupling error can move one of its
    0/300 us switches by a 25 ms sample, so its accuracy is compared within 5 points and its
    small J not at all."""
    fast = evaluate(controller, 2)
    full = evaluate(controller, 2, engine="cosim", fmu_dir=fmu_dir)
    assert list(fast.cycles["cycle"]) == list(full.cycles["cycle"]) == [0, 1]
    tolerance = 5.0 if controller == "fes" else 2.0
    assert abs(fast.cycles["accuracy"] - full.cycles["accuracy"]).max() < tolerance
    if controller != "fes":
        assert fast.J == pytest.approx(full.J, rel=0.02)


def test_unknown_engine_is_refused():
    """A mistyped engine is a clear error."""
    with pytest.raises(ValueError, match="engine"):
        evaluate("none", 1, engine="fast")


def test_both_engines_refuse_exhaust_before_inflation():
    """t_pc > t_pr is refused by the reference as by the controller FMU, naming both."""
    from dropfoot.model.parameters import ParameterError

    with pytest.raises(ParameterError, match="t_pc.*t_pr"):
        evaluate("pam", 1, controller_params={"t_pc": 0.8, "t_pr": 0.3})
