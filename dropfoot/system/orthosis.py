"""The whole orthosis as one system: gait environment, a controller and the plant (wiring only).

The controller is any FMU with the controller interface (``docs/interface.md``); its
``cycle_period`` and ``t_swing`` are bound to the gait environment's values, so the gait timing
has one setting. The controller reads the IMU's angle (``gait.theta_measured``) and the ankle's
velocity and PAM pressure, and drives the stimulator and the valves; the gait environment gives
the ankle the inputs of the ground-contact law (reference angle and rate, the stiffness and
damping acting now), which the ankle evaluates inside its integration. ``ankle.torque_ext`` is
left free for any other external moment. A controller FMU with prediction-model parameters
(``model.<component>.<name>``, the MPC's) gets the plant's and the gait contact's values bound
to them, so that it predicts the patient the plant FMUs simulate.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from cosim.ssp import Component, Connection, System
from dropfoot.control.mpc.spec import model_bindings
from dropfoot.model.parameters import BOUND_TO_GAIT, GAIT, make_params
from dropfoot.model.timegrid import steps_in
from dropfoot.system.controller_interface import check_controller, with_gait_mode
from dropfoot.system.plant import PLANT_COMPONENTS, PLANT_CONNECTIONS

__all__ = ["ORTHOSIS_CONNECTIONS", "CONTROLLER", "orthosis_system", "controller_multiple"]

CONTROLLER = "controller"
"""Component name of the controller in the system."""

ORTHOSIS_CONNECTIONS = PLANT_CONNECTIONS + (
    Connection("ankle", "theta", "gait", "theta"),
    Connection("gait", "theta_measured", CONTROLLER, "theta"),
    Connection("ankle", "theta_dot", CONTROLLER, "theta_dot"),
    Connection("gait", "cycle_time", CONTROLLER, "cycle_time"),
    Connection("pam_valve", "pressure", CONTROLLER, "pressure"),
    Connection(CONTROLLER, "pulse_width", "muscle", "pulse_width"),
    Connection(CONTROLLER, "valve_inflate", "pam_valve", "valve_inflate"),
    Connection(CONTROLLER, "valve_exhaust", "pam_valve", "valve_exhaust"),
    Connection("gait", "theta_ref", "ankle", "contact_angle"),
    Connection("gait", "theta_ref_rate", "ankle", "contact_rate"),
    Connection("gait", "ground_stiffness", "ankle", "contact_stiffness"),
    Connection("gait", "ground_damping", "ankle", "contact_damping"),
)


def orthosis_system(fmu_dir: Path | str, controller_fmu: Path | str,
                    parameters: Mapping[str, Mapping[str, float]] | None = None,
                    name: str = "orthosis") -> System:
    """Gait, controller, muscle, PAM/valves and ankle wired as one :class:`~cosim.ssp.System`.

    Parameters
    ----------
    fmu_dir
        Folder with ``gait.fmu``, ``muscle.fmu``, ``pam_valve.fmu`` and ``ankle.fmu``.
    controller_fmu
        Any FMU with the controller interface (ours: ``controller_<name>.fmu``); checked by
        :func:`dropfoot.system.controller_interface.check_controller`, which raises
        :class:`~cosim.errors.WiringError` naming every missing or mismatched variable.
    parameters
        ``{component: {parameter: value}}``. ``controller.cycle_period`` and
        ``controller.t_swing`` are taken from the gait's values; setting them apart is an error.
        A controller that declares ``triggered`` gets the gait's unless it is set.
    """
    interface = check_controller(controller_fmu)
    parameters = {k: dict(v) for k, v in (parameters or {}).items()}
    clash = set(BOUND_TO_GAIT) & set(parameters.get(CONTROLLER, {}))
    if clash:
        raise ValueError(f"controller parameter(s) {sorted(clash)} are bound to the gait's: set "
                         f"gait.{sorted(clash)[0]} instead")
    gait = make_params(GAIT, parameters.get("gait"))
    parameters.setdefault(CONTROLLER, {}).update(cycle_period=gait.cycle_period,
                                                  t_swing=gait.t_swing)
    # A model-based controller (the MPC) predicts with the patient the plant FMUs simulate;
    # a model value set on the controller itself wins (a deliberately mismatched model).
    for name, value in model_bindings(interface.variables, parameters).items():
        parameters[CONTROLLER].setdefault(name, value)
    # the gait a model-based controller predicts is this one
    parameters[CONTROLLER] = with_gait_mode(interface, parameters[CONTROLLER],
                                            bool(gait.triggered))
    fmu_dir = Path(fmu_dir).resolve()
    sources = {c: fmu_dir / f"{c}.fmu" for c in ("gait", *PLANT_COMPONENTS)}
    sources[CONTROLLER] = Path(controller_fmu).resolve()
    components = {c: Component(c, str(path), parameters.get(c, {}))
                  for c, path in sources.items()}
    return System(name, components, list(ORTHOSIS_CONNECTIONS))


def controller_multiple(sample_period: float, base_step: float) -> int:
    """Controller communication step as a multiple of the base step (40 Hz at 1 ms: 25)."""
    multiple = steps_in(sample_period, base_step)
    if multiple is None or multiple < 1:
        raise ValueError(f"the controller's sample period {sample_period:g} s is not a multiple "
                         f"of the base step {base_step:g} s")
    return multiple
