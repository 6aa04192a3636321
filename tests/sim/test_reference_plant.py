"""The monolithic reference simulator of the coupled plant (dropfoot.sim.reference.simulate_plant).

Steady states are compared with the static balance of dropfoot.model.statics and with closed forms of
the equations, not with numbers taken from earlier runs.

Tolerances of the runs: the default rtol = atol = 1e-10 makes the multi-second runs below take
several seconds each (LSODA has to resolve the stiff PAM/ankle coupling to 1e-10), which would
put this file over its time budget. rtol = atol = 1e-8 is still far tighter than every assertion
here (the loosest compares angles to 1e-2 deg), and output_interval 0.01-0.05 s only thins the
returned samples; it does not change the solution at the sample times.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dropfoot.model.backend import MATH
from dropfoot.model.equations import ankle, muscle, pam
from dropfoot.model.parameters import ParameterError
from dropfoot.model.statics import pam_static_torque, static_equilibrium
from dropfoot.sim.reference import PlantControl, plant_params, simulate_plant

TOL = dict(rtol=1e-8, atol=1e-8)


@pytest.fixture(scope="module")
def params():
    return plant_params()


def hold(command: PlantControl):
    return lambda t, signals: command


def balance(theta: float, p_ankle) -> float:
    return ankle.passive_moment(theta, p_ankle, MATH) + ankle.gravity_moment(theta, p_ankle, MATH)


# ------------------------------------------------------------------------------ steady states
@pytest.fixture(scope="module")
def inflated(params):
    # 15 s: with the inflate valve open the foot creeps the last hundredths of a degree slowly,
    # braked by the (tanh-regularised, hence viscous-like) braid friction at 600 kPa.
    return simulate_plant(15.0, hold(PlantControl(valve_inflate=1.0)), output_interval=0.05,
                          **TOL)


def test_inflate_valve_open_settles_at_static_equilibrium_with_full_pressure(inflated, params):
    pp, pa = params["pam_valve"], params["ankle"]
    assert inflated["pam_valve.pressure"][-1] == pytest.approx(pp.p_supply, rel=1e-6)
    expected = static_equilibrium(pa, lambda th: pam_static_torque(th, pp.p_supply, pp))
    assert math.degrees(inflated["ankle.theta"][-1] - expected) == pytest.approx(0.0, abs=1e-2)
    assert abs(inflated["ankle.theta_dot"][-1]) < 1e-3
    # No stimulation: no FES torque and no fatigue.
    assert np.all(inflated["muscle.torque"] == pytest.approx(0.0, abs=1e-12))
    assert np.all(inflated["muscle.fitness"] == 1.0)


def test_pressure_never_exceeds_supply_while_inflating(inflated, params):
    p = inflated["pam_valve.pressure"]
    supply = params["pam_valve"].p_supply
    assert p.min() >= -1e-6 * supply and p.max() <= supply * (1 + 1e-6)
    assert np.all(np.diff(p) >= -1e-6 * supply), "pressure fell with the inflate valve open"


def test_vented_pam_without_fes_drops_the_foot_to_the_unassisted_equilibrium(params):
    """Nothing applied (exhaust open so the PAM holds no air): drop foot, theta_eq(p = 0)."""
    r = simulate_plant(10.0, hold(PlantControl(valve_exhaust=1.0)), output_interval=0.05, **TOL)
    expected = static_equilibrium(params["ankle"])
    assert r["ankle.theta"][-1] == pytest.approx(expected, abs=1e-6)
    assert r["pam_valve.pressure"][-1] == pytest.approx(0.0, abs=1.0)
    assert expected < math.radians(-15.0)  # the drop-foot patient hangs below the band


def test_sealed_pam_without_fes_compresses_adiabatically_and_balances(params):
    """Nothing applied at all (both valves closed): the falling foot stretches the PAM and
    compresses the trapped air, p V^gamma = const (eq. 7 without flow), and the ankle comes to
    rest where that pressure's PAM torque balances passive + gravity."""
    pp, pa = params["pam_valve"], params["ankle"]
    r = simulate_plant(10.0, hold(PlantControl()), output_interval=0.05, **TOL)
    theta = r["ankle.theta"]
    p_abs = r["pam_valve.pressure"] + pp.p_atm
    volume = pp.v0 + pp.v1 * pp.l0 * np.array([pam.strain(th, pp, MATH) for th in theta])
    invariant = p_abs * volume ** pp.gamma_air
    assert invariant == pytest.approx(np.full_like(invariant, invariant[0]), rel=1e-6)
    assert theta[-1] < theta[0]  # the foot dropped
    p_end = r["pam_valve.pressure"][-1]
    assert p_end > 0.0
    assert theta[-1] == pytest.approx(
        static_equilibrium(pa, lambda th: pam_static_torque(th, p_end, pp)), abs=1e-5)
    assert theta[-1] > static_equilibrium(pa)  # the trapped air holds the foot up a little


