"""The wiring of the plant FMUs (muscle, PAM with valves, ankle) per ``docs/interface.md``.

Pure wiring, no physics: the ankle angle and velocity feed both actuators, and their torques
feed the ankle. The commands (``muscle.pulse_width``, ``pam_valve.valve_inflate``,
``pam_valve.valve_exhaust``) and ``ankle.torque_ext`` are left unconnected for a controller or
the master's ``inputs=``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from cosim.ssp import Component, Connection, System

__all__ = ["PLANT_COMPONENTS", "PLANT_CONNECTIONS", "PLANT_COMMANDS", "plant_system"]

PLANT_COMPONENTS = ("muscle", "pam_valve", "ankle")
"""Component names, which are also the FMU file stems (``<name>.fmu``)."""

PLANT_CONNECTIONS = (
    Connection("ankle", "theta", "muscle", "theta"),
    Connection("ankle", "theta_dot", "muscle", "theta_dot"),
    Connection("ankle", "theta", "pam_valve", "theta"),
    Connection("ankle", "theta_dot", "pam_valve", "theta_dot"),
    Connection("muscle", "torque", "ankle", "torque_fes"),
    Connection("pam_valve", "torque", "ankle", "torque_pam"),
)

PLANT_COMMANDS = ("muscle.pulse_width", "pam_valve.valve_inflate", "pam_valve.valve_exhaust",
                  "ankle.torque_ext")
"""The plant inputs no connection drives."""


def plant_system(fmu_dir: Path | str,
                 parameters: Mapping[str, Mapping[str, float]] | None = None,
                 name: str = "plant") -> System:
    """The coupled plant as a :class:`~cosim.ssp.System`.

    Parameters
    ----------
    fmu_dir
        Folder holding ``muscle.fmu``, ``pam_valve.fmu`` and ``ankle.fmu`` (``dropfoot build``);
        sources are written as absolute paths.
    parameters
        ``{component: {parameter: value}}`` bound at initialisation.
    name
        System name.
    """
    parameters = parameters or {}
    fmu_dir = Path(fmu_dir).resolve()
    components = {c: Component(c, str(fmu_dir / f"{c}.fmu"), dict(parameters.get(c, {})))
                  for c in PLANT_COMPONENTS}
    return System(name, components, list(PLANT_CONNECTIONS))
