"""The paper's qualitative results (§4.3, Figs. 7-9) tested in our model under the ``paper-fit``
parameter set, over 60 gait cycles.

The claims, for each controller at its optimum:

1. hybrid J is lower than both FES-only and PAM-only J;
2. the hybrid optimum uses both actuators;
3. the FES-only fatigue plateau is higher than the hybrid's (0.51 against 0.45);
4. FES-only accuracy falls by at least 5 points over the 60 cycles while the hybrid's holds
   within 1 point (Fig. 8).

The parameters are :data:`dropfoot.studies.tuning.STUDY_OPTIMA`, the optima of the documented
run of ``dropfoot study --params paper-fit`` (its docstring gives the command), and the set is
the one ``dropfoot calibrate`` fitted to the paper's numbers (``docs/calibration.md``). A claim
that does not hold is marked ``xfail`` with ``strict=True`` and the numbers: if a later change
makes it hold, the test reports XPASS as a failure and the marker (and ``docs/results.md``) must
be revisited. Under the ``physiological`` set the same claims are run and reported, not
asserted, by ``scripts/results.py`` (``docs/results.md``). Nothing here is tuned to pass.
"""
from __future__ import annotations

import pytest

from dropfoot.model.parameters import MUSCLE, make_params
from dropfoot.sim.evaluation import evaluate
from dropfoot.sim.metrics import PAM_WORKING_KPA
from dropfoot.studies.executor import LocalExecutor
from dropfoot.studies.plateau import fatigue_plateau, fitted_change
from dropfoot.studies.tuning import STUDY_OPTIMA
from dropfoot.system.parameter_files import load_parameter_set
from dropfoot.system.scenario import Scenario

CYCLES = 60
"""The paper's horizon (Figs. 8-9)."""
PARAMS = "paper-fit"


def _muscle():
    return make_params(MUSCLE, load_parameter_set(PARAMS).values("muscle"))


def _run(controller: str):
    scenario = Scenario(controller, {"controller": STUDY_OPTIMA[controller]}, CYCLES, PARAMS)
    return evaluate(scenario, engine="compiled").cycles


@pytest.fixture(scope="module")
def runs():
    names = ("fes", "pam", "hybrid")
    with LocalExecutor(workers=2) as executor:
        tables = executor.map(_run, list(names))
    return dict(zip(names, tables))


def _plateau(cycles):
    return fatigue_plateau(cycles["fatigue"].to_numpy(), limit=1.0 - _muscle().f_min)


def test_hybrid_cost_is_lower_than_both_single_actuators(runs):
    """Claim 1 (§4.3): J of the hybrid optimum below both single-actuator optima."""
    J = {name: float(table["J"].mean()) for name, table in runs.items()}
    assert J["hybrid"] < J["fes"] and J["hybrid"] < J["pam"], J


@pytest.mark.xfail(strict=True, reason=(
    "paper-fit's 60-cycle hybrid optimum is the PAM alone: FES gains kp 0, ki_sample 0, "
    "kd_sample 7.8e-5 give a peak pulse of 1.5e-4 us against a 72.8 us recruitment threshold "
    "(peak pressure 302 kPa), and it beats the PAM-only optimum by 0.1 % (J 29.50 against "
    "29.53). The calibration's fatigue (tau_fat 1.04 s, fitted to the 0.51/0.45 plateaus) "
    "makes any stimulation cost more in the fatigue term of eq. (20) than it saves in "
    "tracking: the FES-only optimum scores J 10323 (docs/results.md)."))
def test_hybrid_optimum_uses_both_actuators(runs):
    """Claim 2, the paper's mechanism: the hybrid's lower J comes from FES and PAM working
    together: pulses above the recruitment threshold and an inflated PAM."""
    hybrid = runs["hybrid"]
    pulse, pressure = hybrid["peak_pulse_width_us"].max(), hybrid["peak_pressure_kPa"].max()
    assert pulse > _muscle().u_threshold and pressure > PAM_WORKING_KPA, (pulse, pressure)


def test_hybrid_cost_is_no_worse_than_either_single_actuator(runs):
    """Weaker, and by construction of the search: the hybrid law contains both single-actuator
    laws, and the hybrid tuning starts from their optima. A failure means the optimiser or the
    law is broken. Measured over the 60 cycles, the tuning horizon, with 5 % slack."""
    J = {name: float(table["J"].mean()) for name, table in runs.items()}
    assert J["hybrid"] <= 1.05 * min(J["fes"], J["pam"]), J


FES_FALL = 5.0
"""Fig. 8: FES-only accuracy falls "significantly" over 60 cycles: at least 5 points (issue 11)."""
HYBRID_HOLD = 1.0
"""Fig. 8: the hybrid's accuracy "is not seen" to fall: within 1 point (issue 11)."""


def test_fes_accuracy_falls_while_hybrid_holds(runs):
    """Claim 4 (Fig. 8), as fitted changes over the 60 cycles (studies.plateau.fitted_change)."""
    fes, hybrid = (fitted_change(runs[n]["accuracy"]) for n in ("fes", "hybrid"))
    assert fes <= -FES_FALL and abs(hybrid) <= HYBRID_HOLD, (fes, hybrid)


def test_fes_fatigue_plateau_is_higher_than_hybrid(runs):
    """Claim 3 (Fig. 9): both flatten within 60 cycles, FES-only higher. (At paper-fit's
    optima it holds because the hybrid does not stimulate: its plateau is 0; see the xfail of
    claim 2.)"""
    fes, hybrid = (_plateau(runs[n]) for n in ("fes", "hybrid"))
    assert fes.reached and hybrid.reached, (fes, hybrid)
    assert fes.plateau > hybrid.plateau, (fes.plateau, hybrid.plateau)


def test_fatigue_stays_in_its_bounds(runs):
    """Whatever the claims: fatigue lies in [0, 1 - f_min], and is zero without stimulation."""
    limit = 1.0 - _muscle().f_min
    for name in ("fes", "hybrid"):
        fatigue = runs[name]["fatigue"].to_numpy()
        assert ((fatigue >= 0.0) & (fatigue <= limit + 1e-12)).all(), name
    assert (runs["pam"]["fatigue"].abs() < 1e-12).all()  # no stimulation, no fatigue
