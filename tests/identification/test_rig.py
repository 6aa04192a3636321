"""The orthosis's identification tests (``runtime --protocol identification``): plans that fit
the identification limits, files ``dropfoot identify`` reads, and a refusal when the limits
would cut a trial short."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from dropfoot.cli.app import main
from dropfoot.identification.data import read_test
from dropfoot.identification.rig import RIG_TESTS, rig_trials, write_rig_files
from dropfoot.runtime.limits import load_limits

LIMITS = "dropfoot/runtime/data/limits-identification.toml"


def test_every_trial_fits_the_identification_limits_and_the_pulse_range():
    limits = load_limits(LIMITS)
    for trial in rig_trials():
        assert trial.stimulated_s <= limits.per_cycle_max_s
        assert trial.longest_burst_s <= limits.continuous_max_s
        assert 0.0 <= trial.pulse_width.min() and trial.pulse_width.max() <= 300.0
        assert trial.pulse_width[0] == 0.0 and trial.pulse_width[-1] == 0.0   # from rest


def test_the_probe_is_section_4_5s_pulse():
    (probe,) = rig_trials(["probe"])
    on = probe.pulse_width > 0
    assert set(probe.pulse_width[on]) == {300.0} and on.sum() * 0.025 == pytest.approx(1.0)


def test_unknown_tests_are_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="irc_free, probe"):
        rig_trials(["passive"])


def test_the_recording_reads_back_as_the_identification_format(tmp_path):
    rows = []
    for trial in rig_trials(["irc_free"]):
        for k, pulse in enumerate(trial.pulse_width):
            rows.append({"trial_test": trial.test, "trial_index": trial.index,
                         "trial_time": 0.025 * k, "cmd_pulse_width": pulse,
                         "theta": -0.3 + 1e-3 * pulse})
    ticks = pd.DataFrame(rows)
    (path,) = write_rig_files(ticks, tmp_path, {"patient": "test"})
    data = read_test(path)
    assert data.n_trials == 2 and len(data) == len(ticks)
    np.testing.assert_allclose(data["pulse_width"], ticks["cmd_pulse_width"])
    np.testing.assert_allclose(data["theta"], ticks["theta"], atol=1e-9)


def test_gait_limits_refuse_the_protocol_before_anything_starts(tmp_path, capsys):
    code = main(["runtime", "--protocol", "identification", "--stimulator", "/dev/null",
                 "--board", "/dev/null", "--log", str(tmp_path / "log"),
                 "--limits", "dropfoot/runtime/data/limits-example.toml"])
    assert code == 2
    err = capsys.readouterr().err
    assert "continuous_max_s = 1 s" in err and "limits-identification.toml" in err
    assert not (tmp_path / "log").exists()


@pytest.mark.parametrize("tests", [t for t in RIG_TESTS])
def test_each_rig_test_can_be_played_alone(tests):
    assert {t.test for t in rig_trials([tests])} == {tests}
