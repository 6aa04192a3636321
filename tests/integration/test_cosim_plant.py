"""The coupled plant co-simulated by the master against the monolithic reference.

Scenario (2 s, open loop): the foot falls from 0 rad under gravity; the PAM is inflated on
[0.3, 1.0) s (exhausted otherwise), FES at 200 us on [0.5, 1.5) s, no external torque. Every
command edge lies on the 4/2/1/0.5/0.25/5 ms grids, so the master's held inputs are exactly
the reference's commands (its control, held every 10 ms, has the same edges).

The plant. The scenario and the numbers below were established on the plant of issue 10
(``tests/issue10_plant.py``: knee-extended ankle resting at -28.3 deg, valves filling the PAM in
~0.07 s, 600 N tibialis), which every test here runs on explicitly: on today's softer, slower
default plant the foot rests at -17.5 deg, so it cannot fall below -0.4 rad, and the PAM is no
longer the fastest transient, which the multi-rate test relies on. The default plant is measured
too (:func:`test_default_plant_at_1ms_and_multi_rate`).

Stiff friction. The PAM's braid friction is a regularised Coulomb law whose torque depends
directly on ``theta_dot``, an ankle output. With a regularisation width ``zdot_eps`` of 1 mm/s
its slope at rest is about 200 N.m.s/rad against an ankle inertia of ~0.02 kg.m^2, and explicit
coupling at 1 ms fell into a limit cycle while the inflated PAM held the foot. The default width
is now 20 mm/s (see its source in dropfoot/parameters.py), which keeps that loop gain below 0.5
at 1 ms; :func:`test_narrow_friction_band_still_converges_at_finer_steps` keeps the old width.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from issue10_plant import ISSUE10_PLANT

from cosim import ALGORITHMS, Master
from dropfoot.sim.reference import PlantControl, plant_params, simulate_plant
from dropfoot.system.plant import plant_system

T_END = 2.0
RECORD = 0.02  # a multiple of every macro step used here
_EDGE = 1e-9  # commands switch at exact grid times despite round-off in k * h
NARROW = {"pam_valve": {"zdot_eps": 1e-3}}
GAUSS_SEIDEL_ORDER = ("ankle", "muscle", "pam_valve")
HOLD = {"ankle": {"extrapolate_torques": 0.0}}
PLANTS = {"issue10": ISSUE10_PLANT, "default": {}}
"""The plant the scenario was designed on, and today's defaults."""
"""The ankle's torques held over each step instead of extrapolated from the last two points."""
TOLERANCE_1MS = 1e-2
"""rad (0.57 deg, 1.4 % of the 0.7 rad swing). With the torques held both algorithms are first
order in the macro step: observed 4.5e-3 (Jacobi) and 5.2e-3 rad (Gauss-Seidel) at 1 ms, an
error constant near 5 rad/s, set by the fastest transient (the PAM lifting the foot by 0.6 rad
in 0.1 s). The ankle's default extrapolation of the torques brings 1 ms down to 6.1e-4 and
4.9e-4 rad."""


def pulse_width(t: float) -> float:
    return 200.0 if 0.5 - _EDGE <= t < 1.5 - _EDGE else 0.0


def valve_inflate(t: float) -> float:
    return 1.0 if 0.3 - _EDGE <= t < 1.0 - _EDGE else 0.0


def valve_exhaust(t: float) -> float:
    return 1.0 - valve_inflate(t)


INPUTS = {"muscle.pulse_width": pulse_width, "pam_valve.valve_inflate": valve_inflate,
          "pam_valve.valve_exhaust": valve_exhaust, "ankle.torque_ext": 0.0}


def control(t: float, signals) -> PlantControl:
    return PlantControl(pulse_width(t), valve_inflate(t), valve_exhaust(t), 0.0)


def _merge(*overrides) -> dict[str, dict[str, float]]:
    merged: dict[str, dict[str, float]] = {}
    for over in overrides:
        for component, values in over.items():
            merged.setdefault(component, {}).update(values)
    return merged


@lru_cache(maxsize=None)
def reference(narrow: bool, plant: str = "issue10") -> np.ndarray:
    params = plant_params(_merge(PLANTS[plant], NARROW if narrow else {}))
    ref = simulate_plant(T_END, control, params=params, output_interval=RECORD,
                         control_period=0.01)
    return ref["ankle.theta"]


@pytest.fixture(scope="module")
def cosim(fmu_dir):
    """``cosim(h, algorithm, narrow, multiples, hold, plant) -> DataFrame``, each run once per
    module."""

    @lru_cache(maxsize=None)
    def run(h: float, algorithm: str = "jacobi", narrow: bool = False,
            multiples: tuple = (), hold: bool = False, plant: str = "issue10"):
        params = _merge(PLANTS[plant], NARROW if narrow else {}, HOLD if hold else {})
        system = plant_system(fmu_dir, params)
        # Gauss-Seidel steps the ankle first, so the actuators see its newest angle (with the
        # ankle last they would read only values already resolved at t: the same as Jacobi).
        order = GAUSS_SEIDEL_ORDER if algorithm == "gauss-seidel" else None
        with Master(system, h, algorithm=algorithm, multiples=dict(multiples), inputs=INPUTS,
                    record_interval=RECORD, order=order) as master:
            return master.run(T_END)

    return run


def max_error(df, narrow: bool = False, plant: str = "issue10") -> float:
    ref = reference(narrow, plant)
    assert len(df) == len(ref)
    np.testing.assert_allclose(df["time"], np.arange(len(ref)) * RECORD, atol=1e-12)
    return float(np.abs(df["ankle.theta"].to_numpy() - ref).max())