@pytest.fixture(scope="module")
def stimulated():
    # Exhaust open so that the PAM holds no air and the FES torque alone lifts the foot.
    return simulate_plant(6.0, hold(PlantControl(pulse_width=300.0, valve_exhaust=1.0)),
                          output_interval=0.02, **TOL)


def test_constant_stimulation_fes_torque_tracks_fatigued_recruitment(stimulated, params):
    pm = params["muscle"]
    w = muscle.recruitment(300.0, pm, MATH)
    assert w == 1.0  # 300 us is above saturation
    fitness = stimulated["muscle.fitness"][-1]
    activation = stimulated["muscle.activation"][-1]
    # G(s) has unit DC gain; w_f = fitness * w drifts slowly (fatigue), and a second-order
    # low-pass follows a ramp with a lag of 2 zeta / omega_n times its slope.
    lag = 2.0 * pm.zeta / pm.omega_n * abs(muscle.fatigue_rate(fitness, w, pm))
    assert activation == pytest.approx(fitness * w, abs=1.5 * lag + 1e-6)
    assert stimulated["muscle.torque"][-1] == pytest.approx(
        pm.moment_arm * pm.force_max * fitness, abs=pm.moment_arm * pm.force_max * (1.5 * lag + 1e-6))


def test_constant_stimulation_ankle_balance_holds(stimulated, params):
    pa = params["ankle"]
    theta = stimulated["ankle.theta"][-1]
    theta_dot = stimulated["ankle.theta_dot"][-1]
    torque_fes = stimulated["muscle.torque"][-1]
    assert abs(stimulated["pam_valve.torque"][-1]) < 1e-6  # vented PAM
    assert theta > math.radians(5.0)  # full stimulation lifts the foot out of the drop
    residual = balance(theta, pa) + torque_fes
    assert abs(residual) < 1e-3 * torque_fes
    # What is left is the dissipation of the slow drift caused by fatigue (I theta'' ~ 0).
    assert residual + ankle.dissipative_moment(theta_dot, pa, MATH) == pytest.approx(0.0, abs=1e-4)


def test_fitness_follows_closed_form_of_eq1_and_stays_in_range(stimulated, params):
    pm = params["muscle"]
    f = stimulated["muscle.fitness"]
    assert np.all(f > pm.f_min) and np.all(f <= 1.0)
    assert np.all(np.diff(f) <= 0.0)  # constant stimulation only fatigues
    # Constant w from t = 0: eq. (1) is linear in f, f = f_ss + (1 - f_ss) exp(-(a + b) t).
    w = muscle.recruitment(300.0, pm, MATH)
    rate = pm.lambda_f * w / pm.tau_fat + (1.0 - pm.lambda_f * w) / pm.tau_rec
    f_ss = muscle.fatigue_steady_state(w, pm)
    assert f == pytest.approx(f_ss + (pm.fitness_start - f_ss) * np.exp(-rate * stimulated.time),
                              abs=1e-6)


