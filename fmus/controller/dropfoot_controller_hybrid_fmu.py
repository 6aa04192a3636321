"""FMU script of the 'hybrid' controller (built by ``dropfoot build``)."""
from dropfoot.control.laws import HYBRID_SPEC
from dropfoot.fmi.controller_slave import ControllerSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootControllerHybrid(ControllerSlave):
    """Controller FMU 'hybrid': see dropfoot.control.laws."""

    spec = HYBRID_SPEC
