"""Monolithic reference simulator: the coupled plant as one ODE, solved by scipy at tight tolerance.

It evaluates the same :mod:`dropfoot.model.subsystems` (hence the same equations) as the FMUs but
with every state in a single ``solve_ivp`` call, so there is no co-simulation coupling error: it is
the ground truth for the tests. Two entry points:

* :func:`simulate_subsystem` drives one subsystem with inputs held piecewise constant over a time
  grid, exactly the inputs a co-simulation master gives an FMU (an input with a declared rate,
  ``Subsystem.rates``, moves at it over each interval, as the FMU moves it);
* :func:`simulate_plant` couples muscle, PAM/valves and ankle (FES and PAM torques feed the
  ankle; the ankle angle feeds both actuators) under a control law ``control(t, signals)``,
  optionally sampled and held every ``control_period`` as a digital controller is, and an
  environment that gives the ankle its ground-contact inputs continuously in time.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from dropfoot.model.backend import MATH
from dropfoot.model.parameters import ParameterError, make_params
from dropfoot.model.plant import CONTACT_COMMANDS, PLANT_SUBSYSTEMS, CoupledPlant
from dropfoot.model.subsystems import (
    Subsystem,
)
from dropfoot.model.timegrid import sample_at

__all__ = ["SimulationResult", "simulate_subsystem", "PlantControl", "plant_params",
           "simulate_plant", "NO_CONTACT", "DEFAULT_RTOL", "DEFAULT_ATOL"]

DEFAULT_RTOL = 1e-10
DEFAULT_ATOL = 1e-10
"""Tight default tolerances: the reference must be far more accurate than what it checks."""


@dataclass
class SimulationResult:
    """Time series of a reference run: ``time`` and ``signals[name]`` arrays of equal length.

    Signal names follow the co-simulation's ``<instance>.<variable>`` convention, e.g.
    ``ankle.theta``, ``muscle.torque``, ``pam_valve.pressure``.
    """

    time: np.ndarray
    signals: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]


def _solve(rhs, t0: float, t1: float, x0, rtol: float, atol: float, method: str) -> np.ndarray:
    # The solver passes the state as an array; its elements would reach the MATH equations as
    # numpy scalars, whose arithmetic is slower than a float's. One tolist() hands them plain
    # floats: the same doubles, the same results (tests/sim/test_reference_floats.py).
    sol = solve_ivp(lambda t, y: rhs(t, y.tolist()), (t0, t1), x0, method=method, rtol=rtol,
                    atol=atol)
    if not sol.success:
        raise RuntimeError(f"reference integration failed on [{t0:g}, {t1:g}] s: {sol.message}")
    return sol.y[:, -1]


def simulate_subsystem(subsystem: Subsystem, times: np.ndarray, inputs: np.ndarray,
                       params: Mapping[str, float] | SimpleNamespace | None = None, *,
                       rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                       method: str = "LSODA") -> SimulationResult:
    """Integrate one subsystem with inputs held constant on each interval of ``times`` (an
    input with a declared rate, ``subsystem.rates``, moves at it from the interval's start).

    Parameters
    ----------
    subsystem
        One of :data:`dropfoot.model.subsystems.SUBSYSTEMS`.
    times
        Increasing grid ``t_0 < t_1 < ... < t_n`` [s].
    inputs
        Array ``(n, n_inputs)``: row ``k`` is applied on ``[t_k, t_{k+1})``, in the order of
        ``subsystem.inputs``.
    params
        Parameter overrides (dict) or a ready namespace; defaults otherwise.

    Returns
    -------
    SimulationResult
        Outputs (and states, as ``state.<name>``) at every grid time, outputs evaluated with the
        inputs of the interval that ends there, as an FMU reports them after ``do_step``.
    """
    p = params if isinstance(params, SimpleNamespace) else make_params(subsystem.parameters,
                                                                       params)
    times = np.asarray(times, dtype=float)
    inputs = np.atleast_2d(np.asarray(inputs, dtype=float))
    x = np.array(subsystem.initial_state(p), dtype=float)
    outs = np.empty((len(times), len(subsystem.outputs)))
    states = np.empty((len(times), len(subsystem.states)))
    outs[0] = subsystem.output(list(x), list(inputs[0]), p, MATH)
    states[0] = x
    names = [s.name for s in subsystem.inputs]
    rates = [(names.index(u), names.index(rate)) for u, rate in subsystem.rates.items()]
    for k in range(len(times) - 1):
        u = [float(v) for v in inputs[k]]

        def rhs(t, y, u=u, t0=times[k]):
            return subsystem.derivatives(list(y), _moved(u, rates, t - t0), p, MATH)

        x = _solve(rhs, times[k], times[k + 1], x, rtol, atol, method)
        outs[k + 1] = subsystem.output(list(x), u, p, MATH)  # the inputs set, as an FMU
        states[k + 1] = x
    signals = {f"{subsystem.name}.{s.name}": outs[:, i] for i, s in enumerate(subsystem.outputs)}
    signals.update({f"{subsystem.name}.state.{s.name}": states[:, i]
                    for i, s in enumerate(subsystem.states)})
    return SimulationResult(times, signals)


def _moved(u: list[float], rates: Sequence[tuple[int, int]], tau: float) -> list[float]:
    """The inputs ``tau`` into an interval: each input with a rate moved along it."""
    if not rates:
        return u
    moved = list(u)
    for i, rate in rates:
        moved[i] = u[i] + u[rate] * tau
    return moved


@dataclass(frozen=True)
class PlantControl:
    """Commands to the plant: stimulator, valves, and the external torque on the foot."""

    pulse_width: float = 0.0
    valve_inflate: float = 0.0
    valve_exhaust: float = 0.0
    torque_ext: float = 0.0


ControlLaw = Callable[[float, Mapping[str, float]], PlantControl]
"""``control(t, signals) -> PlantControl``; ``signals`` holds the plant outputs at ``t``."""

Environment = Callable[[float], Sequence[float]]
"""``environment(t) -> contact inputs`` of the ankle at ``t``, in
:data:`~dropfoot.model.plant.CONTACT_COMMANDS` order (``contact_angle`` [rad], ``contact_rate``
[rad/s], ``contact_stiffness`` [N.m/rad], ``contact_damping`` [N.m.s/rad]; e.g.
:func:`dropfoot.model.gait.contact_inputs`): evaluated inside the ODE at every instant, unlike
the sampled commands of the control law, so the ankle's contact law acts continuously."""

NO_CONTACT: tuple[float, ...] = (0.0,) * len(CONTACT_COMMANDS)
"""Contact inputs of a foot that touches nothing (zero stiffness and damping)."""

_PLANT = PLANT_SUBSYSTEMS


def plant_params(overrides: Mapping[str, Mapping[str, float]] | None = None
                 ) -> dict[str, SimpleNamespace]:
    """Parameter namespaces of the three subsystems, ``{"muscle": ..., "pam_valve": ..., ...}``."""
    overrides = overrides or {}
    unknown = set(overrides) - {s.name for s in _PLANT}
    if unknown:
        raise KeyError(f"unknown subsystem(s) {sorted(unknown)}; known: muscle, pam_valve, ankle")
    params = {s.name: make_params(s.parameters, overrides.get(s.name)) for s in _PLANT}
    problems = [msg for s in _PLANT for msg in s.consistency(params[s.name], MATH)]
    if problems:  # the same checks the FMUs make at initialisation
        raise ParameterError(problems)
    return params


def _commands(c: PlantControl, contact: Sequence[float] = NO_CONTACT) -> tuple[float, ...]:
    """The commands in :data:`~dropfoot.model.plant.PLANT_COMMANDS` order."""
    return (c.pulse_width, c.valve_inflate, c.valve_exhaust, c.torque_ext, *contact)


def _contact(environment: "Environment | None", t: float) -> Sequence[float]:
    return NO_CONTACT if environment is None else environment(t)


def _plant_rhs(plant: CoupledPlant, y, c: PlantControl, t: float = 0.0,
               environment: "Environment | None" = None) -> list:
    return plant.derivatives(y, _commands(c, _contact(environment, t)))


def simulate_plant(t_end: float, control: ControlLaw, *,
                   params: Mapping[str, SimpleNamespace] | None = None,
                   control_period: float | None = None, output_interval: float = 1e-2,
                   environment: Environment | None = None, breaks: Sequence[float] = (),
                   rtol: float = DEFAULT_RTOL, atol: float = DEFAULT_ATOL,
                   method: str = "LSODA") -> SimulationResult:
    """Simulate the coupled plant from its initial state to ``t_end``.

    Parameters
    ----------
    t_end
        End time [s].
    control
        Control law; evaluated continuously inside the ODE when ``control_period`` is None,
        otherwise sampled at ``k * control_period`` and held (a digital controller).
    params
        From :func:`plant_params`; defaults otherwise.
    control_period
        Sampling period of the control law [s], e.g. 1/40 s for the 40 Hz stimulator.
    output_interval
        Spacing of the returned samples [s].
    environment
        The ankle's ground-contact inputs as functions of time (:data:`Environment`); the
        contact moment, the ankle's ``torque_contact``, is also recorded as
        ``environment.torque_ext``. None: no contact.
    breaks
        Times at which the environment is discontinuous (toe-off): the integration restarts
        there instead of stepping over the jump.

    Returns
    -------
    SimulationResult
        Every plant output plus the commands (``control.pulse_width`` ...) at each sample.
    """
    params = dict(params or plant_params())
    plant = CoupledPlant(params)
    y = np.array(plant.initial_state(), dtype=float)
    n_out = int(round(t_end / output_interval))
    sample_times = np.linspace(0.0, n_out * output_interval, n_out + 1)
    grid = sample_times
    if control_period is not None:
        n_ctrl = int(round(t_end / control_period))
        grid = np.union1d(grid, np.linspace(0.0, n_ctrl * control_period, n_ctrl + 1))
    extra = np.asarray([b for b in breaks if 0.0 < b < sample_times[-1]], dtype=float)
    grid = np.union1d(grid, extra)
    # Grid points that coincide up to round-off would make zero-length intervals.
    intervals = grid[np.concatenate(([True], np.diff(grid) > 1e-9))]
    rows: dict[str, list[float]] = {}

    def measured(yv) -> dict[str, float]:
        # The outputs a controller reads (angle, velocity, pressure) do not depend on the
        # commands (no direct feedthrough), so its view of the plant needs only the state.
        return plant.outputs(yv, _commands(PlantControl()))

    def record(t: float, yv, c: PlantControl) -> None:
        sig = plant.outputs(yv, _commands(c, _contact(environment, t)))
        sig.update({f"control.{k}": v for k, v in vars(c).items()})
        if environment is not None:
            sig["environment.torque_ext"] = sig["ankle.torque_contact"]
        for k, v in sig.items():
            rows.setdefault(k, []).append(v)

    held = control(0.0, measured(y))
    record(0.0, y, held)
    for t0, t1 in zip(intervals[:-1], intervals[1:]):
        if control_period is None:
            def rhs(t, yv):
                return _plant_rhs(plant, yv, control(t, measured(yv)), t, environment)
        else:
            if sample_at(t0, control_period) is not None:
                held = control(t0, measured(y))

            def rhs(t, yv, c_now=held):
                return _plant_rhs(plant, yv, c_now, t, environment)
        y = _solve(rhs, t0, t1, y, rtol, atol, method)
        if sample_at(t1, output_interval) is not None:
            record(t1, y, held if control_period is not None else control(t1, measured(y)))
    return SimulationResult(sample_times, {k: np.asarray(v) for k, v in rows.items()})
