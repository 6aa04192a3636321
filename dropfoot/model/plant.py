"""The plant: the three subsystems and the one list of wires that couples them.

The same wiring serves the FMU co-simulation (:mod:`dropfoot.system.plant` turns
:data:`PLANT_WIRES` into SSP connections) and the monolithic reference
(:class:`CoupledPlant` evaluates the coupled right-hand side from it), so the two engines cannot
disagree on how the plant is put together.

Wires connect an output to an input (``"ankle.theta" -> "muscle.theta"``); the inputs no wire
drives are the commands (:data:`PLANT_COMMANDS`), set by a controller and the environment (the
gait environment gives the ankle the inputs of its ground-contact law).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from dropfoot.model.backend import MATH, Ops
from dropfoot.model.subsystems import (
    ANKLE_SUBSYSTEM,
    MUSCLE_SUBSYSTEM,
    PAM_VALVE_SUBSYSTEM,
    Subsystem,
)

__all__ = ["PLANT_SUBSYSTEMS", "PLANT_WIRES", "PLANT_COMMANDS", "CONTACT_COMMANDS", "CoupledPlant"]

PLANT_SUBSYSTEMS: tuple[Subsystem, ...] = (MUSCLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM, ANKLE_SUBSYSTEM)
"""The subsystems, in the order of the coupled state vector."""

PLANT_WIRES: tuple[tuple[str, str], ...] = (
    ("ankle.theta", "muscle.theta"),
    ("ankle.theta_dot", "muscle.theta_dot"),
    ("ankle.theta", "pam_valve.theta"),
    ("ankle.theta_dot", "pam_valve.theta_dot"),
    ("muscle.torque", "ankle.torque_fes"),
    ("pam_valve.torque", "ankle.torque_pam"),
)
"""``(output, input)`` pairs: the ankle angle and velocity feed both actuators, their torques
feed the ankle (docs/interface.md)."""

CONTACT_COMMANDS: tuple[str, ...] = ("ankle.contact_angle", "ankle.contact_rate",
                                     "ankle.contact_stiffness", "ankle.contact_damping")
"""The ankle's ground-contact inputs, in the order :func:`dropfoot.model.gait.contact_inputs`
returns them: the gait environment drives them (zero stiffness and damping: no contact)."""

PLANT_COMMANDS: tuple[str, ...] = ("muscle.pulse_width", "pam_valve.valve_inflate",
                                   "pam_valve.valve_exhaust", "ankle.torque_ext",
                                   *CONTACT_COMMANDS)
"""The plant inputs no wire drives, in the order :class:`CoupledPlant` takes them: the
controller's commands, any other external moment, then :data:`CONTACT_COMMANDS`."""


def _evaluation_order(subsystems: Sequence[Subsystem],
                      sources: Mapping[str, str]) -> list[Subsystem]:
    """Subsystems in an order where every wired input an output depends on directly is known
    before that output is evaluated; ``ValueError`` on an algebraic loop."""
    known = set(PLANT_COMMANDS)
    order: list[Subsystem] = []
    pending = list(subsystems)
    while pending:
        for sub in pending:
            needs = {f"{sub.name}.{i}" for deps in sub.direct_dependencies().values()
                     for i in deps}
            if all(sources.get(n, n) in known for n in needs):
                order.append(sub)
                known |= {f"{sub.name}.{s.name}" for s in sub.outputs}
                pending.remove(sub)
                break
        else:
            raise ValueError(f"algebraic loop among {', '.join(s.name for s in pending)}")
    return order


class CoupledPlant:
    """The coupled plant as one ODE: state ``y`` (the subsystems' states concatenated in
    :data:`PLANT_SUBSYSTEMS` order) and commands in :data:`PLANT_COMMANDS` order.

    Parameters
    ----------
    params : mapping
        ``{subsystem name: parameter namespace}``.
    ops : Ops
        Numeric backend (floats by default).
    """

    def __init__(self, params: Mapping[str, Any], ops: Ops = MATH) -> None:
        self.params = params
        self.ops = ops
        sources = {target: source for source, target in PLANT_WIRES}
        self.order = _evaluation_order(PLANT_SUBSYSTEMS, sources)
        # every signal gets a slot in one flat list: the commands, then each output
        self.names = list(PLANT_COMMANDS) + [f"{sub.name}.{s.name}" for sub in PLANT_SUBSYSTEMS
                                             for s in sub.outputs]
        slot = {name: k for k, name in enumerate(self.names)}
        self.slices: dict[str, slice] = {}
        self._outputs: dict[str, slice] = {}
        self._inputs: dict[str, list[int]] = {}
        start = 0
        for sub in PLANT_SUBSYSTEMS:
            self.slices[sub.name] = slice(start, start + len(sub.states))
            start += len(sub.states)
            first = slot[f"{sub.name}.{sub.outputs[0].name}"]
            self._outputs[sub.name] = slice(first, first + len(sub.outputs))
            names = (f"{sub.name}.{s.name}" for s in sub.inputs)
            self._inputs[sub.name] = [slot[sources.get(name, name)] for name in names]
        self.size = start

    def initial_state(self) -> list[float]:
        """The subsystems' initial states, concatenated."""
        return [v for sub in PLANT_SUBSYSTEMS for v in sub.initial_state(self.params[sub.name])]

    def _signals(self, y: Sequence[float], commands: Sequence[float]) -> list:
        # An output that does not depend directly on an input is evaluated before that input is
        # known (the ankle's angle, before the torques): its slot still holds nan, which cannot
        # reach a value that is used (_evaluation_order checked the dependencies).
        values: list = [*commands] + [float("nan")] * (len(self.names) - len(commands))
        for sub in self.order:
            u = [values[k] for k in self._inputs[sub.name]]
            values[self._outputs[sub.name]] = sub.output(list(y[self.slices[sub.name]]), u,
                                                         self.params[sub.name], self.ops)
        return values

    def outputs(self, y: Sequence[float], commands: Sequence[float]) -> dict[str, float]:
        """Every output of every subsystem, ``{"muscle.torque": ..., "ankle.theta": ...}``."""
        values = self._signals(y, commands)
        first = len(PLANT_COMMANDS)
        return dict(zip(self.names[first:], values[first:]))

    def derivatives(self, y: Sequence[float], commands: Sequence[float]) -> list:
        """``dy/dt`` of the coupled plant."""
        values = self._signals(y, commands)
        derivatives: list = []
        for sub in PLANT_SUBSYSTEMS:
            u = [values[k] for k in self._inputs[sub.name]]
            derivatives += sub.derivatives(list(y[self.slices[sub.name]]), u,
                                           self.params[sub.name], self.ops)
        return derivatives
