"""FMU script of the gait environment (built by ``dropfoot build``)."""
from dropfoot.fmi.gait_slave import GaitSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootGait(GaitSlave):
    """Gait environment FMU: cycle timing, reference angle, ground contact, IMU noise."""