# ------------------------------------------------------------------------- control sampling
PERIOD = 0.05
PATTERN = (
    PlantControl(valve_inflate=1.0, pulse_width=300.0),
    PlantControl(torque_ext=-8.0),
    PlantControl(valve_exhaust=1.0, pulse_width=300.0),
    PlantControl(pulse_width=150.0, torque_ext=3.0),
)


def command_at(t: float) -> PlantControl:
    """Piecewise-constant in time, switching at k * PERIOD (right-continuous)."""
    return PATTERN[int(math.floor(t / PERIOD + 1e-9)) % len(PATTERN)]


@pytest.mark.parametrize("output_interval", [0.05, 0.025, 0.01])
def test_sampled_control_equals_piecewise_continuous_control(output_interval):
    sampled = simulate_plant(1.0, lambda t, s: command_at(t), control_period=PERIOD,
                             output_interval=output_interval, **TOL)
    continuous = simulate_plant(1.0, lambda t, s: command_at(t), control_period=None,
                                output_interval=output_interval, **TOL)
    np.testing.assert_allclose(sampled.time, continuous.time)
    assert len(sampled.time) == int(round(1.0 / output_interval)) + 1
    for name in ("ankle.theta", "ankle.theta_dot", "pam_valve.pressure", "muscle.activation",
                 "muscle.fitness", "muscle.torque", "pam_valve.torque"):
        a, b = sampled[name], continuous[name]
        assert len(a) == len(sampled.time), name
        scale = max(np.ptp(a), 1e-12)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * scale, err_msg=name)


def test_40hz_control_with_5ms_outputs_runs():
    """The stimulator's 40 Hz period with finer output samples (a multiple of it)."""
    r = simulate_plant(0.5, lambda t, s: PlantControl(pulse_width=300.0 * (int(t * 40 + 1e-9) % 2)),
                       control_period=1 / 40, output_interval=0.005, **TOL)
    assert len(r.time) == 101
    assert all(len(v) == len(r.time) for v in r.signals.values())


def test_sampled_control_law_is_called_only_on_the_control_grid():
    calls = []

    def law(t, signals):
        calls.append(t)
        return PlantControl(pulse_width=200.0 if signals["ankle.theta"] < 0.0 else 0.0)

    simulate_plant(0.5, law, control_period=0.1, output_interval=0.05, **TOL)
    assert calls
    for t in calls:
        assert abs(t / 0.1 - round(t / 0.1)) < 1e-9, t
    assert sorted(set(round(t, 9) for t in calls)) == pytest.approx(np.arange(0.0, 0.5, 0.1))


# ------------------------------------------------------------------------------- invariants
AGGRESSIVE = (  # (duration [s], command): fill, seal + push down, re-fill under load, lift ...
    (0.4, PlantControl(valve_inflate=1.0)),
    (0.3, PlantControl(torque_ext=-10.0)),
    (0.1, PlantControl(valve_inflate=1.0, torque_ext=-10.0)),
    (0.3, PlantControl(pulse_width=300.0)),
    (0.3, PlantControl(valve_exhaust=1.0)),
    (0.3, PlantControl(pulse_width=300.0, valve_exhaust=1.0)),
    (0.3, PlantControl(torque_ext=-5.0)),
    (0.3, PlantControl(pulse_width=300.0)),
)
_EDGES = np.cumsum([0.0] + [d for d, _ in AGGRESSIVE])


def aggressive(t: float, signals) -> PlantControl:
    i = int(np.searchsorted(_EDGES, t + 1e-9, side="right")) - 1
    return AGGRESSIVE[min(i, len(AGGRESSIVE) - 1)][1]


@pytest.fixture(scope="module")
def aggressive_run():
    # Edges lie on the 0.01 s output grid, so the continuous law has no jump inside a segment.
    return simulate_plant(float(_EDGES[-1]), aggressive, output_interval=0.01, **TOL)


