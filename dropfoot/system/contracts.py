"""The interface contract of every role an FMU can play in the orthosis, in one place.

A role is a slot of the system (:mod:`dropfoot.system.orthosis`): ``controller``, ``muscle``,
``pam_valve``, ``ankle`` or ``gait``. Its :class:`Contract`, derived from the project's own specs
(:mod:`dropfoot.model.subsystems`, :mod:`dropfoot.model.gait_environment`,
:mod:`dropfoot.control.laws`), has two tiers:

* ``required``: the inputs and outputs the wiring connects, and the parameters the system binds
  by name (the gait timing, ``cycle_period`` and ``t_swing``, shared by the gait environment and
  the controller). An FMU in the slot must have each of them, Real, with this causality;
* ``known``: the role's other parameters of our model. Another tool's FMU need not have them, but
  a variable of that name must be a Real parameter in our unit, because ``--set
  component.name=value`` (SI units) and the parameter studies write it.

A unit the FMU does not declare cannot disagree with the contract (many tools omit units); a
declared unit must be the contract's. ``dropfoot validate`` reports missing units separately.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping

from cosim.interface import Variable
from dropfoot.control.laws import CONTROLLER_INPUTS, CONTROLLER_LAWS, CONTROLLER_OUTPUTS
from dropfoot.model.gait_environment import GAIT_SPEC
from dropfoot.model.parameters import BOUND_TO_GAIT, Parameter
from dropfoot.model.subsystems import SUBSYSTEMS, Signal

__all__ = ["Contract", "CONTRACTS", "CONTROLLER_CONTRACT", "BOUND_TO_GAIT", "contract_problems"]

"""Parameters the system binds from the gait environment to the controller (one gait timing)."""

Terms = Mapping[str, tuple[str, str]]
"""``{variable: (causality, unit)}``."""


@dataclass(frozen=True)
class Contract:
    """What an FMU must offer (``required``) and may offer (``known``) to fill one role."""

    role: str
    description: str
    required: Terms
    known: Terms = field(default_factory=dict)

    def expected(self, name: str) -> tuple[str, str] | None:
        """``(causality, unit)`` the contract gives variable ``name``, ``None`` if it names none."""
        return self.required.get(name) or self.known.get(name)


def _derived(role: str, description: str, inputs: Iterable[Signal], outputs: Iterable[Signal],
             parameters: Iterable[Parameter], bound: Iterable[str] = ()) -> Contract:
    """The contract of a spec: its signals and ``bound`` parameters required, the rest known."""
    units = {p.name: p.unit for p in parameters}
    required = {s.name: ("input", s.unit) for s in inputs}
    required.update({s.name: ("output", s.unit) for s in outputs})
    required.update({name: ("parameter", units[name]) for name in bound})
    known = {name: ("parameter", unit) for name, unit in units.items() if name not in required}
    return Contract(role, description, required, known)


def _controller_parameters() -> list[Parameter]:
    """Every parameter of our controller laws, once (they share names and units)."""
    seen: dict[str, Parameter] = {}
    for law in CONTROLLER_LAWS.values():
        for p in law.parameters:
            seen.setdefault(p.name, p)
    return list(seen.values())


CONTRACTS: dict[str, Contract] = {
    "controller": _derived("controller", "any controller (ours: controller_hybrid/fes/pam/none)",
                           CONTROLLER_INPUTS, CONTROLLER_OUTPUTS, _controller_parameters(),
                           BOUND_TO_GAIT),
    **{name: _derived(name, sub.description, sub.inputs, sub.outputs, sub.parameters)
       for name, sub in SUBSYSTEMS.items()},
    "gait": _derived("gait", GAIT_SPEC.description, GAIT_SPEC.inputs, GAIT_SPEC.outputs,
                     GAIT_SPEC.parameters, BOUND_TO_GAIT),
}
"""Role -> contract: the plant slots, the gait environment and the controller."""

CONTROLLER_CONTRACT: dict[str, tuple[str, str]] = dict(CONTRACTS["controller"].required)
"""The controller's required variables (see :mod:`dropfoot.system.controller_interface`)."""


def contract_problems(variables: Mapping[str, Variable], contract: Contract) -> list[str]:
    """One message per missing or mismatched variable, each naming what the contract needs.

    Parameters
    ----------
    variables
        The FMU's variables by name (:attr:`cosim.interface.Interface.variables`).
    contract
        The role's contract.
    """
    problems = []
    for name, (causality, unit) in contract.required.items():
        if name not in variables:
            problems.append(f"missing {causality} '{name}' [{unit}]")
    for name, var in variables.items():
        expected = contract.expected(name)
        if expected is None:
            continue
        causality, unit = expected
        if var.causality != causality:
            problems.append(f"variable '{name}' has causality '{var.causality}', the contract "
                            f"needs '{causality}'")
        if var.type != "Real":
            problems.append(f"variable '{name}' is of type {var.type}, the contract needs Real")
        if var.unit is not None and var.unit != unit:
            problems.append(f"variable '{name}' has unit '{var.unit}', the contract needs "
                            f"'{unit}'")
    return problems
