"""A plausible plant (issue 11): the default parameters give a physiological resting angle, a
PAM sized as §4.1 says, slow valves and a surface-FES torque.

Every expectation is computed from the parameter tables, the paper's constants (the §4.1 band,
600 kPa, 300 us) or the normative gait data; no simulated number is written down here. The
ranges a value must fall in are argued in each test (and in the parameters' provenance).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import ankle
from dropfoot.model.gait import normative_curve
from dropfoot.model.parameters import (
    ANKLE,
    GAIT,
    MUSCLE,
    PAM_VALVE,
    PRESSURE_LIMITS_PA,
    PULSE_WIDTH_LIMITS_US,
    defaults,
    make_params,
)
from dropfoot.model.statics import (
    BAND_HIGH,
    BAND_LOW,
    P_MAX,
    check_pam_size,
    minimal_pam_radius,
)
from dropfoot.model.subsystems import MUSCLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM
from dropfoot.system.parameter_files import load_parameter_set

ANGLES = np.radians(np.linspace(-45.0, 30.0, 151))
KNEE_EXTENDED = {"knee_flexion": 0.0}
SETS = ("physiological", "paper-fit")
"""The plant must be plausible under both built-in sets (issue 11): the literature defaults and
the calibration's fit to the paper (whose bounds are these ranges, studies/calibration.py)."""


PAPER_FIT_FINDINGS = {
    "test_full_pressure_reaches_the_top_of_the_band": (
        "paper-fit does not keep the §4.1 band reachable: 600 kPa holds the foot at +0.9 deg, "
        "not +5 deg (resting -18.9 deg). The calibration traded the sizing targets (residuals "
        "-3.9 and -4.1 deg, docs/paper-fit-calibration.md) for Tables 3-5 and Figs. 8-9: with "
        "a stiffer passive ankle (scale 1.97) the PAM geometry allowed by its bounds cannot "
        "lift the foot that far"),
    "test_peak_fes_torque_is_that_of_surface_stimulation": (
        "paper-fit's rested TA peaks at 8.5 N.m over a 1 s, 300 us burst, below 10-15 N.m: "
        "its force (277 N, 10.3 N.m at full activation) is inside the range, but the fatigue "
        "the calibration needs for the paper's 0.5 plateaus (tau_fat 1.04 s) and its slower "
        "activation (omega_n 9.97 rad/s) fatigue the muscle while its torque rises"),
}
"""What the calibrated set does not make plausible, with the numbers (strict xfails: a new
calibration that fixes one turns it into a failure to revisit)."""


@pytest.fixture(params=SETS)
def plant(request) -> dict[str, dict[str, float]]:
    """``{component: values}`` of one built-in set's plant; a known finding of paper-fit
    (:data:`PAPER_FIT_FINDINGS`) marks the test a strict xfail."""
    reason = PAPER_FIT_FINDINGS.get(request.node.originalname)
    if request.param == "paper-fit" and reason:
        request.applymarker(pytest.mark.xfail(strict=True, reason=reason))
    params = load_parameter_set(request.param)
    return {c: params.values(c) for c in ("muscle", "pam_valve", "ankle")}


def _check(plant):
    return check_pam_size(pam_overrides=plant["pam_valve"], ankle_overrides=plant["ankle"])


def _normative_swing_range() -> tuple[float, float]:
    """Lowest and highest mean normative ankle angle [rad] in swing (Schwartz 2008)."""
    gait = defaults(GAIT)
    fraction, angle = normative_curve()
    swing = angle[fraction >= gait["t_swing"] / gait["cycle_period"]]
    return float(swing.min()), float(swing.max())


# ------------------------------------------------------------------------ knee-flexed passive law
@pytest.mark.parametrize("ops", [MATH, NUMPY], ids=["floats", "numpy"])
def test_knee_extended_reading_is_exactly_the_old_law(ops):
    """``knee_flexion = 0`` is the knee-extended law ``exp(a1 - b1 θ) - exp(a2 + b2 θ) + c``,
    to the last bit (evaluated with the same backend's ``exp``)."""
    p = make_params(ANKLE, KNEE_EXTENDED)
    for theta in (float(th) for th in ANGLES):
        old = (ops.exp(p.passive_a1 - p.passive_b1 * theta)
               - ops.exp(p.passive_a2 + p.passive_b2 * theta) + p.passive_c)
        assert ankle.passive_moment(theta, p, ops) == old


