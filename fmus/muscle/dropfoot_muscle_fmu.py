"""FMU script of the FES-stimulated tibialis anterior (built by ``dropfoot build``)."""
from dropfoot.fmi.slave import SubsystemSlave
from dropfoot.subsystems import MUSCLE_SUBSYSTEM


class DropfootMuscle(SubsystemSlave):
    """Muscle FMU: pulse width -> recruitment -> activation dynamics with fatigue -> torque."""

    subsystem = MUSCLE_SUBSYSTEM
