"""``dropfoot validate``: FMI 2.0 rules (errors), our recommendations (warnings) and a role's
interface contract, for any FMU."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

from dropfoot.system.validate import Report, path_problem, validate


class _Roles:
    """The roles of :data:`dropfoot.system.contracts.CONTRACTS`, looked up only when argparse
    needs them: importing ``cosim`` loads fmpy, which no other command should pay for at
    start-up."""

    def __iter__(self) -> Iterator[str]:
        from dropfoot.system.contracts import CONTRACTS

        return iter(CONTRACTS)

    def __contains__(self, role: object) -> bool:
        return role in set(self)


def add_parser(subparsers) -> None:
    """Register ``dropfoot validate`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "validate", help="check FMUs against FMI 2.0, our recommendations and a role's contract",
        description="Check each FMU (ours or another tool's). Errors: what FMI 2.0 requires or "
                    "the master needs (fmpy's validation, FMI 2.0 co-simulation, a binary for "
                    "this platform, defined units). Warnings: what is recommended (version, "
                    "DefaultExperiment with stepSize, a description on every variable, a unit "
                    "on every Real one). The interface contract of the FMU's role: errors with "
                    "--as, warnings when the role is inferred (see docs/validation.md). One line "
                    "per problem, then one summary line per FMU. Exit codes: 0 no error "
                    "(warnings allowed), 1 an error (or, with --strict, a warning), 2 a path "
                    "that is missing or a folder.")
    p.add_argument("fmus", nargs="+", metavar="PATH.fmu", help="the FMU(s) to check")
    p.add_argument("--as", dest="role", choices=_Roles(), default=None, metavar="ROLE",
                   help="check the contract of this role, one of %(choices)s, and fail on its "
                        "problems (default: the role of our build annotation, the file name or "
                        "the variables, whose contract problems are warnings)")
    p.add_argument("--strict", action="store_true",
                   help="fail (exit 1) on warnings too")
    p.set_defaults(func=run)


def _summary(report: Report, strict: bool) -> str:
    """``NAME.fmu: OK|FAILED...: checked ... (role ...)``: the last line of one FMU."""
    errors, warnings = len(report.errors), len(report.warnings)
    if not report.passes(strict):
        verdict = f"FAILED, {errors} error(s), {warnings} warning(s)"
        verdict += " (--strict)" if not errors else ""
    else:
        verdict = f"OK with {warnings} warning(s)" if warnings else "OK"
    if report.role:
        checked = (f"the FMI rules and the {report.role} contract (role {report.role}, "
                   f"{report.role_origin})")
    else:
        checked = "the FMI rules only (role unknown)"
    return f"{report.path.name}: {verdict}: checked {checked}"


def run(args) -> int:
    """``dropfoot validate``: print every problem, errors first, one per line, then a summary.

    Returns 0 when no FMU has an error (with ``--strict``: no problem at all), 1 otherwise.

    Raises
    ------
    UserError
        If a path is missing or a folder (exit code 2).
    """
    from dropfoot.errors import UserError

    paths = [Path(p) for p in args.fmus]
    unusable = [problem for problem in map(path_problem, paths) if problem]
    if unusable:
        raise UserError("; ".join(unusable))
    failed = 0
    for path in paths:
        report = validate(path, args.role)
        for problem in report.errors + report.warnings:
            print(problem)
        print(_summary(report, args.strict))
        failed += not report.passes(args.strict)
    return 1 if failed else 0
