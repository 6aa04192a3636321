"""``dropfoot validate``: FMI rules and our interface contract, for any FMU."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

from dropfoot.system.validate import validate


class _Roles:
    """The roles of :data:`dropfoot.system.contracts.CONTRACTS`, looked up only when argparse needs them:
    importing ``cosim`` loads fmpy, which no other command should pay for at start-up."""

    def __iter__(self) -> Iterator[str]:
        from dropfoot.system.contracts import CONTRACTS

        return iter(CONTRACTS)

    def __contains__(self, role: object) -> bool:
        return role in set(self)


def add_parser(subparsers) -> None:
    """Register ``dropfoot validate`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "validate", help="check FMUs against the FMI rules and our interface contract",
        description="Check each FMU (ours or another tool's) with fmpy's validation, the FMI "
                    "rules the master relies on (FMI 2.0 co-simulation, a binary for this "
                    "platform, version, DefaultExperiment), a description on every variable "
                    "and a defined unit on every Real one, and the interface contract of its "
                    "role (see docs/validation.md). Every problem is printed on its own line. "
                    "Exit codes: 0 no problem, 1 problems found, 2 a file cannot be found.")
    p.add_argument("fmus", nargs="+", metavar="PATH.fmu", help="the FMU(s) to check")
    p.add_argument("--as", dest="role", choices=_Roles(), default=None, metavar="ROLE",
                   help="check the contract of this role, one of %(choices)s (default: the role "
                        "of our build annotation, the file name or the variables)")
    p.set_defaults(func=run)


def run(args) -> int:
    """``dropfoot validate``: print every problem, one per line; 0 when none, 1 otherwise."""
    from dropfoot.errors import UserError

    paths = [Path(p) for p in args.fmus]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise UserError(f"no such FMU file: {', '.join(missing)}")
    failed = 0
    for path in paths:
        report = validate(path, args.role)
        for problem in report.problems:
            print(problem)
        checked = (f"the FMI rules and the {report.role} contract" if report.role else
                   "the FMI rules only")
        role = f"role {report.role}, {report.role_origin}" if report.role else (
            f"role {report.role_origin}")
        verdict = "OK" if report.ok else f"{len(report.problems)} problem(s)"
        print(f"{path.name}: {verdict}: checked {checked} ({role})")
        failed += not report.ok
    return 1 if failed else 0
