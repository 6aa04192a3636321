"""Command-line interface: ``dropfoot <command> ...``.

User mistakes (bad options, unknown parameters, out-of-range values, unwritable folders) end with
one clear message on stderr and a non-zero exit code, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from dropfoot._version import __version__

__all__ = ["main", "UserError"]


class UserError(Exception):
    """A mistake in what the user asked for; printed without a traceback."""


def _parse_assignments(items: Sequence[str], option: str) -> dict[str, float]:
    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UserError(f"{option} expects NAME=VALUE, got '{item}'")
        try:
            values[name.strip()] = float(text)
        except ValueError:
            raise UserError(f"{option} {name}: '{text}' is not a number") from None
    return values


def _cmd_build(args: argparse.Namespace) -> int:
    from dropfoot.fmi.build import build_all

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder '{out}': {exc.strerror}") from None
    for path in build_all(out):
        print(f"built {path}")
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from dropfoot.docgen import parameters_markdown
    from dropfoot.parameters import ALL_TABLES, markdown_table

    if args.subsystem:
        print(markdown_table(args.subsystem, ALL_TABLES[args.subsystem]))
    else:
        print(parameters_markdown())
    return 0


def _cmd_docs(args: argparse.Namespace) -> int:
    from dropfoot.docgen import write_docs

    try:
        for path in write_docs(Path(args.out)):
            print(f"wrote {path}")
    except OSError as exc:
        raise UserError(f"cannot write into '{args.out}': {exc.strerror}") from None
    return 0


def _cmd_size_pam(args: argparse.Namespace) -> int:
    from dropfoot.parameters import ParameterError
    from dropfoot.statics import check_pam_size, minimal_pam_radius

    pam = _parse_assignments(args.pam, "--pam")
    ankle = _parse_assignments(args.ankle, "--ankle")
    try:
        check = check_pam_size(None if args.r0_mm is None else args.r0_mm * 1e-3, pam, ankle)
    except (ParameterError, ValueError) as exc:  # out-of-range values, or no equilibrium
        raise UserError(str(exc)) from None
    print(check.describe())
    try:
        print(f"smallest radius that satisfies it: {minimal_pam_radius(pam, ankle) * 1e3:.2f} mm")
    except ValueError as exc:
        print(f"no radius satisfies it: {exc}")
    return 0 if check.satisfied else 1


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="dropfoot",
        description="Hybrid FES + pneumatic-muscle ankle-foot orthosis: FMUs, simulation, sizing.")
    parser.add_argument("--version", action="version", version=f"dropfoot {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("build", help="build every FMU into a folder",
                       description="Build muscle.fmu, pam_valve.fmu and ankle.fmu (FMI 2.0 "
                                   "co-simulation, pythonfmu) from this checkout.")
    p.add_argument("--out", default="build/fmus", metavar="DIR",
                   help="output folder (default: build/fmus)")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("params", help="print the parameter tables with units and sources",
                       description="Print every model parameter with default, unit, allowed "
                                   "range and source as Markdown.")
    from dropfoot.parameters import ALL_TABLES

    p.add_argument("subsystem", nargs="?", choices=list(ALL_TABLES),
                   help="only this table")
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("docs", help="regenerate docs/interface.md and docs/parameters.md",
                       description="Write the FMU interface contract and the parameter tables "
                                   "(generated from the code) as Markdown.")
    p.add_argument("--out", default="docs", metavar="DIR", help="output folder (default: docs)")
    p.set_defaults(func=_cmd_docs)

    p = sub.add_parser("size-pam", help="check the PAM radius against Section 4.1",
                       description="Check by static torque balance (eqs. 2, 3, 10 with passive "
                                   "and gravity moments) that every angle in -15..5 deg is "
                                   "reachable with 0..600 kPa; exit code 1 if not.")
    p.add_argument("--r0-mm", type=float, default=None, metavar="MM",
                   help="PAM radius to check in mm (default: the parameter table's r0)")
    p.add_argument("--pam", action="append", default=[], metavar="NAME=VALUE",
                   help="override a pam_valve parameter (SI units), repeatable")
    p.add_argument("--ankle", action="append", default=[], metavar="NAME=VALUE",
                   help="override an ankle parameter (SI units), repeatable")
    p.set_defaults(func=_cmd_size_pam)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dropfoot`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"dropfoot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dropfoot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
