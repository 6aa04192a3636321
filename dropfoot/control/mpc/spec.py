"""FMI interface of ``controller_mpc.fmu``: the controller interface plus what the MPC reports.

The first four inputs, the first four outputs and the bound parameters are those of every
controller (:data:`dropfoot.control.laws.CONTROLLER_INPUTS`, :data:`~dropfoot.control.laws.
CONTROLLER_OUTPUTS`); two more inputs take the loop timing a device host measures
(:data:`~dropfoot.control.laws.HOST_TIMING_INPUTS`, left at 0 in co-simulation); the other
outputs expose the estimator (fitness and activation) and the
solver (time of the last solve, overruns of the deadline, failed QPs) and the estimator's
restarts at its innovation gate. Beside the MPC's own
parameters (:data:`dropfoot.model.parameters.MPC`) the FMU has the prediction model's
(:data:`MODEL_PARAMETERS`, ``model.<component>.<name>``), which
:func:`dropfoot.system.orthosis.orthosis_system` binds to the patient's plant values. No
casadi here: the build reads this spec for the units.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping

from dropfoot.control.laws import (
    CONTROLLER_INPUTS,
    CONTROLLER_OUTPUTS,
    HOST_TIMING_INPUTS,
    controller_consistency,
)
from dropfoot.model.backend import MATH
from dropfoot.model.parameters import ANKLE, GAIT, MPC, MUSCLE, PAM_VALVE, Parameter, make_params
from dropfoot.model.plant import PLANT_SUBSYSTEMS
from dropfoot.model.subsystems import Signal

__all__ = ["MpcSpec", "MPC_SPEC", "MPC_REPORTS", "LoopTiming", "MPC_MODEL_IDENTIFIER",
           "mpc_consistency", "MODEL_PREFIX", "MODEL_PARAMETERS",
           "MODEL_GAIT_PARAMETERS", "model_parameter_name", "split_model_parameters",
           "model_bindings"]

MODEL_PREFIX = "model."
"""Prefix of the prediction model's parameters in the FMU: ``model.<component>.<name>``."""
MODEL_GAIT_PARAMETERS = ("contact_stiffness", "contact_damping")
"""The gait parameters the prediction model reads (the stance contact)."""
_MODEL_TABLES: dict[str, tuple[Parameter, ...]] = {
    "muscle": MUSCLE, "pam_valve": PAM_VALVE, "ankle": ANKLE,
    "gait": tuple(p for p in GAIT if p.name in MODEL_GAIT_PARAMETERS)}


def model_parameter_name(component: str, name: str) -> str:
    """The FMU name of a prediction-model parameter: ``model.muscle.tau_fat``."""
    return f"{MODEL_PREFIX}{component}.{name}"


MODEL_PARAMETERS: tuple[Parameter, ...] = tuple(
    replace(p, name=model_parameter_name(component, p.name), search=None,
            description=f"Prediction model, {component}: {p.description} (the patient the "
                        f"MPC assumes; the orthosis binds it to {component}.{p.name})")
    for component, table in _MODEL_TABLES.items() for p in table)
"""The plant (and contact) parameters the MPC predicts with, as FMU parameters: an
identified patient's set reaches the prediction model through them (table defaults, the same
as the plant FMUs')."""


def split_model_parameters(values: Mapping[str, float]
                           ) -> tuple[dict[str, dict[str, float]], dict[str, float]]:
    """``{"model.muscle.tau_fat": 40, ...}`` -> ``({"muscle": {"tau_fat": 40}}, gait)``: the
    plant overrides and the gait (contact) overrides of the prediction model; other names are
    left out."""
    plant: dict[str, dict[str, float]] = {}
    gait: dict[str, float] = {}
    for key, value in values.items():
        if not key.startswith(MODEL_PREFIX):
            continue
        component, _, name = key[len(MODEL_PREFIX):].partition(".")
        if component == "gait":
            gait[name] = float(value)
        else:
            plant.setdefault(component, {})[name] = float(value)
    return plant, gait


def model_bindings(names: Iterable[str], parameters: Mapping[str, Mapping[str, float]]
                   ) -> dict[str, float]:
    """Values for a controller FMU's ``model.*`` parameters among ``names`` from the plant and
    gait components' ``parameters`` (``{component: {name: value}}``): the patient the
    co-simulation runs is the one the MPC predicts. Names whose component value is not given
    keep the FMU's default (the table's, as the plant FMU's)."""
    bound = {}
    for key in names:
        if not key.startswith(MODEL_PREFIX):
            continue
        component, _, name = key[len(MODEL_PREFIX):].partition(".")
        if name in parameters.get(component, {}):
            bound[key] = float(parameters[component][name])
    return bound

@dataclass(frozen=True)
class LoopTiming:
    """What a host measures of its loop at a sample (the inputs :data:`~dropfoot.control.laws.
    HOST_TIMING_INPUTS`; 0:
    the co-simulation master, where a sample's measurement is of its instant and its command
    acts from it)."""

    sensor_age: float = 0.0
    """Age of the measurement at the sample instant [s]."""
    last_send_delay: float = 0.0
    """How long after its sample instant the last sample's command was sent [s]."""


MPC_REPORTS: tuple[Signal, ...] = (
    Signal("fitness_estimate", "1", "Estimated muscle fitness f_it (EKF, clamped to "
                                    "[f_min, 1])", 1.0),
    Signal("activation_estimate", "1", "Estimated muscle activation (EKF)"),
    Signal("solve_time", "s", "Wall-clock time of the last sample's estimate and solve"),
    Signal("overruns", "1", "Samples whose solve passed the deadline (realtime = 1): the "
                            "shifted previous plan was applied"),
    Signal("failures", "1", "Samples whose QP failed: the shifted previous plan was applied"),
    Signal("estimator_restarts", "1", "Measurements past the estimator's innovation gate: the "
                                      "model could not explain them, the measured states "
                                      "restarted from them"),
)


MPC_MODEL_IDENTIFIER = "DropfootControllerMpc"
"""The model identifier of our ``controller_mpc.fmu`` (its script's class): a run recognises it
and checks ``--set controller.*`` against :attr:`MpcSpec.parameters` before it starts."""


def mpc_consistency(p: Any) -> list[str]:
    """The controllers' checks, a horizon of at least one sample, and the plant subsystems'
    own checks on the prediction model's parameters (those the plant FMUs make)."""
    problems = controller_consistency(p)
    plant, _ = split_model_parameters(vars(p))
    for sub in PLANT_SUBSYSTEMS:
        values = make_params(sub.parameters, plant.get(sub.name), check=False)
        problems += [f"prediction model: {msg}" for msg in sub.consistency(values, MATH)]
    if p.horizon < p.sample_period:
        problems.append(f"parameter 'horizon' = {p.horizon!r} s: allowed horizon >= "
                        f"sample_period ({p.sample_period!r} s)")
    for name in ("substeps", "estimator_substeps"):
        if getattr(p, name) != int(getattr(p, name)):
            problems.append(f"parameter '{name}' = {getattr(p, name)!r}: allowed an integer")
    return problems


@dataclass(frozen=True)
class MpcSpec:
    """Interface of the MPC FMU (the attributes the FMU slaves and the build read)."""

    name: str = "controller_mpc"
    description: str = ("Model-predictive controller of eq. (19): RTI on the shared plant "
                        "equations, EKF of activation and fitness")
    parameters: tuple[Parameter, ...] = MPC + MODEL_PARAMETERS
    inputs: tuple[Signal, ...] = CONTROLLER_INPUTS + HOST_TIMING_INPUTS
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
