"""The virtual patient behind the device emulators: the plant and gait FMUs stepped in (scaled)
real time, seen through two IMUs and a pressure sensor (``docs/virtual-patient.md``).

Wiring
    The orthosis of :mod:`dropfoot.system.orthosis` without its controller
    (:data:`PATIENT_CONNECTIONS`): muscle, PAM with valves and ankle coupled as in
    :mod:`dropfoot.system.plant`, the ankle's angle into the gait environment, the gait's contact
    inputs into the ankle. What the controller drove becomes the master's external inputs
    (:data:`COMMAND_INPUTS`): the stimulator's pulse width and the I/O board's valve duties;
    ``ankle.torque_ext`` is 0.
Step
    :class:`cosim.master.Session` at ``base_step`` (default :data:`PATIENT_BASE_STEP`, 1 ms,
    not the 5 ms of ``dropfoot.fmi.build.DEFAULT_MACRO_STEP``): a command reaches the plant
    at the next macro step, so the step is the time resolution of the emulated devices, and
    5 ms would shift a 25 ms controller period's commands by up to a fifth of it; the board's
    sensor frames (>= 100 Hz) would also see the plant up to 5 ms stale. The coupling error
    shrinks with the step too (0.39 deg at 5 ms, 0.057 deg at 2.5 ms on the default plant, per
    ``DEFAULT_MACRO_STEP``'s docstring). 1 ms costs 0.13-0.15 s of one core per simulated
    second sampled at 100 Hz (measured: 10 s seated 1.3 s, walking 1.5 s; 5 ms: 0.5-0.6 s),
    enough for real time on a shared core and for a ``clock_scale`` of a few.
Clock
    :meth:`VirtualPatient.sample` (``now``: wall seconds, monotonic) first advances the model
    to ``(now - t0) * clock_scale`` simulation seconds, on the ``base_step`` grid, never
    backwards. An advance longer than ``max_advance`` simulation seconds (the host stalled) is
    cut to it and counted in :attr:`VirtualPatient.overruns`; the time not simulated is dropped
    (``t0`` moves), so the patient does not race to catch up.
Standing phase
    For the first ``standing_time`` seconds the patient stands still for the runtime's IMU
    calibration: theta = 0, shank vertical, foot flat, heel on the ground. The plant is not
    stepped (it starts from its initial state when standing ends) and commands have no effect
    then, though they are recorded.
Sensors
    Pitch angles in the sagittal plane, both in the sense of dorsiflexion, so that
    ``theta = foot_pitch - shank_pitch`` (foot pitch 0 with the sole horizontal, shank pitch 0
    with the shank vertical). Each IMU adds its mount offset (seeded, uniform within
    ``mount_offset_amplitude``, fixed for the session) and, if asked, uniform noise within
    ``noise_amplitude / 2`` (seeded, per macro step, :func:`dropfoot.model.gait.imu_noise`):
    the measured ankle angle is then within ``noise_amplitude`` of theta, the paper's ±1.8°
    accuracy of theta (:data:`IMU_ACCURACY`). The gait FMU's own noise is off: here the host
    measures the angle. Rates carry no noise.
Shank
    Seated (the triggered experiment of §4.4, the default): the shank hangs vertical. Walking
    (periodic gait): :func:`shank_trajectory`, an assumed shape, not fitted to data.
Stimulation current
    The muscle model's input is the pulse width at the fixed current its recruitment was
    identified at. A pulse at another current is mapped to the pulse width of the same charge
    at that current, capped there (:func:`effective_pulse_width`, an assumption).
"""
from __future__ import annotations

import json
import math
import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from cosim.master import Master, Session
from cosim.ssp import Component, System
from dropfoot.errors import SettingsError
from dropfoot.io.outputs import PATIENT_CSV, PATIENT_JSON
from dropfoot.model.gait import imu_noise
from dropfoot.model.parameter_sets import ParameterSet
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.system.orthosis import CONTROLLER, ORTHOSIS_CONNECTIONS
from dropfoot.system.parameter_checks import validate_parameters
from dropfoot.system.parameter_files import load_parameter_set
from dropfoot.system.plant import PLANT_COMPONENTS

