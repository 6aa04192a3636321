"""Control laws: the PID of eq. (21) and the timed valve law, shared by the controller FMUs, the
references and the device runtime. Imports only :mod:`dropfoot.model`."""
