"""The paper's qualitative results (§4.3, Figs. 7-9) tested in our model, over 60 gait cycles.

The claims, for each controller at its optimum:

1. hybrid J is lower than both FES-only and PAM-only J;
2. FES-only accuracy per cycle falls over the 60 cycles, more than the hybrid's does;
3. the FES-only fatigue plateau is higher than the hybrid's (0.51 against 0.45).

The parameters are :data:`dropfoot.studies.tuning.STUDY_OPTIMA`, the optima of a documented run of
``dropfoot study`` (its docstring gives the command). The 60 cycles run on the monolithic
reference, which agrees with the FMU co-simulation within 2 % on J (``test_evaluation.py``), so
that the three runs fit in CI. A claim that does not hold in our model is marked ``xfail``
with ``strict=True`` and the reason: if a later change to the model makes it hold, the test
reports XPASS as a failure and the marker (and ``docs/results.md``) must be revisited.
Nothing here is tuned to pass; the reasons are argued in ``docs/results.md``.
"""
from __future__ import annotations

import pytest

from dropfoot.model.parameters import MUSCLE, make_params
from dropfoot.sim.evaluation import evaluate
from dropfoot.studies.executor import LocalExecutor
from dropfoot.studies.plateau import fatigue_plateau, fitted_change
from dropfoot.studies.tuning import STUDY_OPTIMA
from dropfoot.system.scenario import Scenario

CYCLES = 60
"""The paper's horizon (Figs. 8-9)."""


def _run(controller: str):
    return evaluate(Scenario(controller, {"controller": STUDY_OPTIMA[controller]}, CYCLES)).cycles


@pytest.fixture(scope="module")
def runs():
    names = ("fes", "pam", "hybrid")
    with LocalExecutor(workers=2) as executor:
        tables = executor.map(_run, list(names))
    return dict(zip(names, tables))


def _plateau(cycles):
    limit = 1.0 - make_params(MUSCLE).f_min
    return fatigue_plateau(cycles["fatigue"].to_numpy(), limit=limit)


def test_hybrid_cost_is_lower_than_both_single_actuators(runs):
    """Holds in our model, narrowly and not for the paper's reason (next test)."""
    J = {name: float(table["J"].mean()) for name, table in runs.items()}
    assert J["hybrid"] < J["fes"] and J["hybrid"] < J["pam"], J


@pytest.mark.xfail(strict=True, reason=(
    "The 60-cycle hybrid optimum switches FES off (gains about 1e-4: pulses far below the "
    "50 us recruitment threshold) and wins over PAM-only by 0.7 % with a slightly better "
    "valve window the PAM-only search missed. Over 60 cycles the fatigue term of eq. (20) "
    "costs any useful stimulation more than it saves in tracking (docs/results.md)."))
def test_hybrid_optimum_uses_both_actuators(runs):
    """The paper's mechanism: the hybrid's lower J comes from FES and PAM working together."""
    hybrid = runs["hybrid"]
    threshold = make_params(MUSCLE).u_threshold
    assert hybrid["peak_pulse_width_us"].max() > threshold
    assert hybrid["peak_pressure_kPa"].max() > 0.0


def test_hybrid_cost_is_no_worse_than_either_single_actuator(runs):
    """Weaker, and by construction of the search: the hybrid law contains both single-actuator
    laws, and the hybrid tuning starts from their optima. A failure means the optimiser or the
    law is broken. Measured over the 60 cycles, not the tuning horizon, with 5 % slack."""
    J = {name: float(table["J"].mean()) for name, table in runs.items()}
    assert J["hybrid"] <= 1.05 * min(J["fes"], J["pam"]), J


VISIBLE_FALL = 1.0
"""Percentage points of accuracy (fitted over the 60 cycles) below which a fall is not a result:
the reference and the co-simulation disagree by 0.9 points on this measure with the FES optimum
(-0.1 and +0.8 points, ``docs/results.md``)."""


@pytest.mark.xfail(strict=True, reason=(
    "Our FES-only accuracy is flat: fitted change -0.1 points on the reference, +0.8 on the "
    "co-simulation, both within VISIBLE_FALL. Fitness drops only to about 0.91, and the "
    "near-relay PID (kp about 1900 us/deg) compensates by saturating the stimulator longer "
    "(300 us over 44 % of swing in cycle 1, 50 % in cycle 60). The hybrid optimum does not "
    "stimulate, so its accuracy is constant (docs/results.md)."))
def test_fes_accuracy_falls_more_than_hybrid(runs):
    fes, hybrid = (fitted_change(runs[n]["accuracy"]) for n in ("fes", "hybrid"))
    assert fes < -VISIBLE_FALL and fes < hybrid - VISIBLE_FALL, (fes, hybrid)


@pytest.mark.xfail(strict=True, reason=(
    "FES-only fatigue reaches no plateau in 60 cycles: with tau_fat = 30 s and tau_rec = "
    "50 s (Riener-Fuhr, shared/data/PARAMETERS.md) it is still rising by about 9 % over the "
    "last 10 cycles at about 0.1, a fifth of the paper's 0.51; the hybrid optimum does not "
    "stimulate, so its fatigue stays 0."))
def test_fes_fatigue_plateau_is_higher_than_hybrid(runs):
    fes, hybrid = (_plateau(runs[n]) for n in ("fes", "hybrid"))
    assert fes.reached and hybrid.reached, (fes, hybrid)
    assert fes.plateau > hybrid.plateau, (fes.plateau, hybrid.plateau)


def test_fatigue_stays_in_its_bounds(runs):
    """Whatever the claims: fatigue lies in [0, 1 - f_min], and is zero without stimulation."""
    limit = 1.0 - make_params(MUSCLE).f_min
    for name in ("fes", "hybrid"):
        fatigue = runs[name]["fatigue"].to_numpy()
        assert ((fatigue >= 0.0) & (fatigue <= limit)).all(), name
    assert (runs["pam"]["fatigue"].abs() < 1e-12).all()  # no stimulation, no fatigue
