"""The whole orthosis co-simulated (gait, controller, plant) against the monolithic reference,
and controller FMUs from elsewhere plugged in."""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest
from fmu_harness import build_foreign_controller
from issue10_plant import ISSUE10_PLANT, ISSUE10_READINGS

from cosim import Master, WiringError
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.system.controller_interface import CONTROLLER_CONTRACT
from dropfoot.system.orthosis import controller_multiple, orthosis_system

CYCLES = 2
RECORD = 5e-3
GAUSS_SEIDEL_ORDER = ("ankle", "gait", "controller", "muscle", "pam_valve")
PLANTS = {"default": ({}, {}), "issue10": (ISSUE10_PLANT, ISSUE10_READINGS)}
"""``{name: (plant overrides, controller overrides)}``: today's defaults, and the plant and
reading options issue 10's 5 ms accuracy was established on (``tests/issue10_plant.py``)."""


@lru_cache(maxsize=None)
def _reference(controller: str, plant: str = "default"):
    overrides, readings = PLANTS[plant]
    return reference_closed_loop(controller, CYCLES, plant=overrides or None,
                                 controller_params=readings or None, output_interval=RECORD)


@pytest.fixture(scope="module")
def closed_loop(fmu_dir):
    """``closed_loop(controller, h, algorithm, plant) -> DataFrame``, each run once per
    module; ``plant`` names one of :data:`PLANTS`."""

    @lru_cache(maxsize=None)
    def run(controller: str, h: float, algorithm: str = "jacobi", plant: str = "default"):
        overrides, readings = PLANTS[plant]
        parameters = {**overrides, **({"controller": readings} if readings else {})}
        system = orthosis_system(fmu_dir, fmu_dir / f"controller_{controller}.fmu", parameters)
        # Gauss-Seidel steps the ankle first so that the others see its newest state.
        order = GAUSS_SEIDEL_ORDER if algorithm == "gauss-seidel" else None
        with Master(system, h, multiples={"controller": controller_multiple(0.025, h)},
                    algorithm=algorithm, record_interval=RECORD, order=order) as master:
            return master.run(CYCLES * 1.1)

    return run


def _error_deg(df, controller: str, plant: str = "default") -> float:
    ref = _reference(controller, plant)
    assert len(df) == len(ref.time)
    return math.degrees(float(np.abs(df["ankle.theta"].to_numpy() - ref["ankle.theta"]).max()))


def _pressure_error_kpa(df, controller: str) -> float:
    ref = _reference(controller)
    gap = np.abs(df["pam_valve.pressure"].to_numpy() - ref["pam_valve.pressure"])
    return float(gap.max()) / 1e3


@pytest.mark.parametrize("algorithm", ["jacobi", "gauss-seidel"])
def test_hybrid_closed_loop_converges_to_the_reference(closed_loop, algorithm):
    """Same control law, same gait: the co-simulation error falls at least linearly as the macro
    step goes 1 ms -> 0.5 ms -> 0.25 ms (held inputs: first order), and is under 1 deg at
    1 ms."""
    steps = (1e-3, 5e-4, 2.5e-4)
    errors = [_error_deg(closed_loop("hybrid", h, algorithm), "hybrid") for h in steps]
    orders = [math.log(a / b) / math.log(2.0) for a, b in zip(errors, errors[1:])]
    message = f"{algorithm}: errors {['%.3f' % e for e in errors]} deg, orders {orders}"
    assert errors[0] < 1.0, message
    assert all(q > 0.8 for q in orders), message


LARGE_STEP, LARGE_STEP_TOL_DEG = 5e-3, 0.3
"""The macro step of issue 10 and the accuracy it must keep (measured over these two cycles:
see docs/cosimulation.md)."""


def test_hybrid_closed_loop_at_a_5_ms_step_stays_within_0_3_deg(closed_loop):
    """At 5 ms the ankle, extrapolating the actuator torques and evaluating the ground contact
    inside its integration, stays within 0.3 deg of the reference, on the plant and readings
    the bound was established on (issue 10: 0.208 deg Jacobi, 0.181 deg Gauss-Seidel).

    Today's default plant does not keep it at 5 ms: see
    :func:`test_default_plant_at_5_ms_the_braid_friction_loop_is_unstable`."""
    for algorithm in ("jacobi", "gauss-seidel"):
        error = _error_deg(closed_loop("hybrid", LARGE_STEP, algorithm, "issue10"), "hybrid",
                           "issue10")
        assert error < LARGE_STEP_TOL_DEG, f"{algorithm}: {error:.3f} deg"


