"""The plant and reading defaults on which issue 10 (co-simulation accuracy at a 5 ms macro step)
and the open-loop co-simulation scenario of ``tests/integration/test_cosim_plant.py`` were
established, before the plausible plant of issue 11.

They differ from today's defaults in: the passive ankle moment with the knee extended (resting at
-28.3 deg instead of -17.5 deg), the PAM geometry (alpha0 25 deg, theta0 -20 deg), valves four
times as fast (m1..m4 = 2e-6, 1e-6: fully open they fill the PAM in ~0.07 s instead of 0.31 s),
a 600 N tibialis (22 N.m) and, for the controllers, the continuous PID (pid_form 0) and valve
times from the cycle start (valve_origin 0). Read from the FMUs' modelDescription start values
as built before those changes. The linear-exhaust coefficients keep m3/m4's ratio to the
square-root ones (they only matter under exhaust_law 0).
"""
from __future__ import annotations

import math

_M_FAST, _M_FAST_2 = 2.0e-6, 1.0e-6
_MATCH = math.sqrt(300e3)

ISSUE10_PLANT: dict[str, dict[str, float]] = {
    "muscle": {"force_max": 600.0},
    "pam_valve": {"alpha0": math.radians(25.0), "theta0": math.radians(-20.0),
                  "m1": _M_FAST, "m2": _M_FAST_2, "m3": _M_FAST, "m4": _M_FAST_2,
                  "m3_linear": _M_FAST / _MATCH, "m4_linear": _M_FAST_2 / _MATCH},
    "ankle": {"knee_flexion": 0.0},
}
"""``{component: {parameter: value}}`` of the issue-10 plant (muscle, PAM/valves, ankle)."""

ISSUE10_READINGS: dict[str, float] = {"pid_form": 0.0, "valve_origin": 0.0}
"""The controller reading options of issue 10: continuous PID gains, valve times from the
cycle start."""
