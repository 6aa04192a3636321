"""The three plant subsystems in state-space form, assembled from :mod:`dropfoot.model.equations`.

A :class:`Subsystem` names its inputs, outputs and states (with units), points at its parameter
table, and gives ``derivatives(x, u, p, ops)`` and ``outputs(x, u, p, ops)``. It is the single
description that the FMU adapters (``fmus/*``), the monolithic reference simulator
(:mod:`dropfoot.sim.reference`) and later the optimiser and MPC consume. The names are the FMI
interface contract documented in ``docs/interface.md``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from dropfoot.model.backend import Ops
from dropfoot.model.equations import ankle, muscle, pam, pneumatics
from dropfoot.model.gait import ContactGains, contact_law
from dropfoot.model.parameters import ANKLE, MUSCLE, PAM_VALVE, Parameter

__all__ = ["Signal", "Subsystem", "MUSCLE_SUBSYSTEM", "PAM_VALVE_SUBSYSTEM", "ANKLE_SUBSYSTEM",
           "ANKLE_EXTRAPOLATED", "SUBSYSTEMS", "clip01"]


@dataclass(frozen=True)
class Signal:
    """An input, output or state: name, SI unit, description, start value, display unit."""

    name: str
    unit: str
    description: str
    start: float = 0.0
    display_unit: str | None = None


Vector = Sequence[Any]


@dataclass(frozen=True)
class Subsystem:
    """A subsystem ``dx/dt = f(x, u, p)``, ``y = g(x, u, p)`` over named signals."""

    name: str
    description: str
    parameters: tuple[Parameter, ...]
    inputs: tuple[Signal, ...]
    outputs: tuple[Signal, ...]
    states: tuple[Signal, ...]
    initial_state: Callable[[Any], list]
    derivatives: Callable[[Vector, Vector, Any, Ops], list]
    output: Callable[[Vector, Vector, Any, Ops], list]
    consistency: Callable[[Any, Ops], list[str]] = field(default=lambda p, ops: [])
    """Problems between parameters that single ranges cannot express (empty when consistent)."""
    project: Callable[[list, Any, Ops], list] = field(default=lambda x, p, ops: x)
    """``project(x, p, ops)``: clip a state onto its invariant set after a numerical step
    (round-off guard only). Written over ``ops`` like the equations, because the generated
    integrator of the FMUs (:mod:`dropfoot.model.rk4_codegen`) projects symbolically."""
    feedthrough: dict[str, tuple[str, ...]] | None = None
    """Inputs each output depends on directly (no state in between); ``None``: all inputs.

    Written into ``ModelStructure/Outputs`` so that a master can order the exchange at a
    communication point and find algebraic loops."""
    rates: dict[str, str] = field(default_factory=dict)
    """``{input: the input that is its rate}``: over a communication step the first moves
    linearly at the second, ``u(τ) = u + rate τ``, instead of being held (the ankle's contact
    angle moves with the normative curve). The FMU and :func:`dropfoot.sim.reference.
    simulate_subsystem` both read the inputs so."""
    memory: tuple[Signal, ...] = ()
    """What the FMU keeps between communication steps beyond the ODE state: ``state.<name>``
    locals, saved and restored by get/set FMU state and reset at initialisation; no other
    consumer sees them (the ankle: the previous torques, see :data:`ANKLE_EXTRAPOLATED`)."""

    def direct_dependencies(self) -> dict[str, tuple[str, ...]]:
        """``{output: inputs it depends on directly}`` for every output."""
        every = tuple(s.name for s in self.inputs)
        table = self.feedthrough or {}
        return {s.name: table.get(s.name, every) if self.feedthrough is not None else every
                for s in self.outputs}


def clip01(value: Any, ops: Ops) -> Any:
    """Clip a duty cycle to [0, 1]: a PWM valve cannot be more than fully open."""
    return ops.fmin(ops.fmax(value, 0.0 * value), 1.0 + 0.0 * value)


# ------------------------------------------------------------------------------------------ muscle
def _muscle_initial(p: Any) -> list:
    return [0.0, 0.0, p.fitness_start]


def _muscle_derivatives(x: Vector, u: Vector, p: Any, ops: Ops) -> list:
    activation, activation_rate, fitness = x
    pulse_width = u[0]
    w = muscle.recruitment(pulse_width, p, ops)
    return [
        activation_rate,
        muscle.activation_acceleration(activation, activation_rate, fitness * w, p),
        muscle.fatigue_rate(fitness, w, p),
    ]


def _muscle_output(x: Vector, u: Vector, p: Any, ops: Ops) -> list:
    activation, _, fitness = x
    _, theta, theta_dot = u
    return [muscle.fes_torque(activation, theta, theta_dot, p, ops), activation, fitness]


def _muscle_consistency(p: Any, ops: Ops) -> list[str]:
    if p.u_saturation - p.u_threshold <= 2.0 * p.u_corner:
        return [f"parameters 'u_threshold' = {p.u_threshold!r} us and 'u_saturation' = "
                f"{p.u_saturation!r} us: allowed u_saturation - u_threshold > 2 u_corner "
                f"({2.0 * p.u_corner!r} us)"]
    return []


MUSCLE_SUBSYSTEM = Subsystem(
    name="muscle",
    description="FES-stimulated tibialis anterior: recruitment, activation dynamics, "
                "fatigue (eq. 1)",
    parameters=MUSCLE,
    inputs=(
        Signal("pulse_width", "us", "Stimulation pulse width (0-300 us at 40 Hz)"),
        Signal("theta", "rad", "Ankle angle, dorsiflexion positive", display_unit="deg"),
        Signal("theta_dot", "rad/s", "Ankle angular velocity", display_unit="deg/s"),
    ),
    outputs=(
        Signal("torque", "N.m", "Dorsiflexing FES torque"),
        Signal("activation", "1", "Muscle activation (output of G(s))"),
        Signal("fitness", "1", "Fatigue state f_it of eq. (1); fatigue is 1 - fitness", 1.0),
    ),
    states=(
        Signal("activation", "1", "Activation a"),
        Signal("activation_rate", "1/s", "da/dt"),
        Signal("fitness", "1", "Fitness f_it", 1.0),
    ),
    initial_state=_muscle_initial,
    derivatives=_muscle_derivatives,
    output=_muscle_output,
    consistency=_muscle_consistency,
    feedthrough={"torque": ("theta", "theta_dot"), "activation": (), "fitness": ()},
)


# --------------------------------------------------------------------------------------- pam_valve
def _pam_initial(p: Any) -> list:
    return [p.p_atm + p.pressure_start]


def _pam_kinematics(theta: Any, theta_dot: Any, p: Any, ops: Ops) -> tuple:
    eps = pam.strain(theta, p, ops)
    z_dot = p.l0 * pam.strain_rate(theta, theta_dot, p, ops)
    return eps, z_dot


def _pam_derivatives(x: Vector, u: Vector, p: Any, ops: Ops) -> list:
    u_in, u_out, theta, theta_dot = u
    eps, z_dot = _pam_kinematics(theta, theta_dot, p, ops)
    return [pneumatics.pressure_rate(x[0], clip01(u_in, ops), clip01(u_out, ops), p.l0 * eps,
                                     z_dot, p, ops)]


def _pam_output(x: Vector, u: Vector, p: Any, ops: Ops) -> list:
    _, _, theta, theta_dot = u
    eps, z_dot = _pam_kinematics(theta, theta_dot, p, ops)
    gauge = x[0] - p.p_atm
    force = pam.pam_force(eps, z_dot, gauge, p, ops)
    return [gauge, force, force * pam.moment_arm(theta, p, ops), eps]


def _pam_consistency(p: Any, ops: Ops) -> list[str]:
    problems = []
    limit = math.degrees(math.acos(1.0 / math.sqrt(3.0)))
    if not pam.max_strain(p, ops) > 0.0:
        problems.append(f"parameter 'alpha0' = {p.alpha0!r} rad ({math.degrees(p.alpha0):.1f} deg) "
                        f"gives no contraction: allowed 0 < alpha0 < {limit:.2f} deg "
                        f"(eq. 2 vanishes at cos(alpha0) = 1/sqrt(3))")
    if p.f_s < p.f_k:
        problems.append(f"parameters 'f_s' = {p.f_s!r} < 'f_k' = {p.f_k!r}: allowed f_s >= f_k "
                        f"(static friction is at least the kinetic one)")
    x0 = pam.anchor_distance(p.theta0, p, ops)
    if p.l0 > x0:
        problems.append(f"parameter 'l0' = {p.l0!r} m is longer than the anchor distance "
                        f"{x0:.4g} m at theta0: allowed 0 < l0 <= x(theta0)")
    if p.pressure_start > p.p_supply:
        problems.append(f"parameter 'pressure_start' = {p.pressure_start!r} Pa exceeds 'p_supply' "
                        f"= {p.p_supply!r} Pa: allowed 0 <= pressure_start <= p_supply")
    return problems


def _pam_project(x: list, p: Any, ops: Ops) -> list:
    return [ops.fmin(ops.fmax(x[0], p.p_atm), p.p_atm + p.p_supply)]


PAM_VALVE_SUBSYSTEM = Subsystem(
    name="pam_valve",
    description="Pneumatic artificial muscle with inflate/exhaust solenoid valves (eqs. 2-8, 10)",
    parameters=PAM_VALVE,
    inputs=(
        Signal("valve_inflate", "1", "Duty cycle of valve 1 (supply to PAM), 0..1"),
        Signal("valve_exhaust", "1", "Duty cycle of valve 2 (PAM to atmosphere), 0..1"),
        Signal("theta", "rad", "Ankle angle, dorsiflexion positive", display_unit="deg"),
        Signal("theta_dot", "rad/s", "Ankle angular velocity", display_unit="deg/s"),
    ),
    outputs=(
        Signal("pressure", "Pa", "PAM pressure, gauge", display_unit="kPa"),
        Signal("force", "N", "PAM tension (never negative: a PAM cannot push)"),
        Signal("torque", "N.m", "Dorsiflexing PAM torque"),
        Signal("strain", "1", "PAM contraction ratio of eq. (3)"),
    ),
    states=(Signal("pressure_abs", "Pa", "Absolute PAM pressure", 101325.0, "kPa"),),
    initial_state=_pam_initial,
    derivatives=_pam_derivatives,
    output=_pam_output,
    consistency=_pam_consistency,
    project=_pam_project,
    feedthrough={"pressure": (), "force": ("theta", "theta_dot"),
                 "torque": ("theta", "theta_dot"), "strain": ("theta",)},
)


# ------------------------------------------------------------------------------------------- ankle
_FES, _PAM, _EXT, _ANGLE, _RATE, _STIFFNESS, _DAMPING = range(7)
"""Positions of the ankle's inputs (:data:`ANKLE_SUBSYSTEM`)."""

