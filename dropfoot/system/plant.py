"""The wiring of the plant FMUs (muscle, PAM with valves, ankle) per ``docs/interface.md``.

Pure wiring, no physics: the ankle angle and velocity feed both actuators, and their torques
feed the ankle. The commands (``muscle.pulse_width``, ``pam_valve.valve_inflate``,
``pam_valve.valve_exhaust``), ``ankle.torque_ext`` and the ankle's ground-contact inputs
(``ankle.contact_*``; unset: start 0, no contact) are left unconnected for a controller, the
gait environment or the master's ``inputs=``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from cosim.ssp import Component, Connection, System
from dropfoot.model.plant import PLANT_COMMANDS, PLANT_SUBSYSTEMS, PLANT_WIRES

__all__ = ["PLANT_COMPONENTS", "PLANT_CONNECTIONS", "PLANT_COMMANDS", "plant_system"]

PLANT_COMPONENTS = tuple(sub.name for sub in PLANT_SUBSYSTEMS)
"""Component names, which are also the FMU file stems (``<name>.fmu``)."""


def _connection(source: str, target: str) -> Connection:
    (out_component, output), (in_component, input_) = (n.split(".", 1) for n in (source, target))
    return Connection(out_component, output, in_component, input_)


PLANT_CONNECTIONS = tuple(_connection(source, target) for source, target in PLANT_WIRES)
"""The wires of :data:`dropfoot.model.plant.PLANT_WIRES` as SSP connections (the one list)."""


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
