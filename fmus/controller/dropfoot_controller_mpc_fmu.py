"""FMU script of the model-predictive controller (built by ``dropfoot build``)."""
from dropfoot.control.mpc.spec import MPC_SPEC
from dropfoot.fmi.mpc_slave import MpcSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootControllerMpc(MpcSlave):
    """Controller FMU 'mpc': see dropfoot.control.mpc."""

    spec = MPC_SPEC