ANKLE_EXTRAPOLATED: tuple[str, ...] = ("torque_fes", "torque_pam")
"""Inputs the ankle FMU extrapolates linearly over a communication step from their values at
the last two communication points (parameter ``extrapolate_torques``). The actuator torques
are continuous in time (activation and pressure are states), so a first-order hold follows
them closely; the contact moment jumps at toe-off and is instead evaluated inside the ankle
from its contact inputs. Their previous values and the previous step are the FMU's
:attr:`Subsystem.memory`."""


def _ankle_initial(p: Any) -> list:
    return [p.theta_start, p.theta_dot_start]


def _ankle_contact(x: Vector, u: Vector) -> Any:
    """The ground's moment on the foot: the one contact law, of the contact inputs."""
    return contact_law(u[_ANGLE], u[_RATE], x[0], x[1], ContactGains(u[_STIFFNESS], u[_DAMPING]))


def _ankle_derivatives(x: Vector, u: Vector, p: Any, ops: Ops) -> list:
    theta, theta_dot = x
    torque = u[_FES] + u[_PAM] + u[_EXT] + _ankle_contact(x, u)
    return [theta_dot, ankle.angular_acceleration(theta, theta_dot, torque, p, ops)]


def _ankle_output(x: Vector, u: Vector, p: Any, ops: Ops) -> list:
    return [x[0], x[1], _ankle_contact(x, u)]


