"""FMU adapter of the ankle (:data:`dropfoot.model.subsystems.ANKLE_SUBSYSTEM`): its inputs are
not all held over a communication step.

Over ``fmi2DoStep(t_k, h)`` the ankle integrates with the inputs ``u(τ) = u_k + du τ``
(``0 <= τ <= h``, :meth:`AnkleSlave._input_ramp`):

* the contact angle moves at the contact rate the gait gave with it (``Subsystem.rates``): the
  normative curve is piecewise linear, so the ground contact, evaluated inside the ankle's
  derivatives at every RK4 stage, pulls towards where the reference is at that instant;
* with ``extrapolate_torques = 1`` (the default), ``torque_fes`` and ``torque_pam`` are
  extrapolated from the last two communication points, ``du = (u_k - u_{k-1}) / h_{k-1}``
  (:data:`~dropfoot.model.subsystems.ANKLE_EXTRAPOLATED`); with 0 they are held;
* every other input is held.

What "the previous communication point" is: the inputs the last *accepted* step started from
and that step's length ``h_{k-1}`` (the distance between the two points, whatever the length
``h`` of the coming step). They are ``state.previous_*`` locals, so

* the first step after initialisation (``fmi2ExitInitializationMode``, also after
  ``fmi2Reset``) has no previous point (``previous_step = 0``) and holds the torques;
* a step that is discarded (non-finite input or state, Ctrl-C) leaves them untouched;
* ``fmi2SetFMUstate`` restores them with the ODE state: a master that rolls back and repeats a
  step with the same inputs gets the same result bit for bit, one that repeats it with a
  different step size (step-size control) extrapolates along the same slope, and one that sets
  other inputs (an iterative master) extrapolates from the restored point to the new inputs.
"""
from __future__ import annotations

from typing import Any

from pythonfmu import Fmi2Causality, Real

from dropfoot.fmi.slave import STATE_PREFIX, SubsystemSlave
from dropfoot.model.subsystems import ANKLE_EXTRAPOLATED, ANKLE_SUBSYSTEM

__all__ = ["AnkleSlave"]


class AnkleSlave(SubsystemSlave):
    """Ankle FMU: the torques and the ground-contact inputs -> ankle angle and velocity."""

    subsystem = ANKLE_SUBSYSTEM

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        names = [s.name for s in self.subsystem.inputs]
        self._rates = [(names.index(u), names.index(rate))
                       for u, rate in self.subsystem.rates.items()]
        self._extrapolated = [names.index(u) for u in ANKLE_EXTRAPOLATED]
        self._memory = self._fresh_memory()
        for i, sig in enumerate(self.subsystem.memory):
            self.register_variable(
                Real(STATE_PREFIX + sig.name, causality=Fmi2Causality.local,
                     description=f"Internal state: {sig.description}",
                     getter=lambda i=i: self._memory[i],
                     setter=lambda v, i=i: self._set_memory(i, v)),
                nested=False)

    def _fresh_memory(self) -> list[float]:
        """No previous communication point: previous torques 0, previous step 0."""
        return [float(s.start) for s in self.subsystem.memory]

    def _set_memory(self, index: int, value: float) -> None:
        # The memory enters only the next step, never an output: nothing to invalidate.
        self._memory[index] = float(value)

    def exit_initialization_mode(self):
        super().exit_initialization_mode()
        self._memory = self._fresh_memory()

    def _input_ramp(self, step_size: float) -> tuple[list[float], list[float] | None]:
        """``(u0, du)``: the inputs set, the contact angle's rate, the torques' extrapolated
        slope (zero when holding or with no previous communication point)."""
        u0 = list(self._u)
        du = [0.0] * len(u0)
        for u, rate in self._rates:
            du[u] = u0[rate]
        previous_step = self._memory[-1]
        if self._p.extrapolate_torques and previous_step > 0.0:
            for k, i in enumerate(self._extrapolated):
                du[i] = (u0[i] - self._memory[k]) / previous_step
        return u0, du

    def _advance(self, current_time: float, step_size: float) -> list[float] | str:
        result = super()._advance(current_time, step_size)
        if not isinstance(result, str) and step_size > 0.0:
            # This step's start becomes the previous communication point of the next.
            self._memory = [self._u[i] for i in self._extrapolated] + [float(step_size)]
        return result
