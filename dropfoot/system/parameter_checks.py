"""The one check of parameter values: names, units and ranges against the tables, and the
consistency rules of every component (:func:`validate_parameters`).

It is used by :class:`~dropfoot.system.scenario.Scenario` (every run), by the parameter set
files (:mod:`dropfoot.system.parameter_files`, so that a bad file is named) and by the engines
before they wire anything.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

from dropfoot.control.laws import controller_consistency
from dropfoot.control.mpc.spec import MPC_SPEC, mpc_consistency
from dropfoot.model.backend import MATH
from dropfoot.model.gait_environment import gait_consistency
from dropfoot.model.parameters import BOUND_TO_GAIT, CONTROLLERS, GAIT, ParameterError, make_params
from dropfoot.model.subsystems import SUBSYSTEMS

__all__ = ["validate_parameters"]


def _table_problems(component: str, table, values: Mapping[str, float],
                    consistency: Callable[[Any], list[str]] | None = None) -> list[str]:
    """The problems of one component's values, each prefixed by the component."""
    try:
        params = make_params(table, values)
    except ParameterError as exc:
        return [f"{component}: {p}" for p in exc.problems]
    return [f"{component}: {p}" for p in (consistency(params) if consistency else [])]


def validate_parameters(parameters: Mapping[str, Mapping[str, float]],
                        controller: str | None) -> None:
    """Check parameter overrides against the tables before anything is instantiated.

    Parameters
    ----------
    parameters
        ``{component: {parameter: value}}`` as from
        :func:`dropfoot.system.scenario.parse_assignments`.
    controller
        One of :data:`dropfoot.control.laws.CONTROLLER_NAMES`, whose table checks
        ``controller.*``; ``"controller_mpc"`` for our MPC FMU (its parameters and the
        prediction model's); None for a foreign controller FMU (its parameters are checked
        against its modelDescription by the master).

    Raises
    ------
    dropfoot.model.parameters.ParameterError
        Listing every unknown name, out-of-range value and inconsistency, each prefixed by its
        component; also for the periodic-gait requirement (``gait.triggered = 0``) and for
        ``controller.cycle_period``/``t_swing``, which are the gait's.
    """

    tables = {"gait": (GAIT, gait_consistency)}
    for name in ("muscle", "pam_valve", "ankle"):  # the checks the FMUs make at initialisation
        sub = SUBSYSTEMS[name]
        tables[name] = (sub.parameters, lambda p, sub=sub: sub.consistency(p, MATH))
    problems: list[str] = []
    for component, (table, consistency) in tables.items():
        problems += _table_problems(component, table, parameters.get(component, {}), consistency)
    own = dict(parameters.get("controller", {}))
    for bound in BOUND_TO_GAIT:
        if bound in own:
            problems.append(f"controller: parameter '{bound}' is bound to the gait's: set "
                            f"gait.{bound} instead")
            own.pop(bound)
    if controller in CONTROLLERS:  # its timing is the gait's, checked with the gait above
        problems += _table_problems("controller", CONTROLLERS[controller], own,
                                    controller_consistency)
    elif controller == MPC_SPEC.name:   # our MPC FMU, plugged in by path
        problems += _table_problems("controller", MPC_SPEC.parameters, own, mpc_consistency)
    if parameters.get("gait", {}).get("triggered", 0.0) == 1.0:
        problems.append("gait: parameter 'triggered' = 1.0: the simulate command runs the "
                        "periodic gait only (triggered = 0)")
    if problems:
        raise ParameterError(list(dict.fromkeys(problems)))
