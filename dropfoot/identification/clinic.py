"""A virtual clinic: the seven tests of Definition 1 run on a model, recorded as a clinic would.

Each test simulates the subsystem it exercises with the model's own RK4 over
:mod:`dropfoot.model.subsystems` (1 ms substeps or finer, inputs ramped between samples), then
records its sensors with the noise model of :class:`Sensors`. The protocols
(:data:`PROTOCOLS`) are documented in ``docs/identification.md``. The result is a set of CSV
files in the formats of :mod:`dropfoot.identification.data`, with the ground truth beside them.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
from scipy import optimize

from dropfoot.identification import models
from dropfoot.identification.data import FORMATS, TRIAL
from dropfoot.model.backend import MATH, NUMPY
from dropfoot.model.equations import pam
from dropfoot.model.parameter_sets import ParameterSet
from dropfoot.model.rk4 import integrate, rk4_step_timed
from dropfoot.model.subsystems import ANKLE_SUBSYSTEM, MUSCLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM

__all__ = ["Sensors", "PROTOCOLS", "run_clinic", "write_clinic", "TRUTH_FILE"]

TRUTH_FILE = "truth.ssv"
"""The ground truth of a virtual clinic, beside its CSV files."""

DEG = math.pi / 180.0


@dataclass(frozen=True)
class Sensors:
    """The clinic's sensor model (every number assumed unless stated).

    Angles: the IMU's ``imu_bound`` (paper Section 2: +-1.8 deg), uniform white noise, as the
    gait environment's ``noise_amplitude`` reads it, quantised to ``imu_lsb``. Torque: a
    six-axis sensor, Gaussian ``torque_sd`` and resolution ``torque_lsb``. Pressure: a gauge
    transducer, ``pressure_sd`` and ``pressure_lsb``. Contraction and volume of test 6:
    ``contraction_sd``, ``volume_sd``. Mass flow: a thermal flow meter, ``flow_sd`` and
    ``flow_lsb``. Pulse widths and duty cycles are the commanded values, exact. Sample rates
    [Hz] per test: ``rate`` (``fatigue_rate`` for the long fatigue test, ``valve_rate`` for
    the fast bench test).
    """

    imu_bound: float = 1.8 * DEG
    imu_lsb: float = 0.01 * DEG
    torque_sd: float = 0.05
    torque_lsb: float = 0.01
    pressure_sd: float = 1000.0
    pressure_lsb: float = 100.0
    contraction_sd: float = 2e-4
    volume_sd: float = 1e-7
    flow_sd: float = 1e-5
    flow_lsb: float = 1e-6
    rate: float = 100.0
    fatigue_rate: float = 20.0
    valve_rate: float = 200.0


def _quantise(x: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(x / lsb) * lsb if lsb > 0 else x


def _angle(theta: np.ndarray, s: Sensors, rng: np.random.Generator) -> np.ndarray:
    return _quantise(theta + rng.uniform(-s.imu_bound, s.imu_bound, theta.size), s.imu_lsb)


def _torque(torque: np.ndarray, s: Sensors, rng: np.random.Generator) -> np.ndarray:
    return _quantise(torque + rng.normal(0.0, s.torque_sd, torque.size), s.torque_lsb)


def _pressure(p: np.ndarray, s: Sensors, rng: np.random.Generator) -> np.ndarray:
    return _quantise(p + rng.normal(0.0, s.pressure_sd, p.size), s.pressure_lsb)


# ------------------------------------------------------------------------------ motions, inputs
MOTION_CENTRE = -10.0 * DEG
MOTION_TERMS = ((12.0 * DEG, 0.25), (6.0 * DEG, 0.6), (3.0 * DEG, 1.3), (1.5 * DEG, 2.1))
"""The rig's prescribed motion: a sum of sines (amplitude, frequency [Hz]) about -10 deg,
spanning about -32..12 deg (toe-off to mid-swing dorsiflexion) and up to ~10 rad/s²; random
phases per trial."""


def _motion(t: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Angle, rate and acceleration of the rig's prescribed motion (closed form)."""
    phases = rng.uniform(0.0, 2.0 * math.pi, len(MOTION_TERMS))
    theta = np.full(t.size, MOTION_CENTRE)
    rate, acc = np.zeros(t.size), np.zeros(t.size)
    for (amp, freq), phi in zip(MOTION_TERMS, phases):
        w = 2.0 * math.pi * freq
        theta += amp * np.sin(w * t + phi)
        rate += amp * w * np.cos(w * t + phi)
        acc -= amp * w * w * np.sin(w * t + phi)
    return theta, rate, acc


