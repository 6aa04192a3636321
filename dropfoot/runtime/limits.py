"""Per-patient safety limits of the device runtime, read from a TOML file.

The safety supervisor (:mod:`dropfoot.runtime.supervisor`) enforces these limits on every
command, whatever the controller asks for. Each limit is documented here, once, with its unit,
its allowed range and where that range comes from (:data:`LIMIT_SPECS`);
``dropfoot/runtime/data/limits-example.toml`` shows a complete file. Values are in SI units
(s, Pa, rad) except the stimulator's device units (pulse width in µs, current in mA).

A file holds up to five tables, ``[patient]``, ``[stimulation]``, ``[pam]``, ``[sensors]`` and
``[links]``. A key not listed in :data:`LIMIT_SPECS` is refused (a misspelt limit must not
silently fall back to its default), and the stimulation current, which has no safe default, is
required.

Where the ranges come from:

* the paper's eq. (18): ``0 < u(t) < 300`` µs and ``0 < p(t) < 600`` kPa
  (:data:`~dropfoot.model.parameters.PULSE_WIDTH_LIMITS_US`,
  :data:`~dropfoot.model.parameters.PRESSURE_LIMITS_PA`);
* the RehaStim2 (ScienceMode2 protocol description, github.com/ScienceMode/ScienceMode2):
  current 0-126 mA in 2 mA steps, pulse width 0 or 20-500 µs; pysciencemode's ``Channel``
  says a pulse width below 20 µs is delivered as 20 µs (:data:`DEVICE_PULSE_WIDTH_US`);
* the FES window of eq. (21) as the project reads it (``docs/equations.md`` §5 and §8):
  stimulation only on ``[t_swing, min(t_swing + fes_window, T))``, the controllers' own rule
  (:func:`dropfoot.control.pid.fes_window_flag`). Eq. (21) as printed, ``0 <= t <= t_swing +
  0.5``, is ``fes_window_from = "cycle_start"``.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from dropfoot.errors import UserError
from dropfoot.model.parameters import PRESSURE_LIMITS_PA, PULSE_WIDTH_LIMITS_US
from dropfoot.protocols.sciencemode import CURRENT_MA, CURRENT_STEP_MA, PULSE_WIDTH_US

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["PatientLimits", "LimitSpec", "LIMIT_SPECS", "LimitsError", "load_limits",
           "limits_from_mapping", "DEVICE_PULSE_WIDTH_US", "DEVICE_CURRENT_MA",
           "DEVICE_CURRENT_STEP_MA", "FES_WINDOW_ORIGINS", "EXAMPLE_LIMITS"]

DEVICE_PULSE_WIDTH_US = (float(PULSE_WIDTH_US[0]), float(PULSE_WIDTH_US[1]))
"""Pulse widths the RehaStim2 delivers besides 0 [µs] (:data:`dropfoot.protocols.sciencemode.
PULSE_WIDTH_US`): the supervisor sends 0 instead of anything in (0, 20)."""
DEVICE_CURRENT_MA = (float(CURRENT_MA[0]), float(CURRENT_MA[1]))
"""The RehaStim2's current range [mA] (:data:`dropfoot.protocols.sciencemode.CURRENT_MA`)."""
DEVICE_CURRENT_STEP_MA = float(CURRENT_STEP_MA)
"""The RehaStim2's current resolution [mA]."""
FES_WINDOW_ORIGINS = ("swing", "cycle_start")
"""Where the FES window starts: at toe-off (§3.2, the project's reading) or at the cycle start
(eq. 21 as printed)."""
EXAMPLE_LIMITS = Path(__file__).parent / "data" / "limits-example.toml"
"""The documented example file (every key, with its range and source)."""


class LimitsError(UserError, ValueError):
    """A limits file cannot be used; the message names the file, the key and the allowed
    range."""


