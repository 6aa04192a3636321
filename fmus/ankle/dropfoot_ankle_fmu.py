"""FMU script of the ankle-foot rigid body (built by ``dropfoot build``)."""
from dropfoot.fmi.ankle_slave import AnkleSlave
from dropfoot.fmi.slave import pin_script_namespace

pin_script_namespace(globals())  # pythonfmu 0.7 workaround, see its docstring


class DropfootAnkle(AnkleSlave):
    """Ankle FMU: FES, PAM, external torques and ground contact -> ankle angle and velocity."""
