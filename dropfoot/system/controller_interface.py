"""The controller interface contract, checked on any FMU before it is plugged in.

Every controller FMU, ours or exported from another tool, must offer (``docs/interface.md``):

* inputs ``theta`` [rad], ``theta_dot`` [rad/s], ``cycle_time`` [s], ``pressure`` [Pa];
* outputs ``pulse_width`` [us], ``valve_inflate`` [1], ``valve_exhaust`` [1], ``theta_ref`` [rad];
* parameters ``cycle_period`` [s] and ``t_swing`` [s] (bound to the gait environment's values).

All are Real. A unit that the FMU does not declare is accepted (many tools omit units); a
declared unit must be the contract's. Parameters our controllers also have (``kp``, ...,
``sample_period``) are optional, but an FMU that has one must declare it a Real parameter in
our unit, because ``--set controller.NAME=VALUE`` writes SI values. The contract itself lives
with the other roles' in :mod:`dropfoot.system.contracts`; ``dropfoot validate --as
controller`` checks it together with the FMI rules.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from cosim.errors import WiringError
from cosim.interface import Interface, read_interface
from dropfoot.control.laws import GAIT_MODE_PARAMETER
from dropfoot.system.contracts import CONTRACTS, CONTROLLER_CONTRACT, contract_problems

__all__ = ["CONTROLLER_CONTRACT", "controller_problems", "check_controller", "with_gait_mode"]


def with_gait_mode(interface: Interface, parameters: Mapping[str, float],
                   triggered: bool) -> dict[str, float]:
    """``parameters`` with :data:`~dropfoot.control.laws.GAIT_MODE_PARAMETER` set to
    ``triggered`` (1 or 0) where the controller declares that parameter and ``parameters``
    leave it out (the orthosis gives it the gait's mode, the runtime its cycle source's)."""
    values = dict(parameters)
    declared = interface.variables.get(GAIT_MODE_PARAMETER)
    if declared is not None and declared.causality == "parameter":
        values.setdefault(GAIT_MODE_PARAMETER, 1.0 if triggered else 0.0)
    return values


def controller_problems(interface: Interface) -> list[str]:
    """One message per missing or mismatched variable of the controller contract."""
    return contract_problems(interface.variables, CONTRACTS["controller"])


def check_controller(path: Path | str) -> Interface:
    """Read a controller FMU and verify the contract.

    Raises
    ------
    WiringError
        Naming the file and listing every missing or mismatched variable.
    """
    path = Path(path)
    try:
        interface = read_interface(path)
    except (OSError, ValueError) as exc:
        raise WiringError([f"controller FMU {path}: {exc}"]) from None
    problems = controller_problems(interface)
    if problems:
        raise WiringError([f"controller interface: {msg}" for msg in problems],
                          origin=f"controller FMU {path}")
    return interface