def _irc_input(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Slow ramp 0 -> 300 us over 10 s, 2 s rest, then three 1.5 s steps with 1.5 s rests."""
    u = np.where(t < 10.0, 30.0 * t, 0.0)
    levels = rng.uniform(90.0, 280.0, 3)
    for k, level in enumerate(levels):
        start = 12.0 + 3.0 * k
        u = np.where((t >= start) & (t < start + 1.5), level, u)
    return u


def _fatigue_input(t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """60 s at 300 us, 40 s rest, 60 s at a mid level (w about 0.5), 40 s rest."""
    mid = rng.uniform(130.0, 170.0)
    return np.where(t < 60.0, 300.0, np.where((t >= 100.0) & (t < 160.0), mid, 0.0))


# -------------------------------------------------------------------------------- simulators
def _muscle_run(t: np.ndarray, u: np.ndarray, theta: np.ndarray, rate: np.ndarray,
                pm, substep: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """FES torque and fitness of :data:`MUSCLE_SUBSYSTEM` under prescribed inputs (RK4)."""
    x = MUSCLE_SUBSYSTEM.initial_state(pm)
    torque, fitness = np.empty(t.size), np.empty(t.size)
    for k in range(t.size):
        inputs = [float(u[k]), float(theta[k]), float(rate[k])]
        y = MUSCLE_SUBSYSTEM.output(x, inputs, pm, MATH)
        torque[k], fitness[k] = y[0], y[2]
        if k + 1 < t.size:
            dt = float(t[k + 1] - t[k])
            n = max(1, math.ceil(dt / substep))
            du = [(float(u[k + 1]) - inputs[0]) / dt, (float(theta[k + 1]) - inputs[1]) / dt,
                  (float(rate[k + 1]) - inputs[2]) / dt]
            x = integrate(MUSCLE_SUBSYSTEM, x, inputs, du, pm, dt / n, n, MATH)
    return torque, fitness


def _coupled_rates(x: list, pulse_width: float, pm, pa) -> list:
    """Derivatives of the muscle and ankle subsystems coupled through the FES torque."""
    theta, theta_dot = x[3], x[4]
    inputs = [pulse_width, theta, theta_dot]
    torque = MUSCLE_SUBSYSTEM.output(x[:3], inputs, pm, MATH)[0]
    return (MUSCLE_SUBSYSTEM.derivatives(x[:3], inputs, pm, MATH)
            + ANKLE_SUBSYSTEM.derivatives([theta, theta_dot], [torque] + [0.0] * 6, pa, MATH))


def _free_foot_run(t: np.ndarray, u: np.ndarray, pm, pa, substep: float = 1e-3) -> np.ndarray:
    """Ankle angle of a free foot under FES: muscle and ankle subsystems coupled (RK4), the
    pulse width linear between samples."""
    x = MUSCLE_SUBSYSTEM.initial_state(pm) + [models.hanging_angle(pa), 0.0]
    out = np.empty(t.size)
    for k in range(t.size):
        out[k] = x[3]
        if k + 1 == t.size:
            break
        dt = float(t[k + 1] - t[k])
        n = max(1, math.ceil(dt / substep))
        h = dt / n
        slope = (float(u[k + 1]) - float(u[k])) / dt
        for j in range(n):
            start = float(u[k]) + slope * j * h
            x = rk4_step_timed(
                lambda xs, tau, start=start, slope=slope: _coupled_rates(
                    xs, start + slope * tau, pm, pa), x, h)
    return out


def _pam_run(t: np.ndarray, theta: np.ndarray, rate: np.ndarray, valves, pp,
             substep: float = 1e-3) -> np.ndarray:
    """Gauge pressure of :data:`PAM_VALVE_SUBSYSTEM`; ``valves(k, gauge)`` gives the duty
    cycles held over sample interval ``k`` (a controller deciding at each sample)."""
    x = PAM_VALVE_SUBSYSTEM.initial_state(pp)
    out = np.empty(t.size)
    for k in range(t.size):
        out[k] = x[0] - pp.p_atm
        if k + 1 == t.size:
            break
        dt = float(t[k + 1] - t[k])
        n = max(1, math.ceil(dt / substep))
        u_in, u_out = valves(k, out[k])
        inputs = [u_in, u_out, float(theta[k]), float(rate[k])]
        du = [0.0, 0.0, (float(theta[k + 1]) - inputs[2]) / dt,
              (float(rate[k + 1]) - inputs[3]) / dt]
        x = integrate(PAM_VALVE_SUBSYSTEM, x, inputs, du, pp, dt / n, n, MATH)
    return out


# ----------------------------------------------------------------------------------- the tests
def _times(duration: float, rate: float) -> np.ndarray:
    return np.arange(int(round(duration * rate)) + 1) / rate


def _passive(ns, s: Sensors, rng) -> dict[str, np.ndarray]:
    t = _times(20.0, s.rate)
    theta, rate, acc = _motion(t, rng)
    torque = models.rig_torque(theta, rate, acc, 0.0, ns["ankle"])
    return {"time": t, "theta": _angle(theta, s, rng), "torque": _torque(torque, s, rng)}


def _baseline(ns) -> float:
    return float(models.rig_torque(0.0, 0.0, 0.0, 0.0, ns["ankle"]))


def _irc(ns, s: Sensors, rng) -> dict[str, np.ndarray]:
    t = _times(21.0, s.rate)
    u = _irc_input(t, rng)
    zeros = np.zeros(t.size)
    fes, _ = _muscle_run(t, u, zeros, zeros, ns["muscle"])
    torque = models.rig_torque(0.0, 0.0, 0.0, fes, ns["ankle"])
    return {"time": t, "pulse_width": u, "torque": _torque(torque, s, rng)}


def _irc_free(ns, s: Sensors, rng) -> dict[str, np.ndarray]:
    t = _times(21.0, s.rate)
    u = _irc_input(t, rng)
    theta = _free_foot_run(t, u, ns["muscle"], ns["ankle"])
    return {"time": t, "pulse_width": u, "theta": _angle(theta, s, rng)}


def _fatigue(ns, s: Sensors, rng) -> dict[str, np.ndarray]:
    t = _times(200.0, s.fatigue_rate)
    u = _fatigue_input(t, rng)
    zeros = np.zeros(t.size)
    fes, _ = _muscle_run(t, u, zeros, zeros, ns["muscle"], substep=5e-3)
    torque = models.rig_torque(0.0, 0.0, 0.0, fes, ns["ankle"])
    return {"time": t, "pulse_width": u, "torque": _torque(torque, s, rng)}


def _active(ns, s: Sensors, rng) -> dict[str, np.ndarray]:
    t = _times(12.0, s.rate)
    theta, rate, acc = _motion(t, rng)
    u = np.where(t >= 0.5, rng.uniform(160.0, 260.0), 0.0)
    fes, _ = _muscle_run(t, u, theta, rate, ns["muscle"])
    torque = models.rig_torque(theta, rate, acc, fes, ns["ankle"])
    return {"time": t, "pulse_width": u, "theta": _angle(theta, s, rng),
            "torque": _torque(torque, s, rng)}


def _pam_joint(ns, s: Sensors, rng, target: float) -> dict[str, np.ndarray]:
    t = _times(12.0, s.rate)
    theta, rate, acc = _motion(t, rng)
    filled = [False]

    def valves(k: int, gauge: float) -> tuple[float, float]:  # inflate once, then hold
        filled[0] = filled[0] or gauge >= target
        return (0.0, 0.0) if filled[0] else (1.0, 0.0)

    p = _pam_run(t, theta, rate, valves, ns["pam_valve"])
    torque = models.rig_torque(theta, rate, acc,
                               models.pam_torque(theta, rate, p, ns["pam_valve"]), ns["ankle"])
    return {"time": t, "pressure": _pressure(p, s, rng), "theta": _angle(theta, s, rng),
            "torque": _torque(torque, s, rng)}


PAM_LOAD = 20.0
"""Test 6: the weight [N] hanging from the PAM on the bench, so that it contracts by a
pressure-dependent amount (a free PAM contracts to eq. (2)'s zero at every pressure)."""


def _pam_volume(ns, s: Sensors, rng, rising: bool) -> dict[str, np.ndarray]:
    pp = ns["pam_valve"]
    pressures = np.arange(50e3, 600e3 + 1, 25e3)
    pressures = pressures if rising else pressures[::-1]
    top = float(pam.max_strain(pp, NUMPY))
    eps = np.array([optimize.brentq(lambda e, p=p: pam.static_force(e, p, pp, MATH) - PAM_LOAD,
                                    -0.5, top) for p in pressures])
    z = eps * pp.l0
    v = models.pam_volume(z, pp)
    return {"pressure": _pressure(pressures, s, rng),
            "contraction": z + rng.normal(0.0, s.contraction_sd, z.size),
            "volume": v + rng.normal(0.0, s.volume_sd, v.size)}


VALVE_DUTIES = (0.25, 0.5, 0.75, 1.0)
VALVE_PHASE = 0.6
"""Test 7: for each duty, inflate at it for 0.6 s then exhaust fully for 0.6 s; then inflate
fully and exhaust at each duty (u_v2 = 0 while inflating, u_v1 = 0 while exhausting)."""


def _valve_schedule(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    phase = np.minimum((t // VALVE_PHASE).astype(int), 4 * len(VALVE_DUTIES) - 1)
    step, inflating = phase // 2, phase % 2 == 0
    duty = np.array(VALVE_DUTIES)[step % len(VALVE_DUTIES)]
    first_half = step < len(VALVE_DUTIES)
    u_in = np.where(inflating, np.where(first_half, duty, 1.0), 0.0)
    u_out = np.where(inflating, 0.0, np.where(first_half, 1.0, duty))
    return u_in, u_out


def _valve_flow(ns, s: Sensors, rng) -> dict[str, np.ndarray]:
    pp = ns["pam_valve"]
    t = _times(4 * len(VALVE_DUTIES) * VALVE_PHASE - 1.0 / s.valve_rate, s.valve_rate)
    u_in, u_out = _valve_schedule(t)
    rest = np.full(t.size, pp.theta0)  # detached: held at its relaxed length, z = 0
    p = _pam_run(t, rest, np.zeros(t.size), lambda k, g: (float(u_in[k]), float(u_out[k])), pp,
                 substep=5e-4)
    flow = models.valve_mass_flow(u_in, u_out, p, pp)
    return {"time": t, "valve_inflate": u_in, "valve_exhaust": u_out,
            "pressure": _pressure(p, s, rng),
            "mass_flow": _quantise(flow + rng.normal(0.0, s.flow_sd, t.size), s.flow_lsb)}


PROTOCOLS: dict[str, str] = {
    "passive": "2 trials of 20 s of the rig's multi-sine motion (about -32..12 deg), 100 Hz",
    "irc": "3 trials of 21 s, foot fixed at 0: ramp 0-300 us over 10 s, then 3 random steps "
           "(90-280 us, 1.5 s on, 1.5 s off), 100 Hz",
    "irc_free": "as irc with the foot hanging free, theta recorded",
    "fatigue": "2 trials of 200 s, foot fixed: 60 s at 300 us, 40 s rest, 60 s at 130-170 us, "
               "40 s rest, 20 Hz",
    "active": "3 trials of 12 s of the multi-sine motion with a fixed 160-260 us from 0.5 s",
    "pam_joint": "3 trials of 12 s of the multi-sine motion, PAM inflated to 200, 400, 600 kPa "
                 "then both valves closed",
    "pam_volume": "2 sweeps (up, down) of 50-600 kPa in 25 kPa steps, 20 N load",
    "valve_flow": "2 trials of 9.6 s: inflate at 0.25-1 duty / exhaust fully, then inflate "
                  "fully / exhaust at 0.25-1 duty, 0.6 s phases, 200 Hz",
}
"""What each virtual test does (the trials are repeats; each starts rested)."""


def _trials(name: str, ns, s: Sensors, rng) -> list[dict[str, np.ndarray]]:
    if name == "passive":
        return [_passive(ns, s, rng) for _ in range(2)]
    if name == "irc":
        return [_irc(ns, s, rng) for _ in range(3)]
    if name == "irc_free":
        return [_irc_free(ns, s, rng) for _ in range(3)]
    if name == "fatigue":
        return [_fatigue(ns, s, rng) for _ in range(2)]
    if name == "active":
        return [_active(ns, s, rng) for _ in range(3)]
    if name == "pam_joint":
        return [_pam_joint(ns, s, rng, target) for target in (200e3, 400e3, 600e3)]
    if name == "pam_volume":
        return [_pam_volume(ns, s, rng, rising) for rising in (True, False)]
    if name == "valve_flow":
        return [_valve_flow(ns, s, rng) for _ in range(2)]
    raise ValueError(f"unknown test '{name}' (known: {', '.join(FORMATS)})")


def run_clinic(truth: ParameterSet, seed: int = 0, sensors: Sensors = Sensors(),
               tests: Iterable[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Run the tests on the model of ``truth`` and record them.

    Parameters
    ----------
    truth
        The patient's (and device's) parameter set.
    seed
        Seed of the sensor noise and of the protocols' random levels and phases.
    sensors
        The sensor model.
    tests
        Which tests (default all of :data:`PROTOCOLS`).

    Returns
    -------
    dict
        ``{test: {column: array}}`` with a ``trial`` column (1, 2, ...).
    """
    ns = models.namespaces(truth.overrides())
    names = list(tests) if tests is not None else list(PROTOCOLS)
    seeds = np.random.SeedSequence(seed).spawn(len(PROTOCOLS))
    out = {}
    for name in names:
        rng = np.random.default_rng(seeds[list(PROTOCOLS).index(name)])
        trials = _trials(name, ns, s=sensors, rng=rng)
        cols = {c: np.concatenate([tr[c] for tr in trials]) for c in trials[0]}
        cols[TRIAL] = np.concatenate([np.full(len(tr[next(iter(tr))]), k + 1)
                                      for k, tr in enumerate(trials)])
        out[name] = cols
    return out


def write_clinic(records: Mapping[str, Mapping[str, np.ndarray]], folder: Path,
                 metadata: Mapping[str, object]) -> list[Path]:
    """Write each test as ``<test>.csv`` in ``folder`` with a ``# key: value`` header."""
    written = []
    for name, cols in records.items():
        fmt = FORMATS[name]
        order = [TRIAL] + list(fmt.names)
        lines = [f"# test: {name} (Definition 1, test {fmt.test}): {fmt.description}",
                 f"# protocol: {PROTOCOLS[name]}"]
        lines += [f"# {k}: {v}" for k, v in metadata.items()]
        lines.append("# units: " + ", ".join(f"{c.name} [{c.unit}]" for c in fmt.columns))
        lines.append(",".join(order))
        table = np.column_stack([np.asarray(cols[c], dtype=float) for c in order])
        body = [",".join([str(int(row[0]))] + [f"{v:.9g}" for v in row[1:]]) for row in table]
        path = folder / f"{name}.csv"
        path.write_text("\n".join(lines + body) + "\n", encoding="utf-8")
        written.append(path)
    return written


def sensors_record(sensors: Sensors) -> dict[str, float]:
    """The sensor model as a flat dict (for the clinic's JSON)."""
    return asdict(sensors)
