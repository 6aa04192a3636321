"""The compiled closed-loop engine against the scipy reference, its cache and its fallback.

Tolerances (2 cycles, default substep 0.625 ms, reference LSODA at rtol = atol = 1e-8):

* largest |Δθ| ≤ 0.01° and mean J within 1e-5 relative, for every controller. Measured: Δθ
  1.3e-3° (hybrid, pam), 8e-5 to 2e-4° (fes, none); J 4.4e-6 relative on hybrid. The FES-only
  controller is bang-bang-like (the PID saturates at 0/300 µs), but the commands are sampled
  from the state at the 25 ms instants, which both engines reach within 1e-4°, so no sample
  switches and the same bound holds for it.
* fallback (casadi's evaluator) against the compiled C: 1e-12 (same graph, same IEEE double
  operations; only the C compiler's contraction/ordering may differ).
"""
from __future__ import annotations

import os

import numpy as np
import pytest

from dropfoot.model import codegen
from dropfoot.sim import generated
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.compiled import run_compiled, schedule
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import cycle_metrics
from dropfoot.system.scenario import Scenario

THETA_TOL_DEG = 0.01
J_RTOL = 1e-5
FALLBACK_TOL = 1e-12
OFF_GRID_GAIT = {"t_swing": 0.6613, "cycle_period": 1.1037}
"""Toe-off and cycle ends off the 5 ms output and 25 ms control grids."""


