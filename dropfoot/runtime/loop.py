"""The device runtime's 40 Hz loop: sensors in, controller FMU, supervisor, commands out, log.

One tick every ``sample_period`` on absolute deadlines (``time.perf_counter_ns``; a deadline is
never moved by a late tick). A tick that starts a whole period or more after its deadline does
not run late: the deadlines it passed are counted as missed and the loop waits for the next
one. Each tick:

1. reads the newest sensor frame of the I/O board (and its age), turns the two IMU pitches into
   the ankle angle (zeroed at the standing calibration) and its rate, and advances the gait
   cycle detector (the §4.4 trigger on the measured angle, or the footswitch);
2. calls the controller FMU in its own process, within its budget (:mod:`.controller_host`);
3. hands everything to the supervisor (:mod:`.supervisor`), which returns the commands;
4. sends them: valve duties to the board, pulse width and current to the stimulator client
   (its own process, :mod:`.stimulator`);
5. commits the tick to the run log (:mod:`.runlog`).

No command reaches a device except the supervisor's. After SAFE_STOP (a fault, a signal, or
the end of the run) the loop keeps sending the safe commands for ``linger_ticks`` while the
stimulator client pauses and ends the stimulation, then closes everything.

Time: with ``clock_scale`` s (the virtual patient's simulation seconds per wall second, for
hardware-in-the-loop on a scaled clock), a period lasts ``sample_period / clock_scale`` wall
seconds and every time the loop logs or compares is device time (wall time times the scale).
The stimulator client's own timeouts stay in wall time, as the device's watchdog is.
"""
from __future__ import annotations

import gc
import json
import math
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from dropfoot._version import __version__
from dropfoot.model.parameters import SAMPLE_PERIOD
from dropfoot.runtime import CLOCK_SCALES
from dropfoot.runtime.controller_host import ControllerHost
from dropfoot.runtime.gait_events import (
    AnkleAngle,
    CyclePosition,
    FootswitchCycles,
    StandingCalibration,
    TriggeredCycles,
)
from dropfoot.runtime.limits import PatientLimits
from dropfoot.runtime.runlog import RunLog
from dropfoot.runtime.sequence import SequencePlayer
from dropfoot.runtime.supervisor import (
    SAFE_COMMANDS,
    Commands,
    Fault,
    Observation,
    State,
    Supervisor,
    TickResult,
)

__all__ = ["RuntimeSettings", "RunOutcome", "RuntimeStartError", "run_runtime", "Devices",
           "CYCLE_SOURCES", "controller_parameters"]

_OFFSET_BLOCK_S = 5.0
"""The board-to-host clock offset is the smallest delay over the current and the previous
block of this many seconds."""

FIRST_CALL_BUDGET_S = 30.0
"""The controller's first call may hold its setup (an MPC compiles its functions there); it
is made in ARMED, where the commands are the safe ones."""

SENSOR_PERIOD = 0.01
"""The I/O board's sensor frame period [s] (100 Hz, docs/board-protocol.md)."""

CYCLE_SOURCES = ("angle", "footswitch")
"""Where the gait cycle comes from: the §4.4 trigger on the measured angle, or heel strikes."""