def test_knee_terms_are_riener_edrich_in_the_dorsiflexion_positive_convention():
    """The law equals minus Riener & Edrich's plantarflexion-positive form, degrees in, with
    the table's coefficients: ``exp(a2 - b2 α - k2 φK) - exp(a1 + b1 α + k1 φK) - c`` at
    ``α = -θ`` (the knee term of the dorsiflexion-resisting exponent keeps its sign)."""
    p = make_params(ANKLE)
    deg = math.pi / 180.0
    knee = p.knee_flexion / deg
    for theta in ANGLES:
        alpha = -theta / deg
        published = (math.exp(p.passive_a2 - p.passive_b2 * deg * alpha - p.passive_k2 * deg * knee)
                     - math.exp(p.passive_a1 + p.passive_b1 * deg * alpha
                                + p.passive_k1 * deg * knee)
                     - p.passive_c)
        assert ankle.passive_moment(float(theta), p, MATH) == pytest.approx(-published, rel=1e-12)


def test_knee_flexion_slackens_the_dorsiflexion_resisting_term():
    """Flexing the knee slackens the gastrocnemius: at every angle the passive moment becomes
    less plantarflexing (it rises), and more so across the §4.1 band the more the foot is
    dorsiflexed, where the stretched gastrocnemius resists."""
    extended = make_params(ANKLE, KNEE_EXTENDED)
    flexed = make_params(ANKLE)
    assert flexed.knee_flexion > 0.0

    def gain(theta):
        return (ankle.passive_moment(float(theta), flexed, MATH)
                - ankle.passive_moment(float(theta), extended, MATH))

    assert all(gain(theta) > 0.0 for theta in ANGLES)
    band = np.linspace(BAND_LOW, BAND_HIGH, 21)
    assert np.all(np.diff([gain(theta) for theta in band]) > 0.0)


# ---------------------------------------------------------------------------- the §4.1 sizing
def test_resting_angle_in_swing_is_physiological(plant):
    """At 0 kPa (no FES, no ground) the foot hangs where passive moment and gravity balance.

    * above the lowest normative swing angle: a relaxed foot in mid-swing (knee flexed) does not
      hang lower than the plantarflexion a healthy ankle passes through at toe-off; the
      knee-extended reading hangs far below it, which is why it is not the default;
    * at or below the band's lower edge, so that every angle of the §4.1 band is an
      equilibrium for some pressure (the band is reachable, docstring of ``statics``);
    * below the trigger angle, so that the foot of §4.4's triggered experiment falls to the
      threshold between cycles and the next cycle starts.
    """
    lowest, _ = _normative_swing_range()
    resting = _check(plant).theta_unassisted
    assert lowest < resting <= BAND_LOW, math.degrees(resting)
    assert resting < defaults(GAIT)["trigger_angle"]
    extended = {**plant["ankle"], **KNEE_EXTENDED}
    assert check_pam_size(pam_overrides=plant["pam_valve"],
                          ankle_overrides=extended).theta_unassisted < lowest


def test_full_pressure_holds_the_foot_at_the_top_of_the_band():
    """§4.1: -15 < θ < 5 for 0 < p < 600 kPa. Full pressure lifts the foot to the band's top,
    no further: above it (the band reachable) by less than 0.05 deg (not beyond +5°, to the
    resolution of the 0.1° theta0 default), and the normative swing peak is within reach."""
    check = check_pam_size()
    assert check.satisfied, check.describe()
    assert BAND_HIGH <= check.theta_full <= BAND_HIGH + math.radians(0.05), check.describe()
    assert check.theta_full >= _normative_swing_range()[1]
    assert P_MAX == PRESSURE_LIMITS_PA[1]


def test_full_pressure_reaches_the_top_of_the_band(plant):
    """§4.1 under either set: the whole band is reachable (statics' reading) and so is the
    normative swing peak."""
    check = _check(plant)
    assert check.satisfied, check.describe()
    assert check.theta_full >= _normative_swing_range()[1], check.describe()


def test_the_papers_radius_is_what_the_section_4_1_calculation_gives():
    """'l0 and r0 were calculated to satisfy' the band: with our geometry the smallest radius
    that does is the paper's 4.5 mm (within 0.5 %), not a much smaller one."""
    r0 = defaults(PAM_VALVE)["r0"]
    assert minimal_pam_radius() == pytest.approx(r0, rel=5e-3)


