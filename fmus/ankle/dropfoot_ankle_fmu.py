"""FMU script of the ankle-foot rigid body (built by ``dropfoot build``)."""
from dropfoot.fmi.slave import SubsystemSlave
from dropfoot.subsystems import ANKLE_SUBSYSTEM


class DropfootAnkle(SubsystemSlave):
    """Ankle FMU: FES, PAM and external torques -> ankle angle and velocity."""

    subsystem = ANKLE_SUBSYSTEM