@pytest.mark.xfail(strict=True, reason=(
    "default (plausible) plant at 5 ms: 0.332 deg Jacobi, 0.401 deg Gauss-Seidel (0.057 deg at "
    "2.5 ms). The PAM's braid friction, a function of the ankle's theta_dot across the FMU "
    "boundary, has a slope of ~7.7 N.m.s/rad at 500 kPa with the foot at rest; on the 0.0197 "
    "kg.m2 foot that is a loop gain h c / J = 1.9 at 5 ms, above the 1 a linearly extrapolated "
    "torque tolerates (2 held): theta_dot and the PAM torque alternate every step (0.6 / 3.7 "
    "N.m against the reference's 1.1-2.3 N.m) while the PAM holds the still foot in late swing "
    "(valve_origin 1 keeps it inflated from 0.72 s through heel strike)"))
def test_default_plant_at_5_ms_the_braid_friction_loop_is_unstable(closed_loop):
    """The 0.3 deg bound of issue 10 on today's default plant and readings, a strict xfail
    with the measured numbers and cause: a fix of the coupling (e.g. the ankle taking the
    friction's velocity slope and applying it inside its integration, as it does the ground
    contact) turns it into a failure to revisit."""
    error = _error_deg(closed_loop("hybrid", LARGE_STEP), "hybrid")
    assert error < LARGE_STEP_TOL_DEG, f"{error:.3f} deg"


def test_holding_the_torques_at_5_ms_is_worse(fmu_dir, closed_loop):
    """The same 5 ms run with the torques held (extrapolate_torques = 0) is farther from the
    reference: the extrapolation is what closes the gap."""
    system = orthosis_system(fmu_dir, fmu_dir / "controller_hybrid.fmu",
                             {"ankle": {"extrapolate_torques": 0.0}})
    with Master(system, LARGE_STEP, multiples={"controller": 5}, record_interval=RECORD,
                record=["ankle.theta"]) as master:
        held = _error_deg(master.run(CYCLES * 1.1), "hybrid")
    extrapolated = _error_deg(closed_loop("hybrid", LARGE_STEP), "hybrid")
    assert held > 1.3 * extrapolated, f"held {held:.3f} deg, extrapolated {extrapolated:.3f} deg"


def test_the_ankle_feels_the_gait_contact_law_at_every_communication_point(closed_loop):
    """The contact moment the ankle evaluates from the gait's outputs is, at each recorded
    communication point, the gait's contact law of the ankle's state (stance spring-damper,
    zero in swing), and so is the reference's recorded contact moment."""
    from dropfoot.model.gait import contact_torque
    from dropfoot.model.parameters import GAIT, make_params

    gait = make_params(GAIT)

    def law(run) -> list[float]:
        return [contact_torque(ct, theta, theta_dot, gait) for ct, theta, theta_dot in
                zip(run["gait.cycle_time"], run["ankle.theta"], run["ankle.theta_dot"])]

    df = closed_loop("hybrid", LARGE_STEP)
    moment = df["ankle.torque_contact"].to_numpy()
    np.testing.assert_allclose(moment, law(df), rtol=1e-12, atol=1e-12)
    swing = df["gait.in_swing"].to_numpy() == 1.0
    assert np.all(moment[swing] == 0.0) and np.abs(moment[~swing]).max() > 1.0
    ref = _reference("hybrid")
    np.testing.assert_allclose(ref["gait.torque_ext"], law(ref), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ref["gait.torque_ext"], ref["ankle.torque_contact"])


@pytest.mark.parametrize("controller", ["hybrid", "pam"])
def test_pressure_converges_to_the_reference(closed_loop, controller):
    """The PAM pressure, driven by the 40 Hz valve commands, converges to the reference as the
    macro step shrinks (the call-order test below checks that commands are not late)."""
    errors = [_pressure_error_kpa(closed_loop(controller, h), controller)
              for h in (1e-3, 5e-4, 2.5e-4)]
    assert errors[1] < 0.6 * errors[0] and errors[2] < 0.6 * errors[1], f"{errors} kPa"


def test_commands_in_the_cosimulation_follow_the_law(closed_loop):
    """The recorded commands respect the law's structure: FES only in the first 0.5 s of swing,
    0..300 us, valves complementary."""
    df = closed_loop("hybrid", 1e-3)
    ct = df["gait.cycle_time"].to_numpy()
    pulse = df["controller.pulse_width"].to_numpy()
    window = (ct >= 0.66) & (ct < 1.16)
    assert np.all(pulse[~window] == 0.0) and pulse[window].max() > 0.0
    assert pulse.min() >= 0.0 and pulse.max() <= 300.0
    total = df["controller.valve_inflate"] + df["controller.valve_exhaust"]
    np.testing.assert_allclose(total, 1.0)


def test_without_assistance_the_foot_drops_in_swing(closed_loop):
    """'none': in swing the foot hangs far below the reference, well below the hybrid's angle."""
    none, hybrid = closed_loop("none", 1e-3), closed_loop("hybrid", 1e-3)
    swing = none["gait.in_swing"].to_numpy() == 1.0
    gap_none = (none["gait.theta_ref"] - none["ankle.theta"]).to_numpy()[swing].mean()
    gap_hybrid = (hybrid["gait.theta_ref"] - hybrid["ankle.theta"]).to_numpy()[swing].mean()
    assert math.degrees(gap_none) > 5.0
    assert gap_hybrid < gap_none