__all__ = ["PatientSample", "PatientOptions", "VirtualPatient", "PATIENT_CONNECTIONS",
           "COMMAND_INPUTS", "PATIENT_BASE_STEP", "IMU_ACCURACY", "MODES",
           "effective_pulse_width", "shank_trajectory", "patient_system",
           "write_patient_record"]

PATIENT_BASE_STEP = 1e-3
"""Default macro step of the patient [s] (see the module docstring for why not 5 ms)."""
IMU_ACCURACY = math.radians(1.8)
"""The IMUs' accuracy of theta, ±1.8° (paper §2, as ``gait.noise_amplitude``'s source)."""
MODES = ("seated", "walking")
"""``seated``: triggered cycles (gait ``triggered = 1``, §4.4); ``walking``: periodic gait."""
SHANK_AT_HEEL_STRIKE = math.radians(25.0)
SHANK_AT_TOE_OFF = math.radians(-50.0)
"""Walking: the shank's pitch at heel strike and at toe-off, rounded typical adult values
(shank inclination = hip flexion - knee flexion: about 30° - 5° at initial contact and
-10° - 40° at toe-off); an assumption, not fitted to data."""
HEEL_RISE = 0.3
"""Walking: the heel leaves the ground at this fraction of the cycle (terminal stance begins
with heel rise at about 30 % of the cycle in the usual gait phases); an assumption."""

PATIENT_CONNECTIONS = tuple(c for c in ORTHOSIS_CONNECTIONS
                            if CONTROLLER not in (c.start_component, c.end_component))
"""The orthosis wiring without the controller's wires (one list: :mod:`dropfoot.system`)."""
COMMAND_INPUTS = ("muscle.pulse_width", "pam_valve.valve_inflate", "pam_valve.valve_exhaust")
"""The inputs the controller drove in the orthosis: here set by the emulated devices."""
_RECORD = ("ankle.theta", "ankle.theta_dot", "pam_valve.pressure", "gait.cycle_time",
           "gait.cycle_index", "muscle.fitness", "muscle.activation")
_COLUMNS = ("time", "plant_time", "standing", "theta", "theta_dot", "pressure", "pulse_width",
            "pulse_width_command", "current", "valve_inflate", "valve_exhaust", "cycle_time",
            "cycle_index", "fitness", "activation")
_UNITS = {"time": "s", "plant_time": "s", "standing": "1", "theta": "rad", "theta_dot": "rad/s",
          "pressure": "Pa", "pulse_width": "us", "pulse_width_command": "us", "current": "mA",
          "valve_inflate": "1", "valve_exhaust": "1", "cycle_time": "s", "cycle_index": "1",
          "fitness": "1", "activation": "1"}
_GRID_TOL = 1e-9



@dataclass(frozen=True)
class PatientSample:
    """What the sensors see at one instant (angles in rad, rates in rad/s)."""

    t: float
    """Simulation time since ``t0`` [s] (the standing phase included)."""
    shank_pitch: float
    """Shank IMU pitch, with its mount offset and noise."""
    foot_pitch: float
    """Foot IMU pitch, with its mount offset and noise."""
    shank_rate: float
    """Shank IMU pitch rate (no noise)."""
    foot_rate: float
    """Foot IMU pitch rate: the shank's plus the ankle's."""
    pressure: float
    """PAM gauge pressure [Pa]."""
    footswitch: bool
    """Heel contact: walking stance to heel rise, and while standing; never when seated."""
    theta: float
    """The true ankle angle (not sent to the host; for the record)."""


