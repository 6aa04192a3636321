"""The controller interface contract, checked on any FMU before it is plugged in.

Every controller FMU, ours or exported from another tool, must offer (``docs/interface.md``):

* inputs ``theta`` [rad], ``theta_dot`` [rad/s], ``cycle_time`` [s], ``pressure`` [Pa];
* outputs ``pulse_width`` [us], ``valve_inflate`` [1], ``valve_exhaust`` [1], ``theta_ref`` [rad];
* parameters ``cycle_period`` [s] and ``t_swing`` [s] (bound to the gait environment's values).

All are Real. A unit that the FMU does not declare is accepted (many tools omit units); a
declared unit must be the contract's.
"""
from __future__ import annotations

from pathlib import Path

from cosim.errors import WiringError
from cosim.interface import Interface, read_interface

__all__ = ["CONTROLLER_CONTRACT", "controller_problems", "check_controller"]

CONTROLLER_CONTRACT: dict[str, tuple[str, str]] = {
    "theta": ("input", "rad"),
    "theta_dot": ("input", "rad/s"),
    "cycle_time": ("input", "s"),
    "pressure": ("input", "Pa"),
    "pulse_width": ("output", "us"),
    "valve_inflate": ("output", "1"),
    "valve_exhaust": ("output", "1"),
    "theta_ref": ("output", "rad"),
    "cycle_period": ("parameter", "s"),
    "t_swing": ("parameter", "s"),
}


def controller_problems(interface: Interface) -> list[str]:
    """One message per missing or mismatched variable of the controller contract."""
    problems = []
    for name, (causality, unit) in CONTROLLER_CONTRACT.items():
        var = interface.variables.get(name)
        if var is None:
            problems.append(f"missing {causality} '{name}' [{unit}]")
            continue
        if var.causality != causality:
            problems.append(f"'{name}' has causality '{var.causality}', the contract needs "
                            f"'{causality}'")
        if var.type != "Real":
            problems.append(f"'{name}' is of type {var.type}, the contract needs Real")
        if var.unit is not None and var.unit != unit:
            problems.append(f"'{name}' has unit '{var.unit}', the contract needs '{unit}'")
    return problems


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
