"""FMU script of the pneumatic artificial muscle and its two valves (``dropfoot build``)."""
from dropfoot.fmi.slave import SubsystemSlave, pin_script_namespace
from dropfoot.model.subsystems import PAM_VALVE_SUBSYSTEM

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootPamValve(SubsystemSlave):
    """PAM + valves FMU: duty cycles and ankle motion -> pressure, force and torque."""

    subsystem = PAM_VALVE_SUBSYSTEM