@pytest.fixture(scope="module", autouse=True)
def private_cache(tmp_path_factory):
    """Compile into a fresh cache directory (and forget the libraries loaded before)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DROPFOOT_CACHE", str(tmp_path_factory.mktemp("compiled")))
        generated.clear_caches()
        yield
    generated.clear_caches()


def _mean_j(result, scenario):
    return float(cycle_metrics(reference_table(result), scenario.gait)["J"].mean())


def _compare(scenario):
    got = run_compiled(scenario)
    ref = reference_closed_loop(scenario.controller, scenario.cycles,
                                plant=scenario.plant() or None,
                                gait=scenario.component("gait") or None,
                                controller_params=scenario.component("controller"))
    assert set(got.signals) == set(ref.signals)
    np.testing.assert_allclose(got.time, ref.time, rtol=0, atol=1e-12)
    d_theta = np.degrees(np.max(np.abs(got["ankle.theta"] - ref["ankle.theta"])))
    j_got, j_ref = _mean_j(got, scenario), _mean_j(ref, scenario)
    assert d_theta <= THETA_TOL_DEG, f"|dtheta| = {d_theta:.3g} deg"
    assert abs(j_got - j_ref) <= J_RTOL * abs(j_ref), f"J {j_got!r} vs reference {j_ref!r}"
    # the gait and command columns are the reference's
    for name in ("gait.cycle_index", "gait.in_swing", "gait.theta_ref"):
        np.testing.assert_allclose(got[name], ref[name], rtol=0, atol=1e-12, err_msg=name)
    return got, ref


@pytest.mark.parametrize("controller", ["hybrid", "fes", "pam", "none"])
def test_matches_reference(controller):
    """Every controller over 2 cycles: Δθ and J as the scipy reference."""
    got, _ = _compare(Scenario(controller, cycles=2))
    if controller in ("hybrid", "fes"):
        assert got["control.pulse_width"].max() > 0.0  # the FES path is exercised
    if controller in ("hybrid", "pam"):
        assert got["control.valve_inflate"].max() > 0.0


def test_readings_match_reference():
    """The per-sample PID and the toe-off valve origin (an inflation wrapping into the next
    stance) compile into the loop as the reference runs them."""
    got, _ = _compare(Scenario("hybrid", {"controller": {"pid_form": 1.0, "valve_origin": 1.0}},
                               cycles=2))
    assert got["control.pulse_width"].max() > 0.0
    stance = got["gait.in_swing"] == 0.0
    assert got["control.valve_inflate"][stance].max() == 1.0  # the wrapped part of the window


def _pressure_kpa(result, time: float) -> float:
    return float(np.interp(time, result.time, result["pam_valve.pressure"])) / 1e3


@pytest.mark.parametrize("origin", [0.0, 1.0])
def test_valve_origins_give_the_documented_pressures(origin):
    """Table 5's t_pc = 0, t_pr = 0.4 over the second of two cycles: > 500 kPa 0.35 s after
    the inflation starts from either origin (the valves fill 0 -> 90 % in ~0.3 s); from the
    cycle start the PAM is full at mid-stance, from toe-off it is venting there (below 10 % of
    the supply, its exhaust opened 0.37 s before) and exhausted (< 1 kPa) 0.1 s before the
    next toe-off."""
    period, t_swing = 1.1, 0.66
    result = run_compiled(Scenario("pam", {"controller": {"t_pc": 0.0, "t_pr": 0.4,
                                                          "valve_origin": origin}}, cycles=2))
    inflation = period + origin * t_swing
    assert _pressure_kpa(result, inflation + 0.35) > 500.0
    mid_stance = _pressure_kpa(result, period + t_swing / 2)
    if origin:
        assert mid_stance < 60.0
        assert _pressure_kpa(result, period + t_swing - 0.1) < 1.0
    else:
        assert mid_stance > 500.0


def test_changed_patient_without_rebuild(monkeypatch):
    """Plant parameters are inputs of the compiled function: a different patient reuses the
    library on disk (compiling again would fail here) and still matches the reference."""
    run_compiled(Scenario("hybrid", cycles=1))  # the library of the hybrid loop exists
    generated.clear_caches()

    def no_compile(*args, **kwargs):
        raise AssertionError("the closed loop was compiled again")

    monkeypatch.setattr(codegen, "compile_library", no_compile)
    patient = Scenario("hybrid", {"muscle": {"tau_fat": 8.0, "tau_rec": 20.0},
                                  "ankle": {"inertia": 0.03, "damping": 1.2},
                                  "gait": {"contact_stiffness": 150.0}}, cycles=2)
    got, _ = _compare(patient)
    default = run_compiled(Scenario("hybrid", cycles=2))
    assert np.max(np.abs(got["ankle.theta"] - default["ankle.theta"])) > 1e-3  # it is different


def test_events_off_the_grid():
    """Toe-off and cycle ends between grid points (split there) still match the reference."""
    _compare(Scenario("hybrid", {"gait": OFF_GRID_GAIT}, cycles=2))


def test_fallback_without_compiler_gives_the_same_numbers(monkeypatch):
    """No C compiler: casadi's own evaluator of the loop's casadi graph gives the native
    loop's numbers to 1e-12 (the same operations; only the C compiler's ordering may differ)."""
    scenario = Scenario("hybrid", {"gait": OFF_GRID_GAIT}, cycles=1)
    compiled = run_compiled(scenario)
    m = schedule(1.0, 1.1037, 0.6613, 0.025, 6.25e-4, 5e-3).steps_per_sample
    assert generated.compiled_closed_loop("hybrid", m).compiled
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        fallback = run_compiled(scenario)
    assert not generated.compiled_closed_loop("hybrid", m).compiled
    for name in compiled.signals:
        np.testing.assert_allclose(fallback[name], compiled[name], rtol=FALLBACK_TOL,
                                   atol=FALLBACK_TOL * max(1.0, np.max(np.abs(compiled[name]))),
                                   err_msg=name)


def test_cache_key_follows_the_generated_code(monkeypatch):
    """The library is named by the hash of its code: another controller, a changed plant
    equation or a changed control law is a different key (and file); the same code the same."""
    a = generated.compiled_closed_loop("hybrid", 48)
    b = generated.compiled_closed_loop("fes", 48)
    assert a.compiled and b.compiled
    assert a.key != b.key and a.library != b.library
    assert a.library.name == f"{a.key}.so" and a.library.parent == codegen.cache_dir()
    assert os.path.exists(a.library) and os.path.exists(b.library)
    assert codegen.source_key(generated.native_source("hybrid")) == a.key

    from dropfoot.model import subsystems

    def stiffer(theta_ref, theta_ref_rate, theta, theta_dot, p):
        return 1.5 * p.contact_stiffness * (theta_ref - theta)

    with monkeypatch.context() as mp:
        mp.setattr(subsystems, "contact_law", stiffer)  # the ankle's contact law
        assert codegen.source_key(generated.native_source("hybrid")) != a.key
    law = generated.law_sample

    def louder(*args, **kwargs):
        (pulse, inflate, exhaust), pid = law(*args, **kwargs)
        return (1.5 * pulse, inflate, exhaust), pid

    monkeypatch.setattr(generated, "law_sample", louder)
    assert codegen.source_key(generated.native_source("hybrid")) != a.key


@pytest.mark.parametrize("controller", ["hybrid", "fes", "pam", "none"])
def test_generated_law_is_the_float_law(controller):
    """The law compiled into the loop gives controller_sample's commands and PID state, to
    round-off, for random states, errors, gains and sample times (inside and outside the FES
    window, saturating or not), in both PID forms and from both valve-time origins (windows
    that wrap past the cycle end included)."""
    from types import SimpleNamespace

    from dropfoot.control.laws import CONTROLLER_LAWS, controller_sample
    from dropfoot.control.pid import PidState
    from dropfoot.model.gait import reference_angle

    law = generated._law_function(controller)
    names = generated.controller_parameter_names(controller)
    rng = np.random.default_rng(7)
    for _ in range(200):
        values = {"cycle_period": 1.1, "t_swing": 0.66, "sample_period": 0.025,
                  "fes_window": rng.choice([0.3, 0.5]), "u_max": 300.0,
                  "kp": rng.uniform(0, 2000), "ki": rng.uniform(0, 50),
                  "kd": rng.uniform(0, 1000), "t_pc": rng.uniform(0, 0.5),
                  "t_pr": rng.uniform(0.5, 1.1), "pid_form": float(rng.integers(2)),
                  "ki_sample": rng.uniform(0, 2), "kd_sample": rng.uniform(0, 1000),
                  "valve_origin": float(rng.integers(2))}
        p = SimpleNamespace(**{k: values[k] for k in names})
        cycle_time = float(rng.choice([rng.uniform(0, 1.1), 0.66, 0.65, 1.075]))
        theta = float(rng.uniform(-0.4, 0.2))
        pid = PidState(float(rng.uniform(-5, 5)),
                       None if rng.random() < 0.3 else float(rng.uniform(-10, 10)))
        want, want_pid = controller_sample(CONTROLLER_LAWS[controller], p, pid, theta,
                                           cycle_time, 0.025)
        has = pid.previous_error is not None
        u, pid_next = law(theta, [pid.integral, pid.previous_error if has else 0.0, float(has)],
                          [1.0, cycle_time, reference_angle(cycle_time, 1.1)],
                          [values[k] for k in names])
        u, pid_next = np.asarray(u).ravel(), np.asarray(pid_next).ravel()
        np.testing.assert_allclose(u, [want.pulse_width, want.valve_inflate,
                                       want.valve_exhaust], rtol=1e-12, atol=1e-9)
        assert (pid_next[2] == 0.0) == (want_pid.previous_error is None)
        np.testing.assert_allclose(pid_next[0], want_pid.integral, rtol=1e-12, atol=1e-12)
        if want_pid.previous_error is not None:
            np.testing.assert_allclose(pid_next[1], want_pid.previous_error, rtol=1e-12)


def test_padding_sample_keeps_the_pid_state():
    """An inactive (padding) sample leaves the PID state as it was."""
    law = generated._law_function("fes")
    values = {"cycle_period": 1.1, "t_swing": 0.66, "sample_period": 0.025, "fes_window": 0.5,
              "u_max": 300.0, "pid_form": 0.0, "kp": 1000.0, "ki": 5.0, "kd": 100.0,
              "ki_sample": 5.0, "kd_sample": 100.0}
    q = [values[name] for name in generated.controller_parameter_names("fes")]
    _, kept = law(-0.1, [2.0, 3.0, 1.0], [0.0, 0.7, 0.0], q)
    np.testing.assert_array_equal(np.asarray(kept).ravel(), [2.0, 3.0, 1.0])


def test_parameter_vector_order():
    """The documented parameter order: every plant table, then the contact law's two."""
    from dropfoot.model.parameters import GAIT, make_params
    from dropfoot.sim.reference import plant_params

    params = plant_params({"muscle": {"tau_fat": 12.0}})
    p = codegen.parameter_vector(params, make_params(GAIT, {"contact_damping": 3.0}))
    assert len(p) == len(codegen.PARAMETER_NAMES)
    assert p[codegen.PARAMETER_NAMES.index("muscle.tau_fat")] == 12.0
    assert p[codegen.PARAMETER_NAMES.index("gait.contact_damping")] == 3.0
    assert codegen.PARAMETER_NAMES[-2:] == ("gait.contact_stiffness", "gait.contact_damping")


