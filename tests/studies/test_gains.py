"""The one controller-gains reader (``--gains`` of study, experiment and cohort): CSV rows and
``.ssv`` sets under the same rules, every refusal naming the file."""
from __future__ import annotations

import pandas as pd
import pytest

from dropfoot.errors import GainsFileError
from dropfoot.model.parameter_sets import controller_entries, physiological
from dropfoot.studies.gains import read_gains, read_gains_file
from dropfoot.system.parameter_files import write_parameter_set

HYBRID = {"kp": 20.0, "ki_sample": 2.0, "kd_sample": 300.0, "t_pc": 0.1, "t_pr": 0.5}


def _csv(path, rows) -> str:
    pd.DataFrame(rows).to_csv(path, index=False)
    return str(path)


def _ssv(path, controller: str, values: dict) -> str:
    params = physiological().with_entries(controller_entries(controller, values),
                                          name="tuned", controller=controller)
    return str(write_parameter_set(params, path))


def test_a_csv_row_and_an_ssv_give_the_same_gains(tmp_path):
    csv = _csv(tmp_path / "optimum_hybrid.csv",
               [{"controller": "hybrid", **HYBRID, "J": 3.5},
                {"controller": "hybrid (Table 3)", "kp": 10.0, "ki_sample": 5.0, "kd_sample": 500.0,
                 "t_pc": 0.06, "t_pr": 0.69}])
    ssv = _ssv(tmp_path / "optimum_hybrid.ssv", "hybrid", HYBRID)
    from_csv = read_gains_file(csv, ["hybrid"])["hybrid"]
    from_ssv = read_gains_file(ssv, ["hybrid"])["hybrid"]
    assert from_csv.parameters == HYBRID and from_csv.J_tuning == 3.5
    assert {k: from_ssv.parameters[k] for k in HYBRID} == HYBRID
    assert from_ssv.source == f"file {ssv}"


@pytest.mark.parametrize("rows, needle", [
    ([{"controller": "fes", "kp": 1.0, "ki_sample": 1.0}], "no value for kd_sample"),
    ([{"controller": "fes", "kp": 1.0, "ki_sample": 1.0, "kd_sample": "fast"}],
     "'kd_sample' = 'fast'"),
    ([{"controller": "pam", "t_pc": 0.6, "t_pr": 0.2}], "t_pc"),
    ([{"controller": "pam", "t_pc": 0.1, "t_pr": 0.5}] * 2, "more than one row for 'pam'"),
    ([{"kp": 1.0}], "no 'controller' column"),
    ([{"controller": "hybrid", **HYBRID}], "no row for fes, pam"),
])
def test_bad_csv_files_are_refused_naming_the_file(tmp_path, rows, needle):
    path = _csv(tmp_path / "gains.csv", rows)
    with pytest.raises(GainsFileError) as caught:
        read_gains([path], ["fes", "pam"])
    assert needle in str(caught.value) and path in str(caught.value)


def test_an_ssv_without_controller_values_is_not_a_gains_file(tmp_path):
    path = str(write_parameter_set(physiological(), tmp_path / "plain.ssv"))
    with pytest.raises(GainsFileError, match="carries no controller values"):
        read_gains([path], ["fes"])


def test_one_controller_in_two_files_is_refused_naming_both(tmp_path):
    csv = _csv(tmp_path / "a.csv", [{"controller": "hybrid", **HYBRID}])
    ssv = _ssv(tmp_path / "b.ssv", "hybrid", HYBRID)
    with pytest.raises(GainsFileError) as caught:
        read_gains([csv, ssv], ["hybrid"])
    assert "'hybrid'" in str(caught.value) and csv in str(caught.value) \
        and ssv in str(caught.value)


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(GainsFileError, match="nope.ssv' does not exist"):
        read_gains([tmp_path / "nope.ssv"], ["fes"])
