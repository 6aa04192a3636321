"""The compiled closed-loop engine against the scipy reference, its cache and its fallback.

Tolerances (2 cycles, default substep 0.5 ms, reference LSODA at rtol = atol = 1e-8):

* largest |Δθ| ≤ 0.01° and mean J within 1e-5 relative, for every controller. Measured: Δθ
  ~6e-4° (hybrid, pam), ~1e-4° (fes, none); J ~2.4e-6 relative on hybrid. The FES-only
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
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.compiled import DEFAULT_SEGMENTS, run_compiled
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
        codegen._load.cache_clear()
        yield
    codegen._load.cache_clear()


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


def test_changed_patient_without_rebuild(monkeypatch):
    """Plant parameters are inputs of the compiled function: a different patient reuses the
    library on disk (compiling again would fail here) and still matches the reference."""
    run_compiled(Scenario("hybrid", cycles=1))  # the library for the default substep exists
    codegen._load.cache_clear()

    def no_compile(*args, **kwargs):
        raise AssertionError("the plant step was compiled again")

    monkeypatch.setattr(codegen, "_compile", no_compile)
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
    """No C compiler: casadi's own evaluator of the same function, same results to 1e-12."""
    scenario = Scenario("hybrid", {"gait": OFF_GRID_GAIT}, cycles=1)
    compiled = run_compiled(scenario)
    assert codegen.compiled_sample_function(10, DEFAULT_SEGMENTS).compiled
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        fallback = run_compiled(scenario)
    assert not codegen.compiled_sample_function(10, DEFAULT_SEGMENTS).compiled
    for name in compiled.signals:
        np.testing.assert_allclose(fallback[name], compiled[name], rtol=FALLBACK_TOL,
                                   atol=FALLBACK_TOL * max(1.0, np.max(np.abs(compiled[name]))),
                                   err_msg=name)


def test_cache_key_follows_the_generated_code(monkeypatch):
    """The library is named by the hash of its code: a different substep count or a changed
    expression is a different key (and file); the same code is the same key."""
    a = codegen.compiled_sample_function(2, 4)
    b = codegen.compiled_sample_function(3, 4)
    assert a.compiled and b.compiled
    assert a.key != b.key and a.library != b.library
    assert a.library.name == f"{a.key}.so" and a.library.parent == codegen.cache_dir()
    assert os.path.exists(a.library) and os.path.exists(b.library)
    same = codegen.source_key(codegen.generate_source(codegen.sample_function(2, 4)))
    assert same == a.key

    def stiffer(theta_ref, theta_ref_rate, theta, theta_dot, p):
        return 1.5 * p.contact_stiffness * (theta_ref - theta)

    monkeypatch.setattr(codegen, "contact_law", stiffer)
    changed = codegen.source_key(codegen.generate_source(codegen.sample_function(2, 4)))
    assert changed != a.key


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