@dataclass(frozen=True)
class RuntimeSettings:
    """One run of the device runtime.

    Attributes
    ----------
    controller
        The controller FMU (any FMU that honours the controller interface).
    limits
        The patient's limits (:func:`~dropfoot.runtime.limits.load_limits`).
    cycles
        Gait cycles to run; the run ends safely after the last one.
    parameters
        Start values of the controller FMU by name (gains, gait timing).
    gait
        Gait timing of the cycle detector by name (``cycle_period``, ``t_swing``,
        ``trigger_angle``, ``pause``); ``cycle_period`` and ``t_swing`` default to the
        controller's.
    cycle_source
        ``angle`` (the §4.4 trigger) or ``footswitch``.
    sample_period
        The control period [s] (40 Hz, the stimulator's interval).
    controller_budget
        Longest controller call [s]: an overrun is a controller fault.
    calibration_s
        Standing calibration before arming [s] (the IMU mount offsets are averaged over it).
    clock_scale
        Device seconds per wall second (1: real time).
    max_time_s
        The run stops (safely) after this long in any case [device s]; default: three times
        the cycles' periods plus a minute.
    linger_ticks
        Ticks of safe commands sent after SAFE_STOP, while the stimulator stops.
    controller_fault
        Fault injection for hardware-in-the-loop tests: ``(kind, t)`` of
        :class:`~dropfoot.runtime.controller_host.ControllerHost` (``inject``), ``t`` in
        controller time [s].
    """

    controller: Path | None
    limits: PatientLimits
    cycles: int
    parameters: Mapping[str, float] = field(default_factory=dict)
    gait: Mapping[str, float] = field(default_factory=dict)
    cycle_source: str = "angle"
    sample_period: float = SAMPLE_PERIOD
    controller_budget: float = 0.020
    calibration_s: float = 1.0
    clock_scale: float = 1.0
    max_time_s: float | None = None
    linger_ticks: int = 8
    controller_fault: tuple[str, float] | None = None

    def __post_init__(self) -> None:
        if self.cycle_source not in CYCLE_SOURCES:
            raise ValueError(f"cycle_source = {self.cycle_source!r}; allowed "
                             f"{', '.join(CYCLE_SOURCES)}")
        if not self.cycles >= 1:
            raise ValueError(f"cycles = {self.cycles!r}; allowed >= 1")
        if not CLOCK_SCALES[0] <= self.clock_scale <= CLOCK_SCALES[1]:
            raise ValueError(f"clock_scale = {self.clock_scale!r}; allowed "
                             f"{CLOCK_SCALES[0]:g}..{CLOCK_SCALES[1]:g}")


@dataclass
class Devices:
    """The two device links: the I/O board (:class:`~dropfoot.runtime.board_link.BoardLink`)
    and the stimulator client (:class:`~dropfoot.runtime.stimulator.StimulatorProcess`)."""

    board: Any
    stimulator: Any


@dataclass
class RunOutcome:
    """How a run ended."""

    ticks: int
    missed_ticks: int
    cycles: int
    state: str
    reasons: list[str]
    log: Path

    @property
    def completed(self) -> bool:
        """The cycles asked for ran, and nothing but the end of the run stopped it."""
        return self.reasons == ["completed"]


class _Signals:
    """SIGINT and SIGTERM become a fault of the next tick (never an exception mid-tick)."""

    def __init__(self) -> None:
        self.received: str | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "_Signals":
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._note)
            except ValueError:  # not the main thread: the caller handles signals
                pass
        return self

    def _note(self, signum: int, frame: Any) -> None:
        self.received = signal.Signals(signum).name

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class _Clock:
    """Device time [s] from ``perf_counter_ns``, and waiting for a deadline."""

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self._t0 = time.perf_counter_ns()
        self.monotonic0 = time.monotonic()
        """``time.monotonic()`` at device time 0."""

    def now(self) -> float:
        return (time.perf_counter_ns() - self._t0) * 1e-9 * self.scale

    def of_monotonic(self, t: float) -> float:
        """Device time of a ``time.monotonic()`` reading (the links stamp with it)."""
        return (t - self.monotonic0) * self.scale

    def wait_until(self, deadline: float) -> None:
        # sleep to within half a millisecond, then yield in short sleeps: a busy wait would
        # take a core from the device emulators and the controller's process
        while True:
            left = (deadline - self.now()) / self.scale
            if left <= 0:
                return
            time.sleep(left - 5e-4 if left > 1e-3 else 5e-5)


def controller_parameters(settings: RuntimeSettings) -> dict[str, float]:
    """The controller FMU's start values: the settings', and
    :data:`~dropfoot.control.laws.GAIT_MODE_PARAMETER` from the cycle source (1 for the angle
    trigger, 0 for the footswitch) where the FMU has it and the settings leave it out."""
    from cosim.interface import read_interface
    from dropfoot.system.controller_interface import with_gait_mode

    if settings.controller is None:
        return dict(settings.parameters)
    return with_gait_mode(read_interface(settings.controller), settings.parameters,
                          settings.cycle_source == "angle")


def _gait_values(settings: RuntimeSettings, host: ControllerHost | SequencePlayer
                 ) -> dict[str, float]:
    """The detector's gait timing: the settings', else the controller's parameters."""
    values = dict(settings.gait)
    for name in ("cycle_period", "t_swing"):
        if name not in values:
            own = settings.parameters.get(name, host._start_value(name))
            if own is not None:
                values[name] = float(own)
    return values