# ------------------------------------------------------------------------------------ valves
def _crossing_time(duties: list[float], start_gauge: float, target_gauge: float,
                   theta: float, pam: dict | None = None) -> float:
    """Time [s] for the PAM pressure to go from one gauge pressure to another with the valve
    duties held and the ankle (hence the PAM's length) still."""
    p = make_params(PAM_VALVE, pam)

    def rhs(t, x):
        return PAM_VALVE_SUBSYSTEM.derivatives(x, [*duties, theta, 0.0], p, MATH)

    def reached(t, x):
        return x[0] - (p.p_atm + target_gauge)

    reached.terminal = True
    sol = solve_ivp(rhs, (0.0, 5.0), [p.p_atm + start_gauge], rtol=1e-10, atol=1e-6,
                    events=reached)
    assert sol.success and sol.t_events[0].size == 1, sol.message
    return float(sol.t_events[0][0])


FILL_RANGE_S = (0.2, 0.4)
"""Fill time 0 -> 90 % of 600 kPa: 'roughly 0.3 s' (issue 11), within the tens to a few
hundred ms of a tubing-limited PAM (PARAMETERS.md) and slower than the 0.1 s of the old
valves, which a PAM, 'limited in terms of speed of actuation' (paper §1), does not reach."""


def test_fill_time_is_that_of_a_slow_pam(plant):
    """Inflate valve fully open at the PAM's length with the foot hanging in swing."""
    swing_length = _check(plant).theta_unassisted
    fill = _crossing_time([1.0, 0.0], 0.0, 0.9 * P_MAX, swing_length, plant["pam_valve"])
    assert FILL_RANGE_S[0] <= fill <= FILL_RANGE_S[1], fill
    # ... and still shorter than a swing, so that a PAM inflated at toe-off helps in it.
    gait = defaults(GAIT)
    assert fill < gait["cycle_period"] - gait["t_swing"]


@pytest.mark.parametrize("law", [0.0, 1.0], ids=["linear", "square-root"])
def test_exhaust_is_of_the_order_of_the_fill(law, plant):
    """Exhaust valve fully open, 600 kPa -> 10 %: within a factor 2 of the fill time, under
    either exhaust law of eq. (8)."""
    p = make_params(PAM_VALVE, plant["pam_valve"])
    theta = _check(plant).theta_unassisted
    fill = _crossing_time([1.0, 0.0], 0.0, 0.9 * P_MAX, theta, plant["pam_valve"])
    exhausting = make_params(PAM_VALVE, {**plant["pam_valve"], "exhaust_law": law})

    def rhs(t, x):
        return PAM_VALVE_SUBSYSTEM.derivatives(x, [0.0, 1.0, theta, 0.0], exhausting, MATH)

    def reached(t, x):
        return x[0] - (p.p_atm + 0.1 * P_MAX)

    reached.terminal = True
    sol = solve_ivp(rhs, (0.0, 5.0), [p.p_atm + P_MAX], rtol=1e-10, atol=1e-6, events=reached)
    exhaust = float(sol.t_events[0][0])
    assert 0.5 * fill <= exhaust <= 2.0 * fill, (exhaust, fill)


# ------------------------------------------------------------------------------------ FES
FES_TORQUE_RANGE = (10.0, 15.0)
"""Peak dorsiflexion torque of surface FES [N.m] (PARAMETERS.md [assumed])."""


def test_peak_fes_torque_is_that_of_surface_stimulation(plant):
    """The largest pulse width from a rested muscle, held for 1 s (fatigue then only lowers
    the torque): the peak torque over the ankle's range is 10-15 N.m."""
    p = make_params(MUSCLE, plant["muscle"])
    u_max = PULSE_WIDTH_LIMITS_US[1]

    def rhs(t, x):
        return MUSCLE_SUBSYSTEM.derivatives(x, [u_max, 0.0, 0.0], p, MATH)

    sol = solve_ivp(rhs, (0.0, 1.0), MUSCLE_SUBSYSTEM.initial_state(p), rtol=1e-10,
                    atol=1e-12, max_step=1e-3)
    peak = max(MUSCLE_SUBSYSTEM.output(list(x), [u_max, float(theta), 0.0], p, MATH)[0]
               for x in sol.y.T for theta in ANGLES[::25])
    assert FES_TORQUE_RANGE[0] <= peak <= FES_TORQUE_RANGE[1], peak