def _ankle_consistency(p: Any, ops: Ops) -> list[str]:
    if p.extrapolate_torques not in (0.0, 1.0):
        return [f"parameter 'extrapolate_torques' = {p.extrapolate_torques!r}: allowed 0 (hold) "
                f"or 1 (extrapolate)"]
    return []


def _ankle_memory() -> tuple[Signal, ...]:
    previous = tuple(Signal(f"previous_{name}", "N.m",
                            f"{name} the last step taken started from (the extrapolation's "
                            f"previous point)") for name in ANKLE_EXTRAPOLATED)
    return previous + (Signal("previous_step", "s", "Length of the last step taken; 0 before "
                              "the first (the next step holds the torques)",
                              display_unit="ms"),)


_CONTACT_INPUTS = ("contact_angle", "contact_rate", "contact_stiffness", "contact_damping")

ANKLE_SUBSYSTEM = Subsystem(
    name="ankle",
    description="Ankle-foot rigid body, one degree of freedom (eq. 9 with q = theta), with the "
                "ground contact",
    parameters=ANKLE,
    inputs=(
        Signal("torque_fes", "N.m", "FES torque from the muscle"),
        Signal("torque_pam", "N.m", "PAM torque"),
        Signal("torque_ext", "N.m", "Any other external torque (a handle, ...); the ground "
                                    "contact is the contact_* inputs"),
        Signal("contact_angle", "rad", "Angle the ground contact pulls the ankle to (the gait's "
                                       "theta_ref); moves at contact_rate over a step",
               display_unit="deg"),
        Signal("contact_rate", "rad/s", "Rate of contact_angle (the gait's theta_ref_rate)",
               display_unit="deg/s"),
        Signal("contact_stiffness", "N.m/rad", "Stiffness of the ground contact acting now "
                                               "(0: foot in the air)", display_unit="N.m/deg"),
        Signal("contact_damping", "N.m.s/rad", "Damping of the ground contact acting now "
                                               "(0: foot in the air)", display_unit="N.m.s/deg"),
    ),
    outputs=(
        Signal("theta", "rad", "Ankle angle, dorsiflexion positive", display_unit="deg"),
        Signal("theta_dot", "rad/s", "Ankle angular velocity", display_unit="deg/s"),
        Signal("torque_contact", "N.m", "Moment of the ground contact on the foot (contact law "
                                        "of the contact inputs and the state)"),
    ),
    states=(
        Signal("theta", "rad", "Ankle angle", display_unit="deg"),
        Signal("theta_dot", "rad/s", "Ankle angular velocity", display_unit="deg/s"),
    ),
    initial_state=_ankle_initial,
    derivatives=_ankle_derivatives,
    output=_ankle_output,
    consistency=_ankle_consistency,
    feedthrough={"theta": (), "theta_dot": (), "torque_contact": _CONTACT_INPUTS},
    rates={"contact_angle": "contact_rate"},
    memory=_ankle_memory(),
)

SUBSYSTEMS: dict[str, Subsystem] = {
    s.name: s for s in (MUSCLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM, ANKLE_SUBSYSTEM)
}
