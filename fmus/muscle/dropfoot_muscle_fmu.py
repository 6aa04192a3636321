"""FMU script of the FES-stimulated tibialis anterior (built by ``dropfoot build``)."""
from dropfoot.fmi.slave import SubsystemSlave, pin_script_namespace
from dropfoot.model.subsystems import MUSCLE_SUBSYSTEM

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootMuscle(SubsystemSlave):
    """Muscle FMU: pulse width -> recruitment -> activation dynamics with fatigue -> torque."""

    subsystem = MUSCLE_SUBSYSTEM
