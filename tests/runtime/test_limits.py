"""The per-patient limits file: the example holds every key with its documented default, and
each kind of mistake is refused naming the file, the key and the allowed range."""
from __future__ import annotations

import math
import sys
from dataclasses import fields

import pytest

from dropfoot.errors import UserError
from dropfoot.model.parameters import PRESSURE_LIMITS_PA, PULSE_WIDTH_LIMITS_US
from dropfoot.runtime.limits import (
    EXAMPLE_LIMITS,
    LIMIT_SPECS,
    LimitsError,
    PatientLimits,
    load_limits,
)

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib


def _write(tmp_path, text: str):
    path = tmp_path / "patient.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_the_example_is_complete_and_holds_the_defaults():
    """Every key of LIMIT_SPECS is in the example (the optional one commented out), every
    field of PatientLimits has a key, and the example's values are the dataclass defaults."""
    data = tomllib.loads(EXAMPLE_LIMITS.read_text())
    given = {(t, k) for t, table in data.items() for k in table}
    optional = {(s.table, s.key) for s in LIMIT_SPECS if s.optional}
    assert given | optional == {(s.table, s.key) for s in LIMIT_SPECS}
    assert {s.field for s in LIMIT_SPECS} == {f.name for f in fields(PatientLimits)}
    for _, key in optional:
        assert f"# {key} = " in EXAMPLE_LIMITS.read_text()
    assert load_limits(EXAMPLE_LIMITS) == PatientLimits(patient="example")


def test_the_defaults_are_the_papers_bounds():
    """Eq. (18): 300 us and 600 kPa; the FES window of §3.2 from toe-off; staleness 50 ms."""
    limits = PatientLimits()
    assert limits.pulse_width_max_us == PULSE_WIDTH_LIMITS_US[1] == 300.0
    assert limits.pressure_max_Pa == PRESSURE_LIMITS_PA[1] == 600e3
    assert (limits.fes_window_s, limits.fes_window_from) == (0.5, "swing")
    assert limits.stale_s == 0.05


def test_a_minimal_file_needs_only_the_current(tmp_path):
    limits = load_limits(_write(tmp_path, "[stimulation]\ncurrent_mA = 36\n"))
    assert limits == PatientLimits(current_mA=36.0)
    assert isinstance(limits.current_mA, float) and isinstance(limits.link_errors_max, int)


@pytest.mark.parametrize("text, message", [
    ("[stimulation]\ncurrent_mA = 127\n",
     "[stimulation] current_mA = 127 is out of range; allowed 0 <= current_mA <= 126, in steps "
     "of 2 [mA]"),
    ("[stimulation]\ncurrent_mA = 31\n", "current_mA = 31 is not a multiple of 2"),
    ("[stimulation]\ncurrent_mA = 20\npulse_width_max_us = 400\n",
     "[stimulation] pulse_width_max_us = 400 is out of range; allowed 20 <= pulse_width_max_us "
     "<= 300 [us] (source: eq. (18)"),
    ("[stimulation]\ncurrent_mA = 20\n[pam]\npressure_max_Pa = 7e5\n",
     "[pam] pressure_max_Pa = 700000.0 is out of range; allowed 0 < pressure_max_Pa <= 600000"),
    ("[stimulation]\ncurrent_mA = 20\npulse_width_slew_us = 10\n",
     "pulse_width_slew_us = 10 is out of range; allowed 20 <= pulse_width_slew_us"),
    ("[stimulation]\ncurrent_mA = 20\nfes_window_from = \"heel\"\n",
     "fes_window_from = 'heel' is not allowed; allowed one of \"swing\", \"cycle_start\""),
    ("[stimulation]\ncurrent_mA = \"20\"\n", "current_mA = '20' is not a number"),
    ("[stimulation]\ncurrent_mA = true\n", "current_mA = True is not a number"),
    ("[stimulation]\ncurrent_mA = nan\n", "current_mA = nan is not finite"),
    ("[stimulation]\ncurrent_mA = 20\n[links]\nerrors_max = 2.5\n",
     "[links] errors_max = 2.5 is not an integer"),
    ("[stimulation]\ncurrent_mA = 20\ncurent = 1\n",
     "unknown key [stimulation] curent (known in [stimulation]: current_mA"),
    ("[stimulation]\ncurrent_mA = 20\n[stim]\nx = 1\n", "unknown table [stim] (known: [patient]"),
    ("[sensors]\nstale_s = 0.1\n", "missing [stimulation] current_mA"),
    ("[stimulation\n", "not valid TOML"),
])
def test_mistakes_are_refused_naming_the_file_key_and_range(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(LimitsError) as info:
        load_limits(path)
    assert str(info.value).startswith(f"limits file {path}: ")
    assert message in str(info.value)
    assert isinstance(info.value, UserError) and isinstance(info.value, ValueError)


def test_every_problem_is_listed_at_once(tmp_path):
    path = _write(tmp_path, "[stimulation]\ncurrent_mA = 200\n[sensors]\nstale_s = 0\n")
    with pytest.raises(LimitsError) as info:
        load_limits(path)
    assert "current_mA = 200" in str(info.value) and "stale_s = 0" in str(info.value)


def test_inconsistent_angle_range_is_refused(tmp_path):
    path = _write(tmp_path, "[stimulation]\ncurrent_mA = 20\n[sensors]\ntheta_min_rad = 0\n"
                            "theta_max_rad = 0\n")
    with pytest.raises(LimitsError, match="theta_min_rad = 0.0 must be below theta_max_rad"):
        load_limits(path)


def test_a_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(LimitsError, match="limits file .*nowhere.toml: cannot be read"):
        load_limits(tmp_path / "nowhere.toml")


def test_the_dataclass_checks_its_values_too():
    with pytest.raises(LimitsError, match="pulse_width_max_us = 301.0 is out of range"):
        PatientLimits(pulse_width_max_us=301.0)
    with pytest.raises(LimitsError, match="theta_dot_max_rad_s = inf is not finite"):
        PatientLimits(theta_dot_max_rad_s=math.inf)