class _Tick:
    """What one tick measured and decided (the run log's row)."""

    def __init__(self, k: int, t: float, lateness: float, missed: int) -> None:
        self.row: dict[str, Any] = {"tick": k, "t": t, "lateness": lateness,
                                    "missed_ticks": missed}


class RuntimeLoop:
    """The loop of one run (see the module docstring); :func:`run_runtime` drives it."""

    def __init__(self, settings: RuntimeSettings, devices: Devices,
                 host: ControllerHost | SequencePlayer, log: RunLog) -> None:
        self.s = settings
        self.devices = devices
        self.host = host
        self.sequence = host if isinstance(host, SequencePlayer) else None
        self.log = log
        gait = _gait_values(settings, host)
        self.gait = gait
        cycle_period = gait.get("cycle_period", 1.1)
        t_swing = gait.get("t_swing", 0.66)
        self.supervisor = Supervisor(settings.limits, cycle_period, t_swing,
                                     settings.sample_period,
                                     window=self.sequence.window if self.sequence else None)
        # the board sends a frame every SENSOR_PERIOD of wall time: more per device second
        # on a slowed clock
        self.calibration = StandingCalibration(
            max(1, round(settings.calibration_s / (SENSOR_PERIOD * settings.clock_scale))))
        self.angle: AnkleAngle | None = None
        self.cycles: TriggeredCycles | FootswitchCycles = (
            TriggeredCycles(gait) if settings.cycle_source == "angle"
            else FootswitchCycles(cycle_period))
        self.cycle_period = cycle_period
        self.position = CyclePosition(cycle_period, -1, False)
        self._board_corrupt = self._board_gaps = 0
        self._newest: Any = None
        self._stim_issues = 0
        self._angle_now: tuple[float, float] | None = None
        self._board_last_us: int | None = None
        self._board_time = 0.0
        self._board_offset = math.inf
        self._offset_previous = math.inf
        self._offset_block = 0
        self._clock = _Clock(settings.clock_scale)   # run() gives the run's
        self._position_at = 0.0
        self._ack_latency: float | None = None
        self._commands = SAFE_COMMANDS
        self._send_delay = 0.0
        """Device seconds from the last tick's start to its commands sent."""
        self._stimulator_sent: tuple[int, float] | None = None
        """The last tick's stimulator update: its sequence number and the tick's time."""
        self._stimulator_delay: float | None = None
        """Device seconds from that tick to the update written to the stimulator's port (from
        the client's acknowledgement); None until the acknowledgement is in."""

    # -- sensors ----------------------------------------------------------------------------
    def _sense(self, now: float, tick: _Tick) -> tuple[float | None, float | None,
                                                      float | None, float | None]:
        """Every frame since the last tick through the calibration, the angle and the cycle
        detector, each at its own receive time; the newest one's values for this tick."""
        for frame, received in self.devices.board.drain():
            self._take(frame, self._frame_time(frame.t_us, self._clock.of_monotonic(received)))
        frame, received = self.devices.board.latest()
        self._newest = frame
        if frame is None:
            return None, None, None, None
        age = now - self._clock.of_monotonic(received) if math.isfinite(received) else math.inf
        tick.row.update(sensor_age=age, shank_pitch=frame.shank_pitch,
                        foot_pitch=frame.foot_pitch, shank_rate=frame.shank_rate,
                        foot_rate=frame.foot_rate, footswitch=int(frame.footswitch),
                        pressure=frame.pressure)
        if self._angle_now is None:
            return None, None, frame.pressure, age
        theta, theta_dot = self._angle_now
        cycle_time = self._cycle_time_at(now)
        tick.row.update(theta=theta, theta_dot=theta_dot, cycle_time=cycle_time,
                        cycle_index=self.position.cycle_index)
        return theta, theta_dot, frame.pressure, age

    def _frame_time(self, t_us: int, received: float) -> float:
        """When a frame was sampled, in device time: the board's own timestamp (exactly 10 ms
        apart) mapped onto the host's clock by the smallest delay seen so far, so the thread
        scheduling and the serial transfer's jitter stay out of the cycle timing."""
        if self._board_last_us is not None:
            step = (t_us - self._board_last_us) % 2**32   # the board's clock wraps at 2**32 us
            self._board_time += step * 1e-6
        self._board_last_us = t_us
        board = self._board_time * self.s.clock_scale
        # the smallest delay of the last 5-10 s, not of all time: the board's clock drifts
        # against the host's (50 ppm is 3 ms a minute)
        block = int(board // _OFFSET_BLOCK_S)
        if block != self._offset_block:
            self._offset_previous, self._board_offset = self._board_offset, math.inf
            self._offset_block = block
        self._board_offset = min(self._board_offset, received - board)
        return board + min(self._board_offset, self._offset_previous)

    def _take(self, frame: Any, t: float) -> None:
        """One sensor frame received at device time ``t``."""
        if self.angle is None:
            if self.calibration.add(frame.shank_pitch, frame.foot_pitch):
                self.angle = AnkleAngle(self.calibration.offset)
                self.log.event("calibrated", {"offset_rad": self.calibration.offset}, t)
            return
        self._angle_now = self.angle.update(t, frame.shank_pitch,
                                            frame.foot_pitch, frame.shank_rate,
                                            frame.foot_rate)
        if self.s.cycle_source == "angle":
            self.position = self.cycles.update(t, self._angle_now[0])  # type: ignore[arg-type]
        else:
            self.position = self.cycles.update(t, frame.footswitch)  # type: ignore[arg-type]
        self._position_at = t

    def _cycle_time_at(self, now: float) -> float:
        """The cycle time at the tick: the detector's at its last frame, carried forward to
        ``now`` while a cycle runs (it rests at the period between cycles)."""
        p = self.position
        if p.cycle_index < 0 or p.cycle_time >= self.cycle_period:
            return p.cycle_time
        return min(p.cycle_time + max(now - self._position_at, 0.0), self.cycle_period)

    # -- the links' faults ------------------------------------------------------------------
    def _link_faults(self, tick: _Tick) -> list[Fault]:
        """The links' faults since the last tick (the counters only grow)."""
        faults: list[Fault] = []
        errors = self.devices.board.errors()
        corrupt, gaps = errors.crc_errors + errors.framing_errors, errors.seq_gaps
        tick.row["board_errors"] = corrupt + gaps
        faults += [Fault("crc", "board link: corrupt frame")] * (corrupt - self._board_corrupt)
        faults += [Fault("sequence", "board link: sequence gap")] * (gaps - self._board_gaps)
        self._board_corrupt, self._board_gaps = corrupt, gaps
        if errors.io_errors:
            faults.append(Fault("board", f"board link: {errors.io_error or 'I/O error'}"))
        frame = self._newest   # the frame _sense read this tick
        if frame is not None:
            tick.row["board_flags"] = frame.flags
            if frame.failsafe and self.supervisor.state is State.RUN:
                # the board vented by itself: its commands are not arriving
                faults.append(Fault("board", "the board is in failsafe (no valid command "
                                             "reached it for its timeout)"))
        issues = self.devices.stimulator.errors()
        for issue in issues[self._stim_issues:]:
            faults.append(Fault("stimulator", f"{issue.kind}: {issue.message}"))
        self._stim_issues = len(issues)
        for ack in self.devices.stimulator.poll_acks():
            if ack.round_trip_s is not None:
                self._ack_latency = ack.round_trip_s
            if self._stimulator_sent is not None and ack.seq == self._stimulator_sent[0] \
                    and ack.written_at is not None:
                self._stimulator_delay = (self._clock.of_monotonic(ack.written_at)
                                          - self._stimulator_sent[1])
        tick.row["stim_ack_latency"] = self._ack_latency
        return faults

    # -- the controller ---------------------------------------------------------------------
    def _control(self, k: int, inputs: Mapping[str, float] | None, tick: _Tick
                 ) -> tuple[Mapping[str, float] | None, list[Fault]]:
        if inputs is None or self.supervisor.state is State.INIT:
            return None, []
        result = self.host.step(k * self.s.sample_period, inputs)
        tick.row.update({f"in_{name}": value for name, value in inputs.items()})
        tick.row["controller_call"] = result.call_time_s
        if result.reports:
            tick.row["controller_reports"] = result.reports
        outputs = result.outputs
        if outputs is not None:
            tick.row.update({f"out_{name}": value for name, value in outputs.items()})
        if result.fault:
            tick.row["controller_fault"] = result.fault
            return outputs, [Fault("controller", result.fault)]
        return outputs, []

    # -- the commands -----------------------------------------------------------------------
    def _send(self, commands: Commands, now: float) -> None:
        # the board first: venting the PAM does not wait for the stimulator's pipe
        board, stimulator = self.devices.board, self.devices.stimulator
        # the board times its valves in wall time: the period lasts sample_period / scale
        board.send_command(commands.inflate, commands.exhaust,
                           round(self.s.sample_period / self.s.clock_scale * 1e6))
        self._stimulator_sent = self._stimulator_delay = None
        if commands != self._commands or commands.stimulating:
            seq = stimulator.update(commands.pulse_width_us, commands.current_mA)
            if seq is not None:
                self._stimulator_sent = (seq, now)
        self._commands = commands

    def _last_send_delay(self) -> float:
        """The controller's ``last_send_delay``: when the last tick's pulse reached the
        stimulator's port, from the client's acknowledgement; else when this process sent
        its commands. The client's process runs niced: at real time in HIL its write came a
        median 0.5 ms, at most 3.4 ms after this tick's work (docs/runtime.md), and an MPC's
        estimator that takes the send for the pulse's start reads a burst as weaker."""
        return self._send_delay if self._stimulator_delay is None else self._stimulator_delay

    def tick(self, k: int, now: float, lateness: float, missed: int,
             extra_faults: list[Fault]) -> TickResult:
        """One tick at controller time ``k * sample_period``, device time ``now``."""
        tick = _Tick(k, now, lateness, missed)
        theta, theta_dot, pressure, age = self._sense(now, tick)
        faults = self._link_faults(tick) + extra_faults
        inputs = None
        if theta is not None and theta_dot is not None and pressure is not None:
            # the loop's timing for a controller that models it (TIMING_INPUTS): the angle's
            # age at this tick (its frame's sampling time) and the last tick's send delay
            inputs = {"theta": theta, "theta_dot": theta_dot,
                      "cycle_time": tick.row["cycle_time"], "pressure": pressure,
                      "sensor_age": max(now - self._position_at, 0.0),
                      "last_send_delay": self._last_send_delay()}
        outputs, controller_faults = self._control(k, inputs, tick)
        cycle_time = tick.row.get("cycle_time") if self.position.cycle_index >= 0 else None
        if self.sequence is not None:   # a protocol: its trial's time in place of the gait's
            played = self.sequence.played if outputs is not None else None
            cycle_time = None if played is None else played[2]
            if played is not None:
                tick.row.update(trial_test=played[0], trial_index=played[1],
                                trial_time=played[2])
        observation = Observation(now=now, cycle_time=cycle_time,
                                  theta=theta, theta_dot=theta_dot, pressure=pressure,
                                  sensor_age=age, outputs=outputs,
                                  faults=faults + controller_faults)
        result = self.supervisor.tick(observation)
        if result.state is State.INIT and self.angle is not None and \
                self.devices.stimulator.ready:
            self.supervisor.arm()
        self._send(result.commands, now)
        self._send_delay = self._clock.now() - now
        c = result.commands
        tick.row.update(cmd_pulse_width=c.pulse_width_us, cmd_current=c.current_mA,
                        cmd_inflate=c.inflate, cmd_exhaust=c.exhaust,
                        state=self.supervisor.state.value, reasons=list(result.reasons),
                        clamps=list(result.clamps))
        tick.row["tick_work"] = self._clock.now() - now
        self.log.append_tick(tick.row)
        if self.supervisor.state is not result.previous_state:
            self.log.event("state", {"from": result.previous_state.value,
                                     "to": self.supervisor.state.value,
                                     "reasons": list(self.supervisor.reasons)}, now)
        return result

    def done(self) -> bool:
        """The last cycle asked for has ended (a protocol: its last trial)."""
        if self.sequence is not None:
            return self.sequence.done
        p = self.position
        return p.cycle_index >= self.s.cycles or (
            p.cycle_index == self.s.cycles - 1 and p.cycle_time >= self.cycle_period)

    def run(self, clock: _Clock, signals: _Signals) -> RunOutcome:
        """Tick until the cycles are done or SAFE_STOP, then linger and stop the devices.

        An exception inside a tick (a bug, a log that cannot be written) is a fault as well:
        the supervisor stops, the safe commands go out, the stimulator is stopped, and the
        exception is logged and raised.
        """
        self._clock = clock
        # the set-up's objects out of the collector's walks, as in the controller's process
        # (its garbage collected first, so that none of it is kept for good)
        gc.collect()
        gc.freeze()
        period = self.s.sample_period
        limit = self.s.max_time_s or (self.s.cycles * self.cycle_period * 3 + 60.0)
        k = missed_total = ran = 0
        linger = None
        while True:
            deadline = k * period
            clock.wait_until(deadline)
            now = clock.now()
            late = now - deadline
            if late >= period:  # never run late: skip to the next deadline ahead
                skipped = int(late // period)
                k += skipped
                missed_total += skipped
                continue
            extra = []
            if signals.received:
                extra.append(Fault("signal", signals.received))
            if now > limit and self.supervisor.state is not State.SAFE_STOP:
                self._stop_run(f"time limit {limit:g} s", now)
            try:
                self.tick(k, now, late, missed_total, extra)
            except Exception as exc:
                self._fail(exc, now)
                raise
            ran += 1
            if self.supervisor.state is not State.SAFE_STOP and self.done():
                self._stop_run("completed", now)
            if self.supervisor.state is State.SAFE_STOP:
                if linger is None:
                    linger = self.s.linger_ticks
                    self._stop_stimulator()
                linger -= 1
                if linger <= 0:
                    break
            k += 1
        cycles = max(0, self.position.cycle_index + (0 if not self.done() else 1))
        return RunOutcome(ticks=ran, missed_ticks=missed_total,
                          cycles=min(cycles, self.s.cycles), state=self.supervisor.state.value,
                          reasons=list(self.supervisor.reasons), log=self.log.path)

    def _stop_run(self, reason: str, now: float) -> None:
        self.supervisor.stop(reason)
        self.log.event("state", {"to": "SAFE_STOP", "reasons": [reason]}, now)

    def _stop_stimulator(self) -> None:
        """Pause and end the stimulation; a stimulator that faulted is killed at once (it may
        hang in a wait for an acknowledgement while its library's watchdog keeps the device
        stimulating): the device then stops by its own 1.2 s watchdog."""
        if any(r.startswith("stimulator") for r in self.supervisor.reasons):
            self.devices.stimulator.kill()
            self.log.event("stimulator_killed", {"reasons": list(self.supervisor.reasons)})
        else:
            self.devices.stimulator.safe_stop()

    def _fail(self, exc: Exception, now: float) -> None:
        """A tick raised: stop safely, as for any fault, before the exception goes on."""
        import traceback

        self.supervisor.stop(f"runtime error: {type(exc).__name__}: {exc}")
        for send in (lambda: self.devices.board.send_command(0.0, 1.0),
                     self._stop_stimulator,
                     lambda: self.log.event("exception", {"traceback": traceback.format_exc()},
                                            now)):
            try:
                send()
            except Exception:  # noqa: BLE001 - stopping safely goes on whatever fails
                pass


def run_metadata(settings: RuntimeSettings, host: ControllerHost | SequencePlayer,
                 ports: Mapping[str, str]) -> dict[str, Any]:
    """What the run log's meta table records of a run."""
    from importlib.metadata import version

    import fmpy

    return {
        "controller_fmu": str(settings.controller),
        "controller_guid": host.guid,
        "controller_sha256": host.sha256,
        # what the FMU was given: the settings' and the gait mode the runtime set
        "controller_parameters": dict(host.parameters if isinstance(host, ControllerHost)
                                      else settings.parameters),
        "limits": settings.limits.as_dict(),
        "gait": dict(settings.gait),
        "cycle_source": settings.cycle_source,
        "cycles": settings.cycles,
        "sample_period": settings.sample_period,
        "controller_budget": settings.controller_budget,
        "clock_scale": settings.clock_scale,
        "ports": dict(ports),
        "versions": {"dropfoot": __version__, "fmpy": fmpy.__version__,
                     "pysciencemode": version("pysciencemode")},
        "settings": json.loads(json.dumps(asdict(settings), default=str)),
    }


class RuntimeStartError(RuntimeError):
    """A device or the controller did not come up; nothing was stimulated."""


def _wait_for_stimulator(stimulator: Any, log: RunLog, signals: _Signals) -> None:
    """Until the stimulator client is ready (its own start timeout bounds the wait)."""
    while not stimulator.ready:
        if signals.received:
            raise RuntimeStartError(f"{signals.received} while the stimulator started")
        issues = stimulator.errors()
        if issues:
            log.event("stimulator_failed", [f"{i.kind}: {i.message}" for i in issues])
            raise RuntimeStartError("stimulator did not start: "
                                    + "; ".join(f"{i.kind}: {i.message}" for i in issues))
        time.sleep(0.01)


def run_runtime(settings: RuntimeSettings, stimulator: Any, open_board: Callable[[], Any],
                log_dir: Path | str, ports: Mapping[str, str] | None = None,
                sequence: SequencePlayer | None = None) -> RunOutcome:
    """Host the controller FMU on the devices for ``settings.cycles`` cycles.

    The slow parts come up first, the controller's process and the stimulator client; the I/O
    board's link is opened last, so the standing calibration is measured once everything
    else is ready.

    Parameters
    ----------
    settings
        The run.
    stimulator
        The stimulator client, not started
        (:class:`~dropfoot.runtime.stimulator.StimulatorProcess`).
    open_board
        Opens the board link (:class:`~dropfoot.runtime.board_link.BoardLink`).
    log_dir
        Folder of the run log (``run.sqlite``; refused when one is there).
    ports
        The devices' ports, for the log.
    sequence
        Play this planned sequence (an identification protocol) instead of the controller
        FMU; it ends after its last trial.

    Returns
    -------
    RunOutcome
        Ticks, missed ticks, completed cycles, the final state and why.

    Raises
    ------
    RuntimeStartError
        The stimulator did not start (the log says why).
    """
    host: ControllerHost | SequencePlayer = sequence if sequence is not None else \
        ControllerHost(settings.controller, controller_parameters(settings),
                       settings.sample_period,
                       settings.controller_budget, inject=settings.controller_fault,
                       first_call_budget=FIRST_CALL_BUDGET_S)
    log = RunLog.create(log_dir)
    board = None
    # SIGINT/SIGTERM from here on end the run through the supervisor (and the finally below):
    # a signal while the controller or the stimulator starts must not leave them behind
    with _Signals() as signals:
        try:
            log.write_meta(run_metadata(settings, host, ports or {}))
            host.start()
            log.event("controller_started", {"pid": host.pid})
            stimulator.start()
            _wait_for_stimulator(stimulator, log, signals)
            log.event("stimulator_started", {"pid": stimulator.pid})
            board = open_board()
            loop = RuntimeLoop(settings, Devices(board, stimulator), host, log)
            log.write_meta({"gait_used": loop.gait})   # what the report scores with
            clock = _Clock(settings.clock_scale)
            # device time 0 on the system's monotonic clock: the devices' records (the virtual
            # patient's patient.json) go onto the run's time axis by it
            log.write_meta({"clock": {"monotonic0": clock.monotonic0, "scale": clock.scale}})
            outcome = loop.run(clock, signals)
            log.event("end", {"state": outcome.state, "reasons": outcome.reasons,
                              "missed_ticks": outcome.missed_ticks})
            return outcome
        finally:
            _close(stimulator, board, host, log)


def _close(stimulator: Any, board: Any, host: ControllerHost | SequencePlayer,
           log: RunLog) -> None:
    """Stop everything, whatever happened before: the stimulation paused and ended, the PAM
    vented (sent before waiting for the stimulator's process), the controller's process."""
    try:
        stimulator.safe_stop()
        if board is not None:
            board.send_command(0.0, 1.0)
        confirmed = stimulator.join(1.0)
        log.event("stimulator_stopped", {"confirmed": bool(confirmed)})
    finally:
        try:
            if board is not None:
                board.close()
        finally:
            host.close()
            log.close()
