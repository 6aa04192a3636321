"""FMU script of the 'fes' controller (built by ``dropfoot build``)."""
from dropfoot.control.laws import FES_SPEC
from dropfoot.fmi.controller_slave import ControllerSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootControllerFes(ControllerSlave):
    """Controller FMU 'fes': see dropfoot.control.laws."""

    spec = FES_SPEC
