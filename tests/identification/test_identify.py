"""Identification from clinical data: recovery of a known virtual patient, unidentifiable
combinations reported as such, data made outside the project, the round trip through .ssv."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from dropfoot.cli.app import main
from dropfoot.identification import clinic, models
from dropfoot.identification.clinic import Sensors, run_clinic, write_clinic
from dropfoot.identification.data import read_protocol
from dropfoot.identification.procedure import (
    FATIGUE_WITH_LAMBDA,
    fit_test,
    identified_set,
    identify,
)
from dropfoot.model.parameter_sets import physiological
from dropfoot.system.parameter_files import read_parameter_set, write_parameter_set

DEG = math.pi / 180.0
TRUTH = {  # a patient and device away from every default the fits start from
    "muscle": {"u_threshold": 66.0, "u_saturation": 228.0, "force_max": 520.0, "omega_n": 12.0,
               "zeta": 1.1, "tau_fat": 22.0, "tau_rec": 70.0, "f_min": 0.27},
    "ankle": {"passive_a2": 2.3, "passive_c": 2.2, "inertia": 0.025, "damping": 0.6},
    "pam_valve": {"alpha0": 0.40, "k_shape": 1.4, "contact_fraction": 0.08, "m1": 2.5e-6,
                  "m2": 0.6e-6, "m3": 1.5e-6, "m4": 1.4e-6, "v0": 2.2e-5, "v1": 1.3e-4},
}
TOLERANCE = {  # relative, stated per parameter: the noise-limited accuracy of each test
    "passive_a2": 0.02, "passive_b2": 0.02, "passive_c": 0.1, "damping": 0.1, "inertia": 0.25,
    "u_threshold": 0.03, "u_saturation": 0.03, "force_max": 0.03, "omega_n": 0.05,
    "zeta": 0.05, "f_min": 0.1, "tau_fat": 0.15, "tau_rec": 0.05, "alpha0": 0.02,
    "k_shape": 0.03, "contact_fraction": 0.15, "v0": 0.02, "v1": 0.05, "m1": 0.05,
    "m2": 0.25, "m3": 0.05, "m4": 0.15,
}
PREDICTION_BOUND = {"passive": 90.0, "irc": 95.0, "fatigue": 95.0, "pam_joint": 90.0,
                    "pam_volume": 85.0, "valve_flow": 80.0}
"""Lowest eq. (22) prediction accuracy on the held-out half [%] (noise-limited)."""


@pytest.fixture(scope="module")
def truth():
    return physiological().with_values(TRUTH, "test patient", name="truth")


@pytest.fixture(scope="module")
def identified(truth, tmp_path_factory):
    folder = tmp_path_factory.mktemp("clinic")
    tests = list(PREDICTION_BOUND)
    write_clinic(run_clinic(truth, seed=5, tests=tests), folder, {"patient": "truth"})
    return identify(read_protocol(folder))


def test_identify_recovers_every_identifiable_parameter_of_a_noisy_clinic(truth, identified):
    tv = truth.overrides()
    base = physiological().overrides()
    for result in identified.results.values():
        for f in result.fitted:
            if f.name not in TOLERANCE:
                continue
            true = tv[f.component].get(f.name, base[f.component][f.name])
            got = result.fit.values[f"{f.component}.{f.name}"]
            assert got == pytest.approx(true, rel=TOLERANCE[f.name]), (f.name, true, got)
    for name, bound in PREDICTION_BOUND.items():
        assert identified.results[name].prediction_accuracy > bound, name


def test_unidentifiable_parameters_get_wide_intervals_not_precise_numbers(identified):
    passive = identified.results["passive"].fit
    # the plantarflexion-resisting exponential is ~0.3 N.m at the motion's end: weakly seen
    assert passive.half_width["ankle.passive_b1"] > 0.2 * passive.values["ankle.passive_b1"]
    assert passive.half_width["ankle.passive_b2"] < 0.02 * passive.values["ankle.passive_b2"]


def test_fatigue_lambda_is_reported_unidentifiable(truth, tmp_path):
    rec = run_clinic(truth, seed=2, tests=["fatigue"])
    write_clinic(rec, tmp_path, {})
    data = read_protocol(tmp_path)["fatigue"]
    start = {c: dict(v) for c, v in truth.overrides().items()}
    result, _ = fit_test("fatigue", data, start, specs={"fatigue": FATIGUE_WITH_LAMBDA})
    for name in ("lambda_f", "f_min", "tau_fat"):  # eq. (1) sees three combinations only
        assert math.isinf(result.fit.half_width[f"muscle.{name}"]), name
    assert math.isfinite(result.fit.half_width["muscle.tau_rec"])


def _external_irc(path, threshold, saturation, peak, omega, zeta, offset):
    """An irc data set made here with closed-form curves, independent of the model code:
    piecewise-linear recruitment, a second-order filter ``omega²/(s² + 2 zeta omega s +
    omega²)``, a torque offset and Gaussian noise."""
    rng = np.random.default_rng(11)
    rows = ["trial,time,pulse_width,torque"]
    for trial in (1, 2):
        t = np.arange(0, 16, 0.01)
        u = np.where(t < 10, 30 * t, np.where((t > 11) & (t < 13), 150.0 + 40 * trial, 0.0))
        w = np.clip((u - threshold) / (saturation - threshold), 0, 1)
        _, a, _ = signal.lsim(([omega ** 2], [1, 2 * zeta * omega, omega ** 2]), w, t)
        torque = offset + peak * a + rng.normal(0, 0.05, t.size)
        rows += [f"{trial},{ti:.2f},{ui:.3f},{yi:.4f}" for ti, ui, yi in zip(t, u, torque)]
    path.write_text("\n".join(rows) + "\n")


def test_data_made_outside_the_project_are_fitted_to_their_known_values(tmp_path):
    # fatigue slow enough to be invisible: the external curves have none
    base = physiological().with_values({"muscle": {"tau_fat": 1e6}}, "no fatigue")
    _external_irc(tmp_path / "irc.csv", 70.0, 230.0, 18.0, 12.0, 1.0, -3.0)
    ident = identify(read_protocol(tmp_path), base)
    values = ident.results["irc"].fit.values
    arm = base.overrides()["muscle"]["moment_arm"]
    assert values["muscle.u_threshold"] == pytest.approx(70.0, abs=2.0)
    assert values["muscle.u_saturation"] == pytest.approx(230.0, abs=3.0)
    assert values["muscle.force_max"] * arm == pytest.approx(18.0, rel=0.02)
    assert values["muscle.omega_n"] == pytest.approx(12.0, rel=0.05)
    baseline = float(models.rig_torque(0.0, 0.0, 0.0, 0.0, models.namespaces({})["ankle"]))
    assert baseline + values["torque_offset"] == pytest.approx(-3.0, abs=0.05)


def test_round_trip_identify_ssv_simulate_matches_the_truth_within_the_noise(
        truth, identified, tmp_path):
    path = write_parameter_set(identified_set(identified), tmp_path / "p.ssv")
    loaded = read_parameter_set(path)
    assert "identified from" in loaded.entry("muscle", "force_max").provenance
    assert "not identified" in loaded.entry("ankle", "foot_mass").provenance
    t = np.arange(0, 21, 0.01)
    u = clinic._irc_input(t, np.random.default_rng(0))
    angles = []
    for params in (truth, loaded):
        ns = models.namespaces(params.overrides())
        angles.append(clinic._free_foot_run(t, u, ns["muscle"], ns["ankle"], substep=2.5e-3))
    rms = float(np.sqrt(np.mean((angles[0] - angles[1]) ** 2)))
    assert rms < Sensors().imu_bound / math.sqrt(3)  # below the IMU's own noise (sd)


def test_cli_clinic_then_identify_writes_a_loadable_set(tmp_path, capsys):
    data = tmp_path / "clinic"
    assert main(["clinic", "--patient", "3", "--out", str(data), "--tests",
                 "pam_volume,valve_flow", "--no-progress"]) == 0
    assert (data / "truth.ssv").is_file() and (data / "valve_flow.csv").is_file()
    out = tmp_path / "p.ssv"
    assert main(["identify", str(data), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "valve_flow" in printed and "prediction_accuracy" in printed
    assert read_parameter_set(out).entry("pam_valve", "v1").provenance.startswith("identified")
    assert (tmp_path / "p_report" / "accuracy.csv").is_file()
    assert (tmp_path / "p_report" / "residuals_valve_flow.png").is_file()