def test_pressure_stays_within_bounds_under_aggressive_valve_pattern(aggressive_run, params):
    supply = params["pam_valve"].p_supply
    p = aggressive_run["pam_valve.pressure"]
    theta = aggressive_run["ankle.theta"]
    # The run must really exercise both bounds while the ankle moves.
    assert np.ptp(np.degrees(theta)) > 20.0
    assert p.max() > 0.999 * supply
    assert p.min() < 1e-3 * supply
    assert p.min() >= -1e-6 * supply
    assert p.max() <= supply * (1.0 + 1e-6)


def test_sealed_full_pam_pushed_down_is_held_at_supply_by_relief(aggressive_run, params):
    """While sealed at p_supply and stretched by the external torque the gas would be compressed
    above the supply; the relief keeps it at p_supply."""
    supply = params["pam_valve"].p_supply
    t = aggressive_run.time
    window = (t > _EDGES[1] + 0.02) & (t <= _EDGES[2])
    theta = aggressive_run["ankle.theta"]
    assert theta[window].min() < theta[t <= _EDGES[1]][-1] - math.radians(5)  # PAM stretched
    assert np.all(aggressive_run["pam_valve.pressure"][window] <= supply * (1 + 1e-6))


def test_fitness_stays_in_range_under_aggressive_pattern(aggressive_run, params):
    f = aggressive_run["muscle.fitness"]
    assert np.all(f > params["muscle"].f_min) and np.all(f <= 1.0)
    assert f.min() < 1.0  # stimulation did fatigue the muscle


# ------------------------------------------------------------------------------ plant_params
def test_plant_params_defaults_have_all_subsystems():
    p = plant_params()
    assert set(p) == {"muscle", "pam_valve", "ankle"}
    assert plant_params({"pam_valve": {"r0": 6e-3}})["pam_valve"].r0 == 6e-3


def test_plant_params_rejects_unknown_subsystem():
    with pytest.raises(KeyError, match="bogus"):
        plant_params({"bogus": {"r0": 1e-3}})


def test_plant_params_rejects_unknown_parameter_naming_it():
    with pytest.raises(ParameterError, match="nope"):
        plant_params({"muscle": {"nope": 1.0}})


@pytest.mark.parametrize("subsystem, name, value", [
    ("pam_valve", "r0", -1.0),
    ("pam_valve", "p_supply", 900e3),
    ("muscle", "f_min", 1.0),
    ("muscle", "tau_fat", 0.0),
    ("ankle", "inertia", 0.0),
    ("ankle", "damping", float("nan")),
])
def test_plant_params_rejects_out_of_range_values_naming_them(subsystem, name, value):
    with pytest.raises(ParameterError) as exc:
        plant_params({subsystem: {name: value}})
    assert f"'{name}'" in str(exc.value)
    assert "allowed" in str(exc.value)


def test_plant_params_lists_every_problem():
    with pytest.raises(ParameterError) as exc:
        plant_params({"pam_valve": {"r0": -1.0, "l0": 0.0}})
    assert len(exc.value.problems) == 2
    assert "'r0'" in str(exc.value) and "'l0'" in str(exc.value)


@pytest.mark.parametrize("subsystem, values, named", [
    ("pam_valve", {"pressure_start": 700e3}, "pressure_start"),
    ("pam_valve", {"f_s": 0.01, "f_k": 0.02}, "f_s"),
    ("muscle", {"u_threshold": 100.0, "u_saturation": 105.0}, "u_saturation"),
])
def test_plant_params_rejects_what_the_fmus_reject(subsystem, values, named):
    """Each value is in its own range but the combination is not allowed (the FMU refuses it in
    exit_initialization_mode via Subsystem.consistency); the reference must not simulate it."""
    with pytest.raises(ParameterError, match=named):
        plant_params({subsystem: values})