@dataclass(frozen=True)
class PatientOptions:
    """How to build a :class:`VirtualPatient` (``dropfoot device-sim``'s options).

    Attributes
    ----------
    fmu_dir
        Folder with ``muscle.fmu``, ``pam_valve.fmu``, ``ankle.fmu`` and ``gait.fmu``
        (``dropfoot build``, or :func:`dropfoot.fmi.library.ensure_fmus` first).
    parameter_set
        A built-in set (``physiological``, ``paper-fit``), an ``.ssv`` path or a
        :class:`~dropfoot.model.parameter_sets.ParameterSet`; its controller values are not used.
    overrides
        ``{component: {parameter: value}}`` on top of the set (SI units, as ``--set``).
        ``gait.triggered`` and ``gait.noise_amplitude`` are the patient's (``mode``,
        ``noise_amplitude``): refused here, and a set's values of them are replaced.
    mode
        ``seated`` (triggered cycles, the paper's experiment; default) or ``walking``.
    clock_scale
        Simulation seconds per wall second (> 0).
    base_step
        Macro step [s].
    noise_amplitude
        Bound of the error of the measured ankle angle [rad] (each IMU: half of it); 0 turns the
        noise off, :data:`IMU_ACCURACY` is the paper's.
    seed
        Seed of the noise and of the mount offsets (an integer >= 0).
    mount_offset_amplitude
        Bound of each IMU's mount offset [rad], drawn once from ``seed``.
    standing_time
        Standing phase before the gait starts [s], a multiple of ``base_step``.
    calibrated_current_mA
        The current the muscle model's recruitment holds for [mA] (see
        :func:`effective_pulse_width`).
    max_advance
        Largest advance of one call [s of simulation]; a longer one counts as an overrun.
    record_interval
        Spacing of the rows of :meth:`VirtualPatient.history` [s], a multiple of ``base_step``.
    """

    fmu_dir: str | Path = "build/fmus"
    parameter_set: str | Path | ParameterSet = "physiological"
    overrides: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    mode: str = "seated"
    clock_scale: float = 1.0
    base_step: float = PATIENT_BASE_STEP
    noise_amplitude: float = 0.0
    seed: int = 1
    mount_offset_amplitude: float = math.radians(5.0)
    standing_time: float = 2.0
    calibrated_current_mA: float = 40.0
    max_advance: float = 0.1
    record_interval: float = 5e-3


def effective_pulse_width(pulse_width_us: float, current_mA: float, active: bool,
                          calibrated_current_mA: float) -> float:
    """The pulse width [us] the muscle model receives for a stimulator's pulse.

    ``pulse_width * min(current / calibrated_current, 1)`` when ``active``, else 0.

    Assumption: the model's recruitment is a function of pulse width at the one current it was
    identified at (the paper modulates pulse width only). Recruitment grows with the charge
    per pulse, current times width, so a lower current is mapped to the shorter pulse of the
    same charge at the calibrated current. A higher current is capped at it: the model was not
    identified there, and the cap never makes a patient stronger than identified.
    """
    if not active or current_mA <= 0.0:
        return 0.0
    return pulse_width_us * min(current_mA / calibrated_current_mA, 1.0)


def shank_trajectory(cycle_time: float, cycle_period: float,
                     t_swing: float) -> tuple[float, float]:
    """Walking: the shank's pitch [rad] and rate [rad/s] at ``cycle_time`` (an assumption).

    One cosine, time-warped so that the shank rotates forward through stance, from
    :data:`SHANK_AT_HEEL_STRIKE` at heel strike to :data:`SHANK_AT_TOE_OFF` at toe-off
    (``t_swing``), and back through swing: ``m + a cos(phi)`` with ``phi`` going from 0 to pi
    over stance and from pi to 2 pi over swing. The rate is continuous (zero at heel strike and
    toe-off); the swing is the faster half, as in gait.
    """
    mean = 0.5 * (SHANK_AT_HEEL_STRIKE + SHANK_AT_TOE_OFF)
    amplitude = 0.5 * (SHANK_AT_HEEL_STRIKE - SHANK_AT_TOE_OFF)
    c = min(max(cycle_time, 0.0), cycle_period)
    if c < t_swing:
        rate_of_phase = math.pi / t_swing
        phase = c * rate_of_phase
    else:
        rate_of_phase = math.pi / (cycle_period - t_swing)
        phase = math.pi + (c - t_swing) * rate_of_phase
    return mean + amplitude * math.cos(phase), -amplitude * math.sin(phase) * rate_of_phase


