"""FMI interface of ``controller_mpc.fmu``: the controller interface plus what the MPC reports.

The inputs, the first four outputs and the bound parameters are those of every controller
(:data:`dropfoot.control.laws.CONTROLLER_INPUTS`, :data:`~dropfoot.control.laws.
CONTROLLER_OUTPUTS`); the other outputs expose the estimator (fitness and activation) and the
solver (time of the last solve, overruns of the deadline, failed QPs). No casadi here: the
build reads this spec for the units.
"""
from __future__ import annotations

from dataclasses import dataclass

from dropfoot.control.laws import CONTROLLER_INPUTS, CONTROLLER_OUTPUTS
from dropfoot.model.parameters import MPC, Parameter
from dropfoot.model.subsystems import Signal

__all__ = ["MpcSpec", "MPC_SPEC", "MPC_REPORTS"]

MPC_REPORTS: tuple[Signal, ...] = (
    Signal("fitness_estimate", "1", "Estimated muscle fitness f_it (EKF, clamped to "
                                    "[f_min, 1])", 1.0),
    Signal("activation_estimate", "1", "Estimated muscle activation (EKF)"),
    Signal("solve_time", "s", "Wall-clock time of the last sample's estimate and solve"),
    Signal("overruns", "1", "Samples whose solve passed the deadline (realtime = 1): the "
                            "shifted previous plan was applied"),
    Signal("failures", "1", "Samples whose QP failed: the shifted previous plan was applied"),
)


@dataclass(frozen=True)
class MpcSpec:
    """Interface of the MPC FMU (the attributes the FMU slaves and the build read)."""

    name: str = "controller_mpc"
    description: str = ("Model-predictive controller of eq. (19): RTI on the shared plant "
                        "equations, EKF of activation and fitness")
    parameters: tuple[Parameter, ...] = MPC
    inputs: tuple[Signal, ...] = CONTROLLER_INPUTS
    outputs: tuple[Signal, ...] = CONTROLLER_OUTPUTS + MPC_REPORTS
    states: tuple[Signal, ...] = (
        Signal("time", "s", "FMU time: end of the last step (the start time before any step)"),
        Signal("last_sample", "1", "Index k of the last sample taken, at t = k sample_period"),
    ) + tuple(Signal(f"held_{s.name}", s.unit, f"{s.description} (held)", s.start,
                     s.display_unit) for s in CONTROLLER_OUTPUTS + MPC_REPORTS)

    def direct_dependencies(self) -> dict[str, tuple[str, ...]]:
        """A sample's outputs follow its inputs: every output depends on them all."""
        every = tuple(s.name for s in self.inputs)
        return {s.name: every for s in self.outputs}


MPC_SPEC = MpcSpec()