def orders(steps, errors) -> list[float]:
    return [math.log(e0 / e1) / math.log(h0 / h1)
            for h0, h1, e0, e1 in zip(steps, steps[1:], errors, errors[1:])]


def test_scenario_moves_the_foot_through_all_regimes():
    """The reference falls, is lifted by the PAM, held by FES and falls again (> 0.6 rad)."""
    theta = reference(False)
    assert theta.min() < -0.4 and theta.max() > 0.2
    assert theta[-1] < -0.3


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_1ms_macro_step_matches_the_reference(cosim, algorithm):
    """With a 1 ms macro step the ankle angle stays within TOLERANCE_1MS of the reference."""
    err = max_error(cosim(1e-3, algorithm))
    assert err < TOLERANCE_1MS, f"{algorithm}: max |theta error| = {err:.3e} rad"


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_error_shrinks_with_the_macro_step(cosim, algorithm):
    """4 -> 2 -> 1 ms: the error falls at an observed order > 0.8 (at least first order)."""
    steps = (4e-3, 2e-3, 1e-3)
    errors = [max_error(cosim(h, algorithm)) for h in steps]
    p = orders(steps, errors)
    message = (f"{algorithm}: errors {['%.3e' % e for e in errors]} rad at h = {steps} s, "
               f"observed orders {['%.2f' % q for q in p]}")
    assert all(q > 0.8 for q in p), message


def test_jacobi_and_gauss_seidel_converge_to_the_same_solution(cosim):
    """The gap between the two algorithms halves with the macro step (both first order towards
    one solution), and both reach the supply pressure."""
    gaps = []
    for h in (2e-3, 1e-3, 5e-4):
        jacobi, gauss = cosim(h, "jacobi"), cosim(h, "gauss-seidel")
        gaps.append(float(np.abs(jacobi["ankle.theta"] - gauss["ankle.theta"]).max()))
    assert gaps[1] < 0.6 * gaps[0] and gaps[2] < 0.6 * gaps[1], f"gaps {gaps} rad"
    assert cosim(1e-3, "gauss-seidel")["pam_valve.pressure"].max() > 5.9e5  # inflated to supply


def test_narrow_friction_band_still_converges_at_finer_steps(cosim):
    """zdot_eps = 1 mm/s: both algorithms approach the reference as h goes 1 -> 0.5 -> 0.25 ms.

    With that stiff friction, explicit coupling at 1 ms is outside the asymptotic range (module
    docstring), so only the finer steps are required to show first order.
    """
    steps = (1e-3, 5e-4, 2.5e-4)
    report = []
    for algorithm in ALGORITHMS:
        errors = [max_error(cosim(h, algorithm, narrow=True), narrow=True) for h in steps]
        p = orders(steps, errors)
        report.append(f"{algorithm}: errors {['%.3e' % e for e in errors]} rad, "
                      f"orders {['%.2f' % q for q in p]}")
        assert errors[0] > errors[1] > errors[2], report[-1]
        assert p[-1] > 0.5 and errors[-1] < 2.5e-3, report[-1]
    print("\n".join(report))


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_multi_rate_muscle_at_5ms(cosim, algorithm):
    """Muscle every 5 ms, the rest every 1 ms, the ankle holding its torques: within
    TOLERANCE_1MS of the reference, and far closer to it than running everything at the
    muscle's 5 ms. The ankle's extrapolation assumes its torque sources step with it (it sees
    the muscle's staircase: one 1 ms step takes each 5 ms change as its slope), yet it still
    follows that staircase better than holding it (measured 3.8e-3 against 4.7e-3 and 5.2e-3
    rad)."""
    multi = cosim(1e-3, algorithm, multiples=(("muscle", 5),), hold=True)
    err = max_error(multi)
    err_5ms = max_error(cosim(5e-3, algorithm, hold=True))
    gap = float(np.abs(multi["ankle.theta"]
                       - cosim(1e-3, algorithm, hold=True)["ankle.theta"]).max())
    message = (f"{algorithm}: multi-rate error {err:.3e} rad, single-rate 5 ms {err_5ms:.3e} "
               f"rad, multi-rate vs single-rate 1 ms {gap:.3e} rad")
    assert err < TOLERANCE_1MS and err < 0.5 * err_5ms, message
    assert gap > 0, "the muscle's 5 ms hold must change something"
    extrapolated = max_error(cosim(1e-3, algorithm, multiples=(("muscle", 5),)))
    assert extrapolated < err, f"{algorithm}: extrapolating {extrapolated:.3e} rad"


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_default_plant_at_1ms_and_multi_rate(cosim, algorithm):
    """Today's default plant, same scenario: 1 ms (torques extrapolated) and the muscle every
    5 ms stay within TOLERANCE_1MS. The multi-rate advantage of the issue-10 plant is gone here:
    with slow valves the FES torque is the fastest transient, and holding the muscle for 5 ms
    costs nearly what running everything at 5 ms does (measured, torques held: 6.9e-3 / 7.0e-3
    rad multi-rate against 6.6e-3 / 6.8e-3 rad at 5 ms, 1.3e-3 rad at 1 ms; extrapolated at
    1 ms: 6e-5 / 5e-5 rad), so that is not required."""
    err_1ms = max_error(cosim(1e-3, algorithm, plant="default"), plant="default")
    multi = max_error(cosim(1e-3, algorithm, multiples=(("muscle", 5),), hold=True,
                            plant="default"), plant="default")
    err_5ms = max_error(cosim(5e-3, algorithm, hold=True, plant="default"), plant="default")
    message = (f"{algorithm}: 1 ms {err_1ms:.3e} rad, multi-rate {multi:.3e} rad, 5 ms held "
               f"{err_5ms:.3e} rad")
    print(message)
    assert err_1ms < TOLERANCE_1MS and multi < TOLERANCE_1MS, message
