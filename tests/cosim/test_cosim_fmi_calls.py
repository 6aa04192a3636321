"""The step loop's two FMI call paths (cosim.fmi_calls): the same run, bit for bit.

``calls="fmpy"`` makes every call through fmpy's wrappers, as the master did before the direct
path existed; ``calls="direct"`` calls the FMU libraries through ctypes with arrays built once.
"""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pandas as pd
import pytest
from fmpy.fmi2 import FMU2Slave

from cosim import CosimError, Master
from cosim.errors import NonFiniteError
from cosim.master import _Slot
from dropfoot.system.orthosis import orthosis_system
from dropfoot.system.plant import plant_system

INPUTS = {"muscle.pulse_width": lambda t: 250.0 if t >= 0.02 - 1e-9 else 0.0,
          "pam_valve.valve_inflate": 1.0, "pam_valve.valve_exhaust": 0.0,
          "ankle.torque_ext": 0.0}

# What each case exercises: the sampled controller with feedthrough resolved (Jacobi), the same
# read only after the steps (libcosim's way), Gauss-Seidel with the ankle first (feedthrough
# inputs set twice) and a slower muscle.
CASES = {
    "orthosis-jacobi": dict(orthosis=True, multiples={"controller": 25}),
    "orthosis-no-feedthrough": dict(orthosis=True, multiples={"controller": 25},
                                    feedthrough=False),
    "plant-gauss-seidel": dict(orthosis=False, multiples={"muscle": 5},
                               algorithm="gauss-seidel",
                               order=["ankle", "muscle", "pam_valve"]),
}


def _master(fmu_dir, case: dict, calls: str) -> Master:
    settings = dict(case)
    if settings.pop("orthosis"):
        system = orthosis_system(fmu_dir, fmu_dir / "controller_hybrid.fmu")
    else:
        system, settings["inputs"] = plant_system(fmu_dir), INPUTS
    return Master(system, 1e-3, calls=calls, **settings)


def _fmpy_step_calls(monkeypatch) -> Counter:
    """Count the calls made through fmpy's wrappers of the loop's three functions."""
    counts: Counter = Counter()
    for name in ("setReal", "getReal", "doStep"):
        original = getattr(FMU2Slave, name)

        def counted(self, *args, _name=name, _original=original, **kwargs):
            counts[_name] += 1
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(FMU2Slave, name, counted)
    return counts


def _bits(df: pd.DataFrame) -> np.ndarray:
    return df.to_numpy(dtype=np.float64).view(np.uint64)  # NaN-safe, -0.0 != 0.0


@pytest.mark.parametrize("case", list(CASES))
def test_direct_calls_give_the_run_of_fmpys_wrappers_bit_for_bit(fmu_dir, case, monkeypatch):
    """Every recorded value of 0.3 s is the same double through either path, and the direct
    path makes none of the loop's calls through fmpy (only the parameter sets at
    initialisation), so the two runs did take different paths."""
    counts = _fmpy_step_calls(monkeypatch)
    runs = {}
    for calls in ("fmpy", "direct"):
        counts.clear()
        with _master(fmu_dir, CASES[case], calls) as master:
            runs[calls] = master.run(0.3)
        runs[calls + " counts"] = dict(counts)
    multiples = CASES[case]["multiples"]
    assert runs["fmpy counts"]["doStep"] == sum(300 // multiples.get(name, 1)
                                                for name in master.system.components)
    assert runs["direct counts"].get("doStep", 0) == runs["direct counts"].get("getReal", 0) == 0
    assert runs["direct counts"].get("setReal", 0) <= len(master.system.components)
    fmpy, direct = runs["fmpy"], runs["direct"]
    assert list(direct.columns) == list(fmpy.columns) and len(direct) == 301
    assert np.array_equal(_bits(direct), _bits(fmpy))
    assert direct.attrs["units"] == fmpy.attrs["units"]


def test_a_discarded_step_ends_both_paths_alike(fmu_dir):
    """A NaN input makes the muscle discard its step at t = 0.05 s: the same CosimError
    (instance, function, status, time, log) through either path; the master runs again."""
    inputs = dict(INPUTS, **{"muscle.pulse_width": lambda t: math.nan if t > 0.05 - 1e-9
                             else 100.0})
    errors = {}
    for calls in ("fmpy", "direct"):
        with Master(plant_system(fmu_dir), 1e-3, inputs=inputs, calls=calls) as master:
            with pytest.raises(CosimError) as info:
                master.run(0.1)
            errors[calls] = info.value
            assert len(master.run(0.04)) == 41
    direct, fmpy = errors["direct"], errors["fmpy"]
    assert (direct.instance, direct.function, direct.status) == ("muscle", "fmi2DoStep", 2)
    assert str(direct) == str(fmpy) and direct.time == fmpy.time
    assert any("not finite" in line for line in direct.log), direct.log


def test_the_call_path_is_checked_and_a_logger_chooses_fmpy(fmu_dir):
    system = plant_system(fmu_dir)
    with pytest.raises(ValueError, match="calls must be one of"):
        Master(system, 1e-3, inputs=INPUTS, calls="ctypes")
    with pytest.raises(ValueError, match="fmi_call_logger"):
        Master(system, 1e-3, inputs=INPUTS, calls="direct", fmi_call_logger=print)
    logged: list[str] = []
    with Master(system, 1e-3, inputs=INPUTS,
                fmi_call_logger=lambda name, message: logged.append(message)) as master:
        master.run(0.002)
    assert sum(m.startswith("fmi2DoStep") for m in logged) == 3 * 2  # fmpy made the loop's calls


def _slots(links: int, externals: int = 0) -> tuple[_Slot, _Slot]:
    """A producer with ``links`` outputs driving as many inputs of a consumer (no FMUs)."""
    src = _Slot("src", None, 1, 1e-3, [], [])
    dst = _Slot("dst", None, 1, 1e-3, [], [])
    for i in range(links):
        src.out_names.append(f"y{i}")
        dst.in_names.append(f"u{i}")
        dst.links.append((src, i))
    dst.externals = [lambda t: 0.0] * externals
    dst.in_names += [f"e{i}" for i in range(externals)]
    return src, dst


@pytest.mark.parametrize("values, bad", [
    ([1.0, math.nan, 2.0], 1),
    ([math.inf, -math.inf, 0.0], 0),
    ([0.0, 1.0, -math.inf], 2),
])
def test_the_first_non_finite_connected_value_is_named(values, bad):
    _, dst = _slots(3, externals=1)
    with pytest.raises(NonFiniteError) as info:
        Master._check_finite(dst, 0.5, values + [math.nan])
    assert info.value.variable == f"y{bad}" and info.value.target == f"dst.u{bad}"
    assert repr(info.value.value) == repr(values[bad])


def test_finite_values_pass_even_when_their_sum_overflows_and_externals_are_not_checked():
    _, dst = _slots(2, externals=1)
    assert math.isinf(sum([1.7e308, 1.7e308]))
    Master._check_finite(dst, 0.0, [1.7e308, 1.7e308, math.nan])  # the NaN is an external input