@dataclass(frozen=True)
class LimitSpec:
    """One key of the limits file: where it lives, its unit, default and allowed range."""

    table: str
    key: str
    field: str
    """Attribute of :class:`PatientLimits`."""
    unit: str
    description: str
    source: str
    lower: float | None = None
    upper: float | None = None
    lower_open: bool = False
    upper_open: bool = False
    step: float | None = None
    """The value must be a whole multiple of it (the stimulator's current)."""
    kind: str = "number"
    """``number``, ``integer``, ``text`` or ``choice``."""
    choices: tuple[str, ...] = ()
    required: bool = False
    optional: bool = False
    """The limit may be left out: it is then off (None)."""

    @property
    def name(self) -> str:
        """``[table] key``, as the messages name it."""
        return f"[{self.table}] {self.key}"

    def allowed(self) -> str:
        """The allowed range in words, with the unit."""
        if self.kind == "choice":
            return "one of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.kind == "text":
            return "a string"
        low = "" if self.lower is None else f"{_g(self.lower)} {'<' if self.lower_open else '<='} "
        high = "" if self.upper is None else (f" {'<' if self.upper_open else '<='} "
                                              f"{_g(self.upper)}")
        text = f"{low}{self.key}{high}" if (low or high) else "any number"
        if self.kind == "integer":
            text += ", an integer"
        if self.step is not None:
            text += f", in steps of {_g(self.step)}"
        return f"{text} [{self.unit}]" if self.unit not in ("", "1") else text


def _g(value: float) -> str:
    return f"{value:g}"


_PW_MAX = PULSE_WIDTH_LIMITS_US[1]
_P_MAX = PRESSURE_LIMITS_PA[1]

LIMIT_SPECS: tuple[LimitSpec, ...] = (
    LimitSpec("patient", "id", "patient", "", "Who the limits are for (recorded in the run log)",
              "the clinician", kind="text"),
    LimitSpec("stimulation", "current_mA", "current_mA", "mA",
              "Stimulation current (the amplitude; the controller modulates the pulse width)",
              "set per patient by the clinician; RehaStim2: 0-126 mA in 2 mA steps "
              "(ScienceMode2)", lower=DEVICE_CURRENT_MA[0], upper=DEVICE_CURRENT_MA[1],
              step=DEVICE_CURRENT_STEP_MA, required=True),
    LimitSpec("stimulation", "pulse_width_max_us", "pulse_width_max_us", "us",
              "Largest pulse width sent to the stimulator",
              "eq. (18): 0 < u < 300 us; at least the device's 20 us minimum",
              lower=DEVICE_PULSE_WIDTH_US[0], upper=_PW_MAX),
    LimitSpec("stimulation", "pulse_width_slew_us", "pulse_width_slew_us", "us",
              "Largest rise of the pulse width from one tick to the next (falls are never "
              "limited: stopping is the safe direction)",
              "assumed: per patient (a ramp for comfort); at least 20 us, or a ramp from 0 "
              "could never reach the device minimum", lower=DEVICE_PULSE_WIDTH_US[0],
              upper=DEVICE_PULSE_WIDTH_US[1]),
    LimitSpec("stimulation", "per_cycle_max_s", "per_cycle_max_s", "s",
              "Most stimulated time within one gait cycle",
              "assumed: the 0.5 s FES window of §3.2 plus 10 % for timing jitter",
              lower=0.0, upper=5.0, lower_open=True),
    LimitSpec("stimulation", "continuous_max_s", "continuous_max_s", "s",
              "Most stimulated time without a tick of rest",
              "assumed: twice the 0.5 s FES window (no gait cycle of eq. 21 stimulates longer)",
              lower=0.0, upper=10.0, lower_open=True),
    LimitSpec("stimulation", "fes_window_s", "fes_window_s", "s",
              "Length of the FES window from its origin (fes_window_from)",
              "§3.2: 'the first 0.5 s of swing phase' (the controllers' fes_window)",
              lower=0.0, upper=5.0),
    LimitSpec("stimulation", "fes_window_from", "fes_window_from", "",
              "Origin of the FES window: toe-off ('swing') or the cycle start ('cycle_start')",
              "docs/equations.md §5: eq. (21) as printed starts at t = 0; §3.2 at swing onset",
              kind="choice", choices=FES_WINDOW_ORIGINS),
    LimitSpec("pam", "pressure_max_Pa", "pressure_max_Pa", "Pa",
              "PAM gauge pressure at or above which the PAM is vented",
              "eq. (18): 0 < p < 600 kPa (the supply regulator's setting, §4.1)",
              lower=0.0, upper=_P_MAX, lower_open=True),
    LimitSpec("pam", "pressure_over_limit_s", "pressure_over_limit_s", "s",
              "How long the pressure may stay at or above the limit while venting before the "
              "supervisor stops the run",
              "assumed: longer than the ~0.3 s the valves take to fill the PAM "
              "(docs/equations.md §8), so a vent that works clears the limit first",
              lower=0.0, upper=5.0),
    LimitSpec("pam", "inflate_slew", "inflate_slew", "1",
              "Largest rise of the inflate duty from one tick to the next (optional)",
              "assumed: off by default; the controllers switch the valve once per cycle",
              lower=0.0, upper=1.0, lower_open=True, optional=True),
    LimitSpec("sensors", "theta_min_rad", "theta_min_rad", "rad",
              "Smallest plausible ankle angle (plantarflexion negative); beyond it the IMUs "
              "are taken to have failed or slipped",
              "assumed: past the ankle's passive plantarflexion (about 50 deg); -60 deg",
              lower=-math.pi / 2, upper=0.0),
    LimitSpec("sensors", "theta_max_rad", "theta_max_rad", "rad",
              "Largest plausible ankle angle (dorsiflexion positive)",
              "assumed: past the ankle's passive dorsiflexion (about 20-30 deg); 45 deg",
              lower=0.0, upper=math.pi / 2),
    LimitSpec("sensors", "theta_dot_max_rad_s", "theta_dot_max_rad_s", "rad/s",
              "Largest plausible ankle angular speed",
              "assumed: swing speeds are about 3 rad/s (the model's omega_eps note); the "
              "MPU6050 gyro's largest full scale is 2000 deg/s, 35 rad/s [recalled]",
              lower=0.0, upper=100.0, lower_open=True),
    LimitSpec("sensors", "stale_s", "stale_s", "s",
              "Oldest sensor data the supervisor accepts",
              "design: two 25 ms control periods; the board sends at >= 100 Hz",
              lower=0.0, upper=1.0, lower_open=True),
    LimitSpec("links", "errors_max", "link_errors_max", "1",
              "Most CRC or sequence errors tolerated within error_window_s; one more stops "
              "the run", "assumed: an isolated corrupt frame is noise, a burst is a failing link",
              lower=0.0, upper=1000.0, kind="integer"),
    LimitSpec("links", "error_window_s", "link_error_window_s", "s",
              "Window over which link errors are counted", "assumed",
              lower=0.0, upper=60.0, lower_open=True),
)
"""Every key of the limits file, in the order of the example file."""


