"""The safety supervisor: a pure state machine between the controller and the devices.

The loop calls :meth:`Supervisor.tick` once per control period with what it measured, what the
controller asked for and what the links reported; the supervisor returns the commands to send.
No command reaches a device any other way, so no controller can bypass the limits.

States (latched, in this order only)::

    INIT --arm()--> ARMED --first gait cycle--> RUN
      \\______________\\________________________\\--any fault--> SAFE_STOP (never left)

* INIT: the links come up; the commands are the safe ones. :meth:`Supervisor.arm` moves to
  ARMED after a tick with fresh, plausible data and no fault.
* ARMED: every check runs and the controller is already called, but the commands stay safe
  until the first gait cycle starts (the loop passes ``cycle_time=None`` before it).
* RUN: the controller's commands are sent, clamped by the rules below.
* SAFE_STOP: stimulation off (pulse width 0, current 0), inflate valve closed, exhaust valve
  open, from the very tick the fault is seen, for ever.

Rules of a RUN tick (each clamp that changes a command is named in
:attr:`TickResult.clamps`):

* eq. (18): ``0 <= pulse width <= pulse_width_max_us`` (``pulse_width_range``), each valve
  duty in ``[0, 1]`` (``valve_range``); a NaN or infinite output is a fault, not clamped;
* eq. (21), the FES window: stimulation only for ``cycle_time`` in
  ``[t_swing, min(t_swing + fes_window_s, T))`` (the controllers' rule,
  :func:`~dropfoot.control.pid.fes_window_flag`), or in ``[0, min(t_swing + fes_window_s, T))``
  for eq. (21) as printed (``fes_window_from = "cycle_start"``) (``fes_window``; ``no_cycle``
  before the first cycle);
* the stimulated time per cycle and without rest stays within ``per_cycle_max_s`` and
  ``continuous_max_s`` (``per_cycle_cap``, ``continuous_cap``; counted in ticks of
  ``sample_period``, the ticks a late loop skipped included while it stimulated; a cycle
  starts when ``cycle_time`` decreases);
* the pulse width rises by at most ``pulse_width_slew_us`` per tick (``pulse_width_slew``);
  it may always fall;
* a pulse width in (0, 20) µs is sent as 0 (``device_minimum``): the RehaStim2 would deliver
  20 µs;
* the current is the patient's ``current_mA`` while the pulse width is above 0, else 0;
* never both valves: ``inflate + exhaust <= 1``, the exhaust wins (``both_valves``); the
  inflate duty rises by at most ``inflate_slew`` per tick when that limit is set
  (``valve_slew``);
* a pressure at or above ``pressure_max_Pa`` vents the PAM (inflate 0, exhaust 1,
  ``pressure_vent``); still there after ``pressure_over_limit_s``: a fault.

Faults (any state but SAFE_STOP; each is a reason of :attr:`Supervisor.reasons`): sensor data
older than ``stale_s`` or missing after INIT, a non-finite or implausible angle, speed or
pressure, non-finite controller outputs or none at all (a controller fault), more than
``link_errors_max`` CRC/sequence errors within ``link_error_window_s``, and every other
:class:`Fault` the loop reports (stimulator error or missing acknowledgement, controller
fault, SIGINT/SIGTERM, operator stop).
"""
from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

from dropfoot.control.laws import CONTROLLER_OUTPUTS
from dropfoot.control.pid import fes_window_flag
from dropfoot.model.parameters import SAMPLE_PERIOD
from dropfoot.runtime.limits import DEVICE_PULSE_WIDTH_US, PatientLimits

__all__ = ["State", "Fault", "Commands", "SAFE_COMMANDS", "Observation", "TickResult",
           "Supervisor", "COUNTED_FAULTS", "COMMAND_OUTPUTS"]


class State(str, enum.Enum):
    """The supervisor's states (their values are what the run log stores)."""

    INIT = "INIT"
    ARMED = "ARMED"
    RUN = "RUN"
    SAFE_STOP = "SAFE_STOP"


