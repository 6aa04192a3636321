"""FMU script of the 'pam' controller (built by ``dropfoot build``)."""
from dropfoot.control.laws import PAM_SPEC
from dropfoot.fmi.controller_slave import ControllerSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootControllerPam(ControllerSlave):
    """Controller FMU 'pam': see dropfoot.control.laws."""

    spec = PAM_SPEC
