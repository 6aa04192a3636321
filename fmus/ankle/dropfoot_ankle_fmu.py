"""FMU script of the ankle-foot rigid body (built by ``dropfoot build``)."""
from dropfoot.fmi.slave import SubsystemSlave, pin_script_namespace
from dropfoot.model.subsystems import ANKLE_SUBSYSTEM

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootAnkle(SubsystemSlave):
    """Ankle FMU: FES, PAM and external torques -> ankle angle and velocity."""

    subsystem = ANKLE_SUBSYSTEM