def _grid(value: float, step: float, name: str) -> int:
    n = round(value / step)
    if abs(n * step - value) > _GRID_TOL * max(1.0, abs(value)):
        raise SettingsError(f"{name} = {value!r} s is not a multiple of base_step = {step!r} s")
    return int(n)


def _finite(value: Any, name: str, low: float, high: float = math.inf,
            low_open: bool = False) -> float:
    """``value`` as a float in ``[low, high]`` (``(low, high]`` if ``low_open``)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    inside = (number > low if low_open else number >= low) and number <= high
    if isinstance(value, bool) or not (math.isfinite(number) and inside):
        left = "(" if low_open else "["
        right = "]" if math.isfinite(high) else ")"
        raise SettingsError(f"{name} = {value!r}: allowed {left}{low:g}, {high:g}{right}")
    return number


def check_options(options: PatientOptions) -> None:
    """Refuse bad options, naming the field and its allowed range (:class:`SettingsError`)."""
    if options.mode not in MODES:
        raise SettingsError(f"mode = {options.mode!r}: allowed {', '.join(MODES)}")
    _finite(options.clock_scale, "clock_scale", 0.0, 1e3, low_open=True)
    _finite(options.base_step, "base_step", 0.0, 0.025, low_open=True)
    _finite(options.noise_amplitude, "noise_amplitude", 0.0, 0.2)
    _finite(options.mount_offset_amplitude, "mount_offset_amplitude", 0.0, math.radians(30.0))
    _finite(options.standing_time, "standing_time", 0.0, 3600.0)
    _finite(options.calibrated_current_mA, "calibrated_current_mA", 0.0, 130.0, low_open=True)
    _finite(options.max_advance, "max_advance", 0.0, 60.0, low_open=True)
    _finite(options.record_interval, "record_interval", 0.0, 60.0, low_open=True)
    seed = options.seed
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SettingsError(f"seed = {seed!r}: allowed an integer >= 0")
    _grid(options.standing_time, options.base_step, "standing_time")
    if _grid(options.record_interval, options.base_step, "record_interval") < 1:
        raise SettingsError("record_interval must be at least base_step")
    if options.max_advance < options.base_step:
        raise SettingsError(f"max_advance = {options.max_advance!r} s: allowed >= base_step "
                            f"({options.base_step!r} s)")
    gait = options.overrides.get("gait", {})
    for own, instead in (("triggered", "mode"), ("noise_amplitude", "noise_amplitude")):
        if own in gait:
            raise SettingsError(f"gait.{own} is the patient's: set the option '{instead}'")


def patient_parameters(options: PatientOptions) -> dict[str, dict[str, float]]:
    """``{component: {parameter: value}}`` bound in the patient's FMUs: the set's values (no
    controller), the overrides, the gait mode and the gait FMU's noise off.

    Raises
    ------
    dropfoot.errors.ParameterSetError, dropfoot.model.parameters.ParameterError
        A bad or placeholder set, bad overrides.
    """
    params = load_parameter_set(options.parameter_set).without_controller()
    values = params.overrides()
    for own in ("triggered", "noise_amplitude"):  # the patient's: replaced below
        values.get("gait", {}).pop(own, None)
    for component, named in options.overrides.items():
        values.setdefault(component, {}).update({k: float(v) for k, v in named.items()})
    values.pop(CONTROLLER, None)
    validate_parameters(values, None)  # checks a periodic gait: the mode is added after
    values.setdefault("gait", {}).update(
        triggered=1.0 if options.mode == "seated" else 0.0, noise_amplitude=0.0)
    return values


def patient_system(fmu_dir: Path | str, parameters: Mapping[str, Mapping[str, float]],
                   name: str = "patient") -> System:
    """The gait environment and the plant, wired by :data:`PATIENT_CONNECTIONS`."""
    fmu_dir = Path(fmu_dir).resolve()
    components = {c: Component(c, str(fmu_dir / f"{c}.fmu"), dict(parameters.get(c, {})))
                  for c in ("gait", *PLANT_COMPONENTS)}
    return System(name, components, list(PATIENT_CONNECTIONS))


class VirtualPatient:
    """The plant and gait FMUs behind the emulated stimulator and I/O board (module docstring).

    Thread-safe: every public method holds one lock, so the two emulators' threads may call it.
    The ``now`` arguments are wall times [s] on one monotonic clock (``time.monotonic``).

    Parameters
    ----------
    options
        What to simulate (:class:`PatientOptions`).
    t0
        Wall time of simulation time 0; default the ``now`` of the first call given one.

    Attributes
    ----------
    overruns
        Calls whose advance was cut to ``max_advance``.
    mount_offsets
        ``(shank, foot)`` mount offsets [rad].
    """

    def __init__(self, options: PatientOptions, t0: float | None = None):
        check_options(options)
        self.options = options
        self.parameters = patient_parameters(options)
        self.gait = make_params(GAIT, self.parameters["gait"])
        self._h = float(options.base_step)
        self._standing_steps = _grid(options.standing_time, self._h, "standing_time")
        self._record_every = _grid(options.record_interval, self._h, "record_interval")
        self._max_steps = max(1, math.floor(options.max_advance / self._h + _GRID_TOL))
        seed, amplitude = options.seed, options.mount_offset_amplitude
        self.mount_offsets = (imu_noise(4 * seed + 2, 0, amplitude),
                              imu_noise(4 * seed + 2, 1, amplitude))
        self.overruns = 0
        self.command_lateness: list[float] = []
        """Per timed stimulation command: when it took effect minus when it arrived [s]."""
        self._t0 = t0
        self._n = 0  # patient steps since t0, the standing phase included
        self._command = (0.0, 0.0, False)  # pulse width [us], current [mA], active
        self._applied = {name: 0.0 for name in COMMAND_INPUTS}
        self._rows: list[tuple[float, ...]] = []
        self._lock = threading.Lock()
        inputs = {**self._applied, "ankle.torque_ext": 0.0}
        system = patient_system(options.fmu_dir, self.parameters)
        self._master = Master(system, self._h, inputs=inputs, record=list(_RECORD))
        try:
            self._session: Session = self._master.session()
        except BaseException:
            self._master.close()
            raise

    @classmethod
    def from_options(cls, options: PatientOptions | None = None, *, t0: float | None = None,
                     **fields: Any) -> "VirtualPatient":
        """A patient from ``options`` (default :class:`PatientOptions`) with ``fields``
        replaced, e.g. ``VirtualPatient.from_options(mode="walking", clock_scale=2.0)``.

        Raises
        ------
        SettingsError
            A bad option (the message names it and its allowed range).
        dropfoot.errors.ParameterSetError, dropfoot.model.parameters.ParameterError
            A bad parameter set or override.
        cosim.errors.WiringError
            Missing or mismatched FMUs in ``fmu_dir``.
        """
        base = options or PatientOptions()
        unknown = sorted(set(fields) - set(PatientOptions.__dataclass_fields__))
        if unknown:
            raise SettingsError(f"unknown patient option(s) {', '.join(unknown)} (known: "
                                f"{', '.join(PatientOptions.__dataclass_fields__)})")
        return cls(replace(base, **fields), t0=t0)

    # -- commands -------------------------------------------------------------------------------
    def set_stimulation(self, pulse_width_us: float, current_mA: float, active: bool, *,
                        now: float | None = None) -> None:
        """The stimulator's pulse from now on: width [us], current [mA], channel running.

        With ``now`` the model is first advanced to it (exact timing); without, the command
        applies from the patient's current time, the last ``sample``.
        """
        width = _finite(pulse_width_us, "pulse_width_us", 0.0, 1000.0)
        current = _finite(current_mA, "current_mA", 0.0, 130.0)
        with self._lock:
            if now is not None:
                self._advance(now)
                self._note_lateness(now)
            self._command = (width, current, bool(active))
            self._apply("muscle.pulse_width", effective_pulse_width(
                width, current, bool(active), self.options.calibrated_current_mA))

    def set_valves(self, inflate_duty: float, exhaust_duty: float, *,
                   now: float | None = None) -> None:
        """The valves' PWM duties (0..1) from now on (``now`` as in :meth:`set_stimulation`)."""
        inflate = _finite(inflate_duty, "inflate_duty", 0.0, 1.0)
        exhaust = _finite(exhaust_duty, "exhaust_duty", 0.0, 1.0)
        with self._lock:
            if now is not None:
                self._advance(now)
            self._apply("pam_valve.valve_inflate", inflate)
            self._apply("pam_valve.valve_exhaust", exhaust)

    def _note_lateness(self, now: float) -> None:
        """How much later than ``now`` a stimulation command takes effect [s of simulation]:
        the grid step (up to ``base_step`` early) and, when another thread advanced the model
        past ``now`` first, the time it ran ahead (late)."""
        assert self._t0 is not None
        self.command_lateness.append(self.t - (now - self._t0) * self.options.clock_scale)

    def _apply(self, name: str, value: float) -> None:
        if self._applied[name] != value:
            self._applied[name] = value
            self._session.set_input(name, value)

    # -- time -----------------------------------------------------------------------------------
    def start(self, now: float) -> None:
        """Make wall time ``now`` simulation time 0 (before the first call with a ``now``)."""
        with self._lock:
            if self._t0 is not None:
                raise RuntimeError("the patient's clock is already started")
            self._t0 = float(now)

    @property
    def t(self) -> float:
        """Simulation time [s] since ``t0``."""
        return self._n * self._h

    @property
    def t0(self) -> float | None:
        """Wall time [s] of simulation time 0 (None before the clock started); a later value
        after an overrun dropped wall time (``max_advance``)."""
        with self._lock:
            return self._t0

    def _advance(self, now: float) -> None:
        """Step to ``(now - t0) * clock_scale`` (grid, never backwards, at most max_advance)."""
        now = float(now)
        if not math.isfinite(now):
            raise ValueError(f"now = {now!r}: allowed a finite wall time [s]")
        if self._t0 is None:
            self._t0 = now
        target = (now - self._t0) * self.options.clock_scale / self._h
        n = math.floor(target + _GRID_TOL * max(1.0, abs(target))) - self._n
        if n <= 0:
            return
        if n > self._max_steps:
            self.overruns += 1
            # drop the wall time not simulated: the patient then follows the clock again
            self._t0 += (n - self._max_steps) * self._h / self.options.clock_scale
            n = self._max_steps
        for _ in range(n):
            if self._n % self._record_every == 0:
                self._record()
            if self._n >= self._standing_steps:
                self._session.step()
            self._n += 1

    # -- sensors --------------------------------------------------------------------------------
    def sample(self, now: float) -> PatientSample:
        """Advance the model to wall time ``now``, then what the sensors see."""
        with self._lock:
            self._advance(now)
            return self._sample()

    def _plant(self) -> dict[str, float]:
        values = self._session.values()
        if self._n < self._standing_steps:  # standing: the calibration posture
            values.update({"ankle.theta": 0.0, "ankle.theta_dot": 0.0})
        return values

    def _sample(self) -> PatientSample:
        values = self._plant()
        standing = self._n < self._standing_steps
        theta, theta_dot = values["ankle.theta"], values["ankle.theta_dot"]
        shank, shank_rate, heel = 0.0, 0.0, standing
        if self.options.mode == "walking" and not standing:
            cycle_time = values["gait.cycle_time"]
            shank, shank_rate = shank_trajectory(cycle_time, self.gait.cycle_period,
                                                 self.gait.t_swing)
            heel = cycle_time < HEEL_RISE * self.gait.cycle_period
        seed, half = self.options.seed, 0.5 * self.options.noise_amplitude
        shank_noise = imu_noise(4 * seed, self._n, half)
        foot_noise = imu_noise(4 * seed + 1, self._n, half)
        return PatientSample(
            t=self.t,
            shank_pitch=shank + self.mount_offsets[0] + shank_noise,
            foot_pitch=shank + theta + self.mount_offsets[1] + foot_noise,
            shank_rate=shank_rate, foot_rate=shank_rate + theta_dot,
            pressure=values["pam_valve.pressure"], footswitch=heel, theta=theta)

    # -- record ---------------------------------------------------------------------------------
    def _record(self) -> None:
        values = self._plant()
        standing = self._n < self._standing_steps
        plant_time = math.nan if standing else (self._n - self._standing_steps) * self._h
        width, current, _ = self._command
        self._rows.append((
            self.t, plant_time, float(standing), values["ankle.theta"],
            values["ankle.theta_dot"], values["pam_valve.pressure"],
            self._applied["muscle.pulse_width"], width, current,
            self._applied["pam_valve.valve_inflate"], self._applied["pam_valve.valve_exhaust"],
            values["gait.cycle_time"], values["gait.cycle_index"], values["muscle.fitness"],
            values["muscle.activation"]))

    def history(self) -> pd.DataFrame:
        """The true trajectory, a row every ``record_interval`` of the steps taken so far.

        Columns: ``time`` (since ``t0``), ``plant_time`` (NaN while standing), ``standing``,
        ``theta``, ``theta_dot``, ``pressure``, ``pulse_width`` (applied to the model),
        ``pulse_width_command`` and ``current`` (as commanded), ``valve_inflate``,
        ``valve_exhaust``, the gait FMU's ``cycle_time`` and ``cycle_index``, and the muscle's
        ``fitness`` and ``activation`` (what the MPC's estimator estimates); each row holds the
        state at its time and the commands applied from then.
        ``attrs["units"]`` gives the units (SI; pulse widths in us, current in mA).
        """
        with self._lock:
            df = pd.DataFrame(self._rows, columns=list(_COLUMNS))
        df.attrs["units"] = dict(_UNITS)
        return df

    # -- resources ------------------------------------------------------------------------------
    def close(self) -> None:
        """Free the FMU instances and their extracted files (idempotent)."""
        with self._lock:
            self._session.close()
            self._master.close()

    def __enter__(self) -> "VirtualPatient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _lateness_summary(lateness: list[float]) -> dict[str, float | int]:
    """Count, median, 99th percentile and largest of the stimulation commands' lateness."""
    if not lateness:
        return {"count": 0}
    ordered = sorted(lateness)
    return {"count": len(ordered), "p50": ordered[len(ordered) // 2],
            "p99": ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))],
            "max": ordered[-1]}


def write_patient_record(patient: VirtualPatient, folder: Path | str) -> tuple[Path, Path]:
    """Write :data:`~dropfoot.io.outputs.PATIENT_CSV` (the history) and
    :data:`~dropfoot.io.outputs.PATIENT_JSON` (its clock) into ``folder``, each whole or not at
    all (written aside, then renamed)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    options = patient.options
    clock = {"t0_monotonic": patient.t0, "clock_scale": options.clock_scale,
             "base_step": options.base_step, "record_interval": options.record_interval,
             "standing_time": options.standing_time, "overruns": patient.overruns,
             "stimulation_lateness": _lateness_summary(patient.command_lateness)}
    paths = folder / PATIENT_CSV, folder / PATIENT_JSON
    partial = [path.with_name(f".{path.name}.partial") for path in paths]
    patient.history().to_csv(partial[0], index=False)
    partial[1].write_text(json.dumps(clock, indent=1) + "\n", encoding="utf-8")
    for aside, path in zip(partial, paths):
        os.replace(aside, path)
    return paths
