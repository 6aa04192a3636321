"""The one wiring of the plant: the coupled ODE of the reference and the SSP connections of the
co-simulation come from the same list."""
from __future__ import annotations

import math
from dataclasses import replace

import pytest

from dropfoot.model.backend import MATH
from dropfoot.model.plant import (
    PLANT_COMMANDS,
    PLANT_SUBSYSTEMS,
    PLANT_WIRES,
    CoupledPlant,
    _evaluation_order,
)
from dropfoot.model.subsystems import ANKLE_SUBSYSTEM, MUSCLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM
from dropfoot.sim.reference import plant_params
from dropfoot.system.plant import PLANT_CONNECTIONS


def _state():
    """A state away from rest: some activation, some pressure, foot plantarflexed and moving."""
    return [0.3, 0.1, 0.9, 2.5e5, -0.2, 0.7]


def test_derivatives_are_the_subsystems_wired_by_hand():
    params = plant_params()
    plant = CoupledPlant(params)
    y = _state()
    pulse, inflate, exhaust, ext = 180.0, 0.4, 0.0, 1.5
    contact = [-0.1, 0.4, 200.0, 2.0]  # angle, rate, stiffness, damping
    commands = (pulse, inflate, exhaust, ext, *contact)
    theta, theta_dot = y[4], y[5]
    m_in = [pulse, theta, theta_dot]
    p_in = [inflate, exhaust, theta, theta_dot]
    torque_fes = MUSCLE_SUBSYSTEM.output(y[0:3], m_in, params["muscle"], MATH)[0]
    torque_pam = PAM_VALVE_SUBSYSTEM.output(y[3:4], p_in, params["pam_valve"], MATH)[2]
    by_hand = (MUSCLE_SUBSYSTEM.derivatives(y[0:3], m_in, params["muscle"], MATH)
               + PAM_VALVE_SUBSYSTEM.derivatives(y[3:4], p_in, params["pam_valve"], MATH)
               + ANKLE_SUBSYSTEM.derivatives(y[4:6], [torque_fes, torque_pam, ext, *contact],
                                             params["ankle"], MATH))
    assert plant.derivatives(y, commands) == by_hand
    outputs = plant.outputs(y, commands)
    assert outputs["muscle.torque"] == torque_fes and outputs["ankle.theta"] == theta
    assert outputs["ankle.torque_contact"] == 200.0 * (-0.1 - theta) + 2.0 * (0.4 - theta_dot)
    assert all(math.isfinite(v) for v in outputs.values())


def test_the_ankle_is_evaluated_first_and_every_wire_is_a_connection():
    assert [s.name for s in _evaluation_order(PLANT_SUBSYSTEMS, dict(
        (t, s) for s, t in PLANT_WIRES))][0] == "ankle"
    assert {(f"{c.start_component}.{c.start_connector}", f"{c.end_component}.{c.end_connector}")
            for c in PLANT_CONNECTIONS} == set(PLANT_WIRES)
    wired = {target for _, target in PLANT_WIRES}
    every_input = {f"{s.name}.{i.name}" for s in PLANT_SUBSYSTEMS for i in s.inputs}
    assert every_input == wired | set(PLANT_COMMANDS)  # each input driven exactly once


def test_an_algebraic_loop_is_refused():
    """An ankle whose angle depended directly on its torque input would close a loop."""
    looped = replace(ANKLE_SUBSYSTEM, feedthrough={"theta": ("torque_fes",), "theta_dot": ()})
    with pytest.raises(ValueError, match="algebraic loop"):
        _evaluation_order((MUSCLE_SUBSYSTEM, PAM_VALVE_SUBSYSTEM, looped),
                          {t: s for s, t in PLANT_WIRES})
