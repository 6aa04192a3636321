"""The role contracts follow the interface of issue 10: the ground contact's inputs go from the
gait to the ankle, which evaluates the law (docs/interface.md)."""
from __future__ import annotations

from cosim.interface import Variable
from dropfoot.system.contracts import CONTRACTS, contract_problems
from dropfoot.system.orthosis import ORTHOSIS_CONNECTIONS


def _variables(**terms: tuple[str, str]) -> dict[str, Variable]:
    return {name: Variable(name, k, causality, "continuous", "Real", unit)
            for k, (name, (causality, unit)) in enumerate(terms.items())}


def test_an_ankle_of_the_old_interface_is_refused_naming_the_contact_inputs():
    """An ankle that takes the contact moment as torque_ext only lacks the law's inputs and the
    moment it reports; each is named with its unit."""
    old = _variables(torque_fes=("input", "N.m"), torque_pam=("input", "N.m"),
                     torque_ext=("input", "N.m"), theta=("output", "rad"),
                     theta_dot=("output", "rad/s"))
    problems = contract_problems(old, CONTRACTS["ankle"])
    assert sorted(problems) == sorted([
        "missing input 'contact_angle' [rad]", "missing input 'contact_rate' [rad/s]",
        "missing input 'contact_stiffness' [N.m/rad]",
        "missing input 'contact_damping' [N.m.s/rad]", "missing output 'torque_contact' [N.m]"])


def test_a_gait_of_the_old_interface_is_refused_naming_the_law_inputs():
    """A gait that outputs the moment instead of the law's inputs: the rate, stiffness and
    damping outputs are missing; its leftover theta_dot input and torque_ext output are not the
    contract's business."""
    old = _variables(theta=("input", "rad"), theta_dot=("input", "rad/s"),
                     cycle_time=("output", "s"), theta_ref=("output", "rad"),
                     torque_ext=("output", "N.m"), theta_measured=("output", "rad"),
                     cycle_index=("output", "1"), in_swing=("output", "1"),
                     cycle_period=("parameter", "s"), t_swing=("parameter", "s"))
    assert sorted(contract_problems(old, CONTRACTS["gait"])) == sorted([
        "missing output 'theta_ref_rate' [rad/s]",
        "missing output 'ground_stiffness' [N.m/rad]",
        "missing output 'ground_damping' [N.m.s/rad]"])


def test_every_contact_connection_joins_variables_of_one_unit_in_the_contracts():
    """The four gait -> ankle wires connect an output of the gait contract to an input of the
    ankle contract with the same unit, and nothing drives ankle.torque_ext any more."""
    wires = [c for c in ORTHOSIS_CONNECTIONS
             if (c.start_component, c.end_component) == ("gait", "ankle")]
    assert {c.end_connector for c in wires} == {"contact_angle", "contact_rate",
                                                "contact_stiffness", "contact_damping"}
    for c in wires:
        out_causality, out_unit = CONTRACTS["gait"].required[c.start_connector]
        in_causality, in_unit = CONTRACTS["ankle"].required[c.end_connector]
        assert (out_causality, in_causality) == ("output", "input") and out_unit == in_unit, c
    assert not [c for c in ORTHOSIS_CONNECTIONS
                if (c.end_component, c.end_connector) == ("ankle", "torque_ext")]
