"""FMU script of the 'none' controller (built by ``dropfoot build``)."""
from dropfoot.controllers import NONE_SPEC
from dropfoot.fmi.controller_slave import ControllerSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootControllerNone(ControllerSlave):
    """Controller FMU 'none': see dropfoot.controllers."""

    spec = NONE_SPEC
