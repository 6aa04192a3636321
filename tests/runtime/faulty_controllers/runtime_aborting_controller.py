"""A faulty controller FMU for the runtime's tests: do_step calls os.abort() from fault_time on.

Before ``fault_time`` it is a well-behaved controller with direct feedthrough: pulse_width =
100 * cycle_time [us], the PAM vented, theta_ref = theta.
"""
import os

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class RuntimeAbortingController(Fmi2Slave):
    """do_step calls os.abort() from fault_time on."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.theta = self.theta_dot = self.cycle_time = self.pressure = 0.0
        self.cycle_period, self.t_swing = 1.1, 0.66
        self.fault_time = 0.1
        self._now = 0.0
        for name in ("theta", "theta_dot", "cycle_time", "pressure"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("pulse_width", "valve_inflate", "valve_exhaust", "theta_ref"):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=self._getter(name)))
        for name in ("cycle_period", "t_swing", "fault_time"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))

    def _getter(self, name):
        return lambda: self._outputs()[name]

    def _outputs(self):
        return {"pulse_width": 100.0 * self.cycle_time, "valve_inflate": 0.0,
                "valve_exhaust": 1.0, "theta_ref": self.theta}

    def do_step(self, current_time, step_size):
        self._now = current_time + step_size
        if current_time >= self.fault_time - 1e-9:
            os.abort()
        return True