@dataclass(frozen=True)
class PatientLimits:
    """The safety limits of one patient (see :data:`LIMIT_SPECS` for ranges and sources).

    The defaults are the example file's, except the current, which a file must state.
    """

    current_mA: float = 20.0
    """Stimulation current [mA]."""
    pulse_width_max_us: float = _PW_MAX
    """Largest pulse width [µs]."""
    pulse_width_slew_us: float = _PW_MAX
    """Largest rise of the pulse width per tick [µs] (default: a full step)."""
    per_cycle_max_s: float = 0.55
    """Most stimulated time per gait cycle [s]."""
    continuous_max_s: float = 1.0
    """Most uninterrupted stimulated time [s]."""
    fes_window_s: float = 0.5
    """Length of the FES window [s]."""
    fes_window_from: str = "swing"
    """``swing`` or ``cycle_start``."""
    pressure_max_Pa: float = _P_MAX
    """Venting pressure [Pa]."""
    pressure_over_limit_s: float = 0.5
    """Longest time at or above the pressure limit before SAFE_STOP [s]."""
    inflate_slew: float | None = None
    """Largest rise of the inflate duty per tick (None: no limit)."""
    theta_min_rad: float = -60.0 * math.pi / 180.0
    """Smallest plausible ankle angle [rad]."""
    theta_max_rad: float = 45.0 * math.pi / 180.0
    """Largest plausible ankle angle [rad]."""
    theta_dot_max_rad_s: float = 20.0
    """Largest plausible ankle speed [rad/s]."""
    stale_s: float = 0.05
    """Oldest accepted sensor data [s]."""
    link_errors_max: int = 3
    """CRC/sequence errors tolerated per window."""
    link_error_window_s: float = 1.0
    """Window of the link error count [s]."""
    patient: str = ""
    """Who the limits are for."""

    def __post_init__(self) -> None:
        problems = _problems(self.as_dict(), "limits")
        if problems:
            raise LimitsError("; ".join(problems))

    def as_dict(self) -> dict[str, Any]:
        """``{field: value}`` (for the run log's meta table)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _value_problem(spec: LimitSpec, value: Any) -> str | None:
    """Why ``value`` is not allowed for ``spec``, or None."""
    if spec.kind == "text":
        return None if isinstance(value, str) else "not a string"
    if spec.kind == "choice":
        return None if value in spec.choices else f"{value!r} is not allowed"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{value!r} is not a number"
    if not math.isfinite(value):
        return f"{value!r} is not finite"
    if spec.kind == "integer" and value != int(value):
        return f"{value!r} is not an integer"
    if spec.lower is not None and (value < spec.lower or (spec.lower_open and value == spec.lower)):
        return f"{value!r} is out of range"
    if spec.upper is not None and (value > spec.upper or (spec.upper_open and value == spec.upper)):
        return f"{value!r} is out of range"
    if spec.step is not None and abs(value / spec.step - round(value / spec.step)) > 1e-9:
        return f"{value!r} is not a multiple of {_g(spec.step)}"
    return None


def _typed(spec: LimitSpec, value: Any) -> Any:
    """A checked value as the dataclass holds it (TOML's ``30`` is a float current)."""
    if spec.kind == "integer":
        return int(value)
    return float(value) if spec.kind == "number" else value


def _problems(limits: Mapping[str, Any], origin: str) -> list[str]:
    """Every out-of-range value and every inconsistency between limits (``{field: value}``
    of every field)."""
    problems = []
    for spec in LIMIT_SPECS:
        value = limits[spec.field]
        if value is None and spec.optional:
            continue
        why = _value_problem(spec, value)
        if why:
            problems.append(f"{origin}: {spec.name} = {why}; allowed {spec.allowed()} "
                            f"(source: {spec.source})")
    low, high = limits["theta_min_rad"], limits["theta_max_rad"]
    if not problems and not low < high:
        problems.append(f"{origin}: [sensors] theta_min_rad = {low!r} must be below "
                        f"theta_max_rad = {high!r}")
    return problems


def limits_from_mapping(data: Mapping[str, Any], origin: str = "limits") -> PatientLimits:
    """Limits from the parsed tables of a limits file.

    Parameters
    ----------
    data
        ``{table: {key: value}}`` as :mod:`tomllib` reads the file.
    origin
        What the messages name as the source (the file).

    Raises
    ------
    LimitsError
        Naming every unknown table or key, missing required key and bad value with its allowed
        range.
    """
    by_table: dict[str, dict[str, LimitSpec]] = {}
    for spec in LIMIT_SPECS:
        by_table.setdefault(spec.table, {})[spec.key] = spec
    problems, values = [], {}
    for table, content in data.items():
        if table not in by_table:
            problems.append(f"{origin}: unknown table [{table}] (known: "
                            f"{', '.join(f'[{t}]' for t in by_table)})")
            continue
        if not isinstance(content, Mapping):
            problems.append(f"{origin}: '{table}' must be a table [{table}]")
            continue
        for key, value in content.items():
            known = by_table[table].get(key)
            if known is None:
                problems.append(f"{origin}: unknown key [{table}] {key} (known in [{table}]: "
                                f"{', '.join(by_table[table])})")
                continue
            why = _value_problem(known, value)
            if why:
                problems.append(f"{origin}: {known.name} = {why}; allowed {known.allowed()} "
                                f"(source: {known.source})")
            else:
                values[known.field] = _typed(known, value)
    for spec in LIMIT_SPECS:
        if spec.required and spec.field not in values and not any(
                spec.name in p for p in problems):
            problems.append(f"{origin}: missing {spec.name}; allowed {spec.allowed()} "
                            f"(source: {spec.source})")
    if not problems:  # the checks that need every value (defaults for those not given)
        defaults = {f.name: f.default for f in fields(PatientLimits)}
        problems = _problems({**defaults, **values}, origin)
    if problems:
        raise LimitsError("; ".join(problems))
    return PatientLimits(**values)


def load_limits(path: Path | str) -> PatientLimits:
    """Read and check a per-patient limits file (TOML).

    Parameters
    ----------
    path
        The file (``dropfoot/runtime/data/limits-example.toml`` documents every key).

    Raises
    ------
    LimitsError
        The file is unreadable or not TOML, or a table or key is unknown, a required key is
        missing or a value is out of its range: the message names the file, the key and the
        allowed range.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LimitsError(f"limits file {path}: cannot be read ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LimitsError(f"limits file {path}: not valid TOML ({exc})") from None
    return limits_from_mapping(data, origin=f"limits file {path}")
