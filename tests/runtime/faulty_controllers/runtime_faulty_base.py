"""The well-behaved part the faulty controller FMUs share (plain pythonfmu, no dropfoot code).

Before ``fault_time`` each is a controller with direct feedthrough: pulse_width =
100 * cycle_time [us], the PAM vented, theta_ref = theta. Beyond the interface it declares
what a controller from elsewhere may: the parameter ``triggered`` (the gait mode the runtime
sets from its cycle source) and a report output ``steps`` (its do_step calls so far, which
the runtime logs). A subclass misbehaves from ``fault_time`` on by overriding
:meth:`misbehave` (called in ``do_step``) or :meth:`_outputs`. It is bundled into each FMU as
a project file.
"""
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class RuntimeFaultyController(Fmi2Slave):
    """The controller interface; behaves until ``fault_time`` [s]."""

    EXTRA_PARAMETERS: tuple = ()
    """Parameters of a subclass, beyond the gait timing and ``fault_time``."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.theta = self.theta_dot = self.cycle_time = self.pressure = 0.0
        self.cycle_period, self.t_swing = 1.1, 0.66
        self.fault_time = 0.1
        self.triggered = 0.0
        self.steps = 0.0
        self._now = 0.0
        for name in ("theta", "theta_dot", "cycle_time", "pressure"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in ("pulse_width", "valve_inflate", "valve_exhaust", "theta_ref"):
            self.register_variable(Real(name, causality=Fmi2Causality.output,
                                        getter=self._getter(name)))
        self.register_variable(Real("steps", causality=Fmi2Causality.output))
        for name in ("cycle_period", "t_swing", "fault_time", "triggered") + \
                self.EXTRA_PARAMETERS:
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))

    def _getter(self, name):
        return lambda: self._outputs()[name]

    def late(self, t):
        """True from ``fault_time`` on."""
        return t >= self.fault_time - 1e-9

    def _outputs(self):
        return {"pulse_width": 100.0 * self.cycle_time, "valve_inflate": 0.0,
                "valve_exhaust": 1.0, "theta_ref": self.theta}

    def misbehave(self, current_time):
        """What the controller does wrong in a step from ``fault_time`` on."""

    def do_step(self, current_time, step_size):
        self._now = current_time + step_size
        self.steps += 1.0
        if self.late(current_time):
            self.misbehave(current_time)
        return True