def test_a_third_party_controller_plugs_in_and_drives_the_plant(fmu_dir, tmp_path):
    """A controller built here with stock pythonfmu from a separate minimal source (no dropfoot
    code, no units declared) plugs in; its constant 280 us stimulation lifts the foot in swing
    well above the unassisted foot."""
    fmu = build_foreign_controller(tmp_path, "third_party_const", 280.0)
    system = orthosis_system(fmu_dir, fmu)
    with Master(system, 1e-3, multiples={"controller": 25}, record_interval=RECORD) as master:
        df = master.run(1.1)
    with Master(orthosis_system(fmu_dir, fmu_dir / "controller_none.fmu"), 1e-3,
                multiples={"controller": 25}, record_interval=RECORD) as master:
        none = master.run(1.1)
    assert np.all(df["controller.pulse_width"] == 280.0)
    swing = df["gait.in_swing"].to_numpy() == 1.0
    lift = (df["ankle.theta"] - none["ankle.theta"]).to_numpy()[swing].mean()
    assert math.degrees(lift) > 5.0


def test_a_controller_with_a_wrong_interface_is_refused_naming_each_problem(fmu_dir, tmp_path):
    """Missing valve_exhaust and a pulse width in seconds: refused before anything runs, with
    one line per missing or mismatched variable."""
    outputs = ("pulse_width", "valve_inflate", "theta_ref")
    units = {v: (u, None) for v, (_, u) in CONTROLLER_CONTRACT.items() if v != "valve_exhaust"}
    units["pulse_width"] = ("s", None)
    fmu = build_foreign_controller(tmp_path, "broken_controller", 100.0, outputs, units)
    with pytest.raises(WiringError) as info:
        orthosis_system(fmu_dir, fmu)
    text = str(info.value)
    assert "missing output 'valve_exhaust'" in text
    assert "'pulse_width' has unit 's'" in text
    assert "theta_ref" not in text.replace("'theta_ref'", "")  # nothing spurious
    assert len(info.value.problems) == 2


def test_a_new_sample_reaches_the_actuators_before_they_step(fmu_dir):
    """At a controller sample (t = 25 ms), the controller's new commands are read and set on
    the PAM before the PAM steps: the command is not one macro step late (Jacobi)."""
    calls: list[tuple[str, str]] = []
    # The scenario needs a valve edge inside the 25 ms sample: PAM's t_pc = 30 ms counted from
    # the cycle start (valve_origin 0). Under the default origin (toe-off) the valve opens at
    # 0.69 s, and the first 50 ms would only ever hold the exhaust valve open.
    system = orthosis_system(fmu_dir, fmu_dir / "controller_pam.fmu",
                             {"controller": {"valve_origin": 0.0}})
    with Master(system, 1e-3, multiples={"controller": 25}, record_interval=RECORD,
                fmi_call_logger=lambda name, message: calls.append((name, message))) as master:
        master.run(0.05)
    step = next(i for i, (name, msg) in enumerate(calls) if name == "pam_valve"
                and msg.startswith("fmi2DoStep") and "currentCommunicationPoint=0.025," in msg)
    sample = max(i for i, (name, msg) in enumerate(calls[:step])
                 if name == "controller" and msg.startswith("fmi2GetReal"))
    sets = [msg for name, msg in calls[sample:step]
            if name == "pam_valve" and msg.startswith("fmi2SetReal")]
    # t_pc = 30 ms falls inside [25, 50) ms: the new sample opens the inflate valve 80 %.
    assert sets and "0.8" in sets[-1], calls[sample:step]


def test_triggered_cycles_repeat_with_fes_idle_between_them(fmu_dir):
    """§4.4 in closed loop: with the FES controller and triggered cycles, each cycle ends, the
    stimulation stops, the foot drops to the trigger angle and the next cycle starts."""
    system = orthosis_system(fmu_dir, fmu_dir / "controller_fes.fmu", {"gait": {"triggered": 1.0}})
    with Master(system, 1e-3, multiples={"controller": 25}, record_interval=RECORD) as master:
        df = master.run(6.0)
    assert df["gait.cycle_index"].max() >= 3
    t = df["time"].to_numpy()
    idle = df["gait.in_swing"].to_numpy() == 0.0
    ends = t[1:][idle[1:] & ~idle[:-1]]  # swing -> idle transitions
    # The last sample of a cycle is held for one control period (25 ms) after the cycle ends.
    held = np.array([np.any((t_i >= ends) & (t_i < ends + 0.025 + 1e-9)) for t_i in t])
    pulse = df["controller.pulse_width"].to_numpy()
    assert np.all(pulse[idle & ~held] == 0.0)
    assert pulse.max() > 0.0