COUNTED_FAULTS = frozenset({"crc", "sequence"})
"""Fault kinds that are counted against ``link_errors_max``; every other kind stops at once."""

COMMAND_OUTPUTS = tuple(s.name for s in CONTROLLER_OUTPUTS)
"""The controller outputs the supervisor reads (the controller interface's, docs/interface.md)."""


@dataclass(frozen=True)
class Fault:
    """A fault reported by a link or by the loop.

    ``kind``: ``crc`` or ``sequence`` (counted, :data:`COUNTED_FAULTS`); ``stimulator``
    (error or missing acknowledgement), ``board``, ``controller``, ``signal`` (SIGINT,
    SIGTERM), ``operator``, or any other word (each stops the run at once).
    """

    kind: str
    detail: str = ""

    def __str__(self) -> str:
        return f"{self.kind}: {self.detail}" if self.detail else self.kind


@dataclass(frozen=True)
class Commands:
    """What the devices are told for one tick, in device units."""

    pulse_width_us: float
    current_mA: float
    inflate: float
    """Inflate valve duty over the period [0..1]."""
    exhaust: float
    """Exhaust valve duty over the period [0..1]."""

    @property
    def stimulating(self) -> bool:
        """True when a pulse goes out (pulse width and current above 0)."""
        return self.pulse_width_us > 0.0 and self.current_mA > 0.0


SAFE_COMMANDS = Commands(0.0, 0.0, 0.0, 1.0)
"""Stimulation off, inflate valve closed, exhaust valve open (the PAM vents)."""


@dataclass(frozen=True)
class Observation:
    """What the supervisor is told at one tick.

    Attributes
    ----------
    now
        Monotonic time of the tick [s].
    cycle_time
        Time into the current gait cycle [s]; None before the first cycle starts.
    theta, theta_dot, pressure
        Measured ankle angle [rad], angular velocity [rad/s], PAM gauge pressure [Pa]; None
        when nothing has been received yet.
    sensor_age
        Age of that sensor data at ``now`` [s] (None: nothing received yet).
    outputs
        The controller's raw outputs by name (:data:`COMMAND_OUTPUTS`), or None when the
        controller failed this tick.
    faults
        Faults the links and the loop report this tick.
    """

    now: float
    cycle_time: float | None = None
    theta: float | None = None
    theta_dot: float | None = None
    pressure: float | None = None
    sensor_age: float | None = None
    outputs: Mapping[str, float] | None = None
    faults: Sequence[Fault] = ()


@dataclass(frozen=True)
class TickResult:
    """The supervisor's answer for one tick."""

    commands: Commands
    state: State
    reasons: tuple[str, ...]
    """The faults found at this tick (the ones that stopped the run on the tick it stopped)."""
    clamps: tuple[str, ...]
    """The rules that changed a controller command this tick (see the module docstring)."""
    previous_state: State
    """The state before this tick (differs from :attr:`state` on a transition)."""


_TOLERANCE = 1e-9
"""Round-off allowed when stimulated time is compared with its caps [s]."""