def test_broken_compiler_falls_back_with_a_notice(monkeypatch, tmp_path):
    """A compiler that fails: one warning naming the failure, then the evaluator's numbers."""
    monkeypatch.setenv("DROPFOOT_CACHE", str(tmp_path))  # nothing compiled there yet
    generated.clear_caches()
    monkeypatch.setattr(codegen, "find_compiler", lambda: "/bin/false")
    scenario = Scenario("pam", cycles=1)
    with pytest.warns(RuntimeWarning, match="compiling generated code failed"):
        got = run_compiled(scenario)
    generated.clear_caches()
    monkeypatch.undo()
    monkeypatch.setenv("DROPFOOT_CACHE", str(tmp_path / "good"))
    want = run_compiled(scenario)
    np.testing.assert_allclose(got["ankle.theta"], want["ankle.theta"], rtol=0, atol=1e-12)
    generated.clear_caches()


def test_linear_exhaust_law_matches_reference_without_rebuild(monkeypatch):
    """The linear exhaust law of eq. (8) (exhaust_law 0) is a plant input of the compiled
    loop: it reuses the library on disk, runs as the reference does, and changes the run
    (the PAM exhausts along another curve)."""
    run_compiled(Scenario("pam", cycles=2))  # the library of the PAM loop exists
    generated.clear_caches()
    monkeypatch.setattr(codegen, "compile_library", _no_compile)
    linear = Scenario("pam", {"pam_valve": {"exhaust_law": 0.0}}, cycles=2)
    got, _ = _compare(linear)
    root = run_compiled(Scenario("pam", cycles=2))
    assert np.max(np.abs(got["pam_valve.pressure"] - root["pam_valve.pressure"])) > 1e3


def _no_compile(*args, **kwargs):
    raise AssertionError("the closed loop was compiled again")