class Supervisor:
    """The safety supervisor of one run (see the module docstring for states and rules).

    Parameters
    ----------
    limits
        The patient's limits.
    cycle_period, t_swing
        The gait timing [s] (the controller's ``cycle_period`` and ``t_swing``): the FES
        window is defined on it.
    sample_period
        The control period [s]: each stimulated tick counts this long against the caps.
    window
        Replaces the FES window of eq. (21) for a run that is not gait (``dropfoot runtime
        --protocol identification``): ``window(cycle_time)`` says where stimulation is allowed,
        ``cycle_time`` then being the time into the protocol's trial (every other rule holds
        as in gait, the caps counted per trial).
    """

    def __init__(self, limits: PatientLimits, cycle_period: float, t_swing: float,
                 sample_period: float = SAMPLE_PERIOD,
                 window: Callable[[float], bool] | None = None) -> None:
        if not 0.0 < t_swing < cycle_period:
            raise ValueError(f"gait timing: allowed 0 < t_swing ({t_swing!r} s) < cycle_period "
                             f"({cycle_period!r} s)")
        if not sample_period > 0.0:
            raise ValueError(f"sample_period = {sample_period!r} s: allowed > 0")
        self.limits = limits
        self.cycle_period = float(cycle_period)
        self.t_swing = float(t_swing)
        self.sample_period = float(sample_period)
        self.window = window
        self.state = State.INIT
        self.reasons: list[str] = []
        """Why the run stopped (latched; empty until SAFE_STOP)."""
        self._last: Commands = SAFE_COMMANDS
        self._last_cycle_time: float | None = None
        self._last_now: float | None = None
        self._cycle_ticks = 0
        self._continuous_ticks = 0
        self._over_pressure_since: float | None = None
        self._link_errors: deque[float] = deque()
        self._healthy = False

    # -- operator actions -------------------------------------------------------------------
    def arm(self) -> bool:
        """INIT -> ARMED, if the last tick had fresh, plausible data and no fault.

        Returns
        -------
        bool
            True when the supervisor is ARMED (or already past it, not stopped).
        """
        if self.state is State.INIT and self._healthy:
            self.state = State.ARMED
        return self.state in (State.ARMED, State.RUN)

    def stop(self, reason: str) -> Commands:
        """Latch SAFE_STOP now (an operator stop, a signal caught outside a tick)."""
        self._stop([reason])
        return SAFE_COMMANDS

    # -- the tick ---------------------------------------------------------------------------
    def tick(self, obs: Observation) -> TickResult:
        """Check one tick and return the commands to send.

        Never raises for bad values: whatever the observation holds, the commands are within
        the limits, and safe once SAFE_STOP is reached.
        """
        before = self.state
        if self.state is State.SAFE_STOP:
            return TickResult(SAFE_COMMANDS, self.state, (), (), before)
        self._count_gap(obs.now)
        reasons = self._sensor_faults(obs) + self._controller_faults(obs.outputs)
        reasons += self._link_faults(obs.now, obs.faults)
        if not reasons:
            reasons += self._pressure_faults(obs.now, obs.pressure)
        commands: Commands = SAFE_COMMANDS
        clamps: list[str] = []
        if not reasons:
            if self.state is State.ARMED and obs.cycle_time is not None:
                self.state = State.RUN
            if self.state is State.RUN:
                assert obs.outputs is not None and obs.pressure is not None  # checked above
                commands, clamps = self._commands(obs.cycle_time, obs.pressure, obs.outputs)
        self._healthy = not reasons and obs.sensor_age is not None and None not in (
            obs.theta, obs.theta_dot, obs.pressure)
        if reasons:
            self._stop(reasons)
            commands, clamps = SAFE_COMMANDS, []
        self._remember(obs.cycle_time, commands)
        return TickResult(commands, self.state, tuple(reasons), tuple(clamps), before)

    def _count_gap(self, now: float) -> None:
        """Skipped ticks count against the caps while the last command stimulated: the
        stimulator went on pulsing at that width through them."""
        if self._last_now is not None and self._last.stimulating and math.isfinite(now):
            skipped = round((now - self._last_now) / self.sample_period) - 1
            if skipped > 0:
                self._cycle_ticks += skipped
                self._continuous_ticks += skipped
        if math.isfinite(now):
            self._last_now = now

    def _stop(self, reasons: list[str]) -> None:
        if self.state is not State.SAFE_STOP:
            self.state = State.SAFE_STOP
            self.reasons = list(reasons)
        self._last = SAFE_COMMANDS

    # -- checks -----------------------------------------------------------------------------
    def _sensor_faults(self, obs: Observation) -> list[str]:
        """Stale, missing, non-finite or implausible measurements (none yet is no fault in
        INIT, but such a tick cannot arm)."""
        lim = self.limits
        values = (obs.theta, obs.theta_dot, obs.pressure, obs.sensor_age)
        if any(v is None for v in values):
            return [] if self.state is State.INIT else ["sensors: no data"]
        theta, theta_dot, pressure, age = (float(v) for v in values)  # type: ignore[arg-type]
        faults = []
        if not age <= lim.stale_s:  # also NaN
            faults.append(f"sensors: data {age!r} s old (allowed <= {lim.stale_s:g} s)")
        if not lim.theta_min_rad <= theta <= lim.theta_max_rad:
            faults.append(f"sensors: implausible angle theta = {theta!r} rad (allowed "
                          f"{lim.theta_min_rad:.4g}..{lim.theta_max_rad:.4g} rad)")
        if not abs(theta_dot) <= lim.theta_dot_max_rad_s:
            faults.append(f"sensors: implausible angular speed theta_dot = {theta_dot!r} rad/s "
                          f"(allowed |theta_dot| <= {lim.theta_dot_max_rad_s:g} rad/s)")
        if not math.isfinite(pressure):
            faults.append(f"sensors: pressure = {pressure!r} Pa")
        if obs.cycle_time is not None and not math.isfinite(obs.cycle_time):
            faults.append(f"gait: cycle_time = {obs.cycle_time!r} s")
        return faults

    def _controller_faults(self, outputs: Mapping[str, float] | None) -> list[str]:
        """No outputs, a missing one, or a non-finite one."""
        if outputs is None and self.state is State.INIT:  # need not run before arming
            return []
        if outputs is None:
            return ["controller: no outputs"]
        faults = []
        for name in COMMAND_OUTPUTS:
            value = outputs.get(name)
            if value is None:
                faults.append(f"controller: output '{name}' missing")
                continue
            try:
                finite = math.isfinite(value)
            except TypeError:
                finite = False
            if not finite:
                faults.append(f"controller: output '{name}' = {value!r} (not finite)")
        return faults

    def _link_faults(self, now: float, faults: Sequence[Fault]) -> list[str]:
        """Every uncounted fault at once; CRC/sequence errors past their threshold."""
        lim = self.limits
        reasons = [str(f) for f in faults if f.kind not in COUNTED_FAULTS]
        counted = [f for f in faults if f.kind in COUNTED_FAULTS]
        self._link_errors.extend(now for _ in counted)
        while self._link_errors and self._link_errors[0] <= now - lim.link_error_window_s:
            self._link_errors.popleft()
        if len(self._link_errors) > lim.link_errors_max:
            last = "; ".join(str(f) for f in counted) or "earlier errors"
            reasons.append(f"links: {len(self._link_errors)} CRC/sequence errors within "
                           f"{lim.link_error_window_s:g} s (allowed {lim.link_errors_max}): "
                           f"{last}")
        return reasons

    def _pressure_faults(self, now: float, pressure: float | None) -> list[str]:
        """A pressure at or above the limit for longer than allowed (the commands vent it
        meanwhile: the safe commands in INIT and ARMED, ``pressure_vent`` in RUN)."""
        lim = self.limits
        if pressure is None or pressure < lim.pressure_max_Pa:
            self._over_pressure_since = None
            return []
        if self._over_pressure_since is None:
            self._over_pressure_since = now
        over = now - self._over_pressure_since
        if over < lim.pressure_over_limit_s:
            return []
        return [f"pam: pressure {pressure:.6g} Pa at or above the limit "
                f"{lim.pressure_max_Pa:g} Pa for {over:.3g} s (allowed "
                f"{lim.pressure_over_limit_s:g} s)"]

    # -- the commands of a RUN tick ---------------------------------------------------------
    def _commands(self, cycle_time: float | None, pressure: float,
                  outputs: Mapping[str, float]) -> tuple[Commands, list[str]]:
        clamps: list[str] = []
        pulse = self._pulse_width(cycle_time, float(outputs["pulse_width"]), clamps)
        inflate, exhaust = self._valves(float(outputs["valve_inflate"]),
                                        float(outputs["valve_exhaust"]), clamps)
        if pressure >= self.limits.pressure_max_Pa:
            if (inflate, exhaust) != (0.0, 1.0):
                clamps.append("pressure_vent")
            inflate, exhaust = 0.0, 1.0
        current = self.limits.current_mA if pulse > 0.0 else 0.0
        return Commands(pulse, current, inflate, exhaust), clamps

    def in_fes_window(self, cycle_time: float | None) -> bool:
        """True when stimulation is allowed at ``cycle_time`` (eq. 21 as the limits read it)."""
        if cycle_time is None or not math.isfinite(cycle_time):
            return False
        if self.window is not None:
            return bool(self.window(cycle_time))
        lim = self.limits
        start = self.t_swing if lim.fes_window_from == "swing" else 0.0
        return bool(fes_window_flag(cycle_time, start, lim.fes_window_s + self.t_swing - start,
                                    self.cycle_period))

    def _pulse_width(self, cycle_time: float | None, raw: float, clamps: list[str]) -> float:
        lim = self.limits
        pulse = min(max(raw, 0.0), lim.pulse_width_max_us)
        if pulse != raw:
            clamps.append("pulse_width_range")
        if pulse > 0.0 and not self.in_fes_window(cycle_time):
            clamps.append("fes_window" if cycle_time is not None else "no_cycle")
            pulse = 0.0
        new_cycle = self._new_cycle(cycle_time)
        cycle_ticks = 0 if new_cycle else self._cycle_ticks
        if pulse > 0.0 and (cycle_ticks + 1) * self.sample_period > lim.per_cycle_max_s + \
                _TOLERANCE:
            clamps.append("per_cycle_cap")
            pulse = 0.0
        if pulse > 0.0 and (self._continuous_ticks + 1) * self.sample_period > \
                lim.continuous_max_s + _TOLERANCE:
            clamps.append("continuous_cap")
            pulse = 0.0
        rise_limit = self._last.pulse_width_us + lim.pulse_width_slew_us
        if pulse > rise_limit:
            clamps.append("pulse_width_slew")
            pulse = rise_limit
        if 0.0 < pulse < DEVICE_PULSE_WIDTH_US[0]:
            clamps.append("device_minimum")
            pulse = 0.0
        return pulse + 0.0  # -0.0 from the clamp's max() becomes 0.0

    def _valves(self, inflate: float, exhaust: float, clamps: list[str]) -> tuple[float, float]:
        clipped = min(max(inflate, 0.0), 1.0), min(max(exhaust, 0.0), 1.0)
        if clipped != (inflate, exhaust):
            clamps.append("valve_range")
        inflate, exhaust = clipped
        slew = self.limits.inflate_slew
        if slew is not None and inflate > self._last.inflate + slew:
            clamps.append("valve_slew")
            inflate = self._last.inflate + slew
        if inflate + exhaust > 1.0:
            clamps.append("both_valves")
            inflate = 1.0 - exhaust
        return inflate + 0.0, exhaust + 0.0  # no -0.0 reaches a device

    def _new_cycle(self, cycle_time: float | None) -> bool:
        """A gait cycle started since the last tick: ``cycle_time`` went back."""
        last = self._last_cycle_time
        return cycle_time is not None and last is not None and cycle_time < last

    def _remember(self, cycle_time: float | None, commands: Commands) -> None:
        """Carry what the next tick's slew, caps and cycle detection need."""
        if self._new_cycle(cycle_time):
            self._cycle_ticks = 0
        if commands.pulse_width_us > 0.0:
            self._cycle_ticks += 1
            self._continuous_ticks += 1
        else:
            self._continuous_ticks = 0
        if cycle_time is not None and math.isfinite(cycle_time):
            self._last_cycle_time = cycle_time
        self._last = commands
