"""``dropfoot fmu-env``: the environment a C/C++ FMI host needs for our FMUs."""
from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from dropfoot.cli.options import ArgumentParser, set_command
from dropfoot.fmi.host_env import FORMATS, fmu_environment, shell_lines


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``fmu-env`` command to the ``dropfoot`` subparsers."""
    p = subparsers.add_parser(
        "fmu-env", help="print the environment a C/C++ FMI host needs to run our FMUs",
        description="Print LD_PRELOAD (this interpreter's libpython), PYTHONHOME and PYTHONPATH "
                    "(this environment's site-packages), without which a host that is not "
                    "Python cannot load pythonfmu FMUs. Linux only. Use it for one command: "
                    "(eval \"$(dropfoot fmu-env)\"; exec OMSimulator model.ssp). "
                    "See docs/hosts.md.")
    p.add_argument("--format", choices=FORMATS, default="shell",
                   help="shell: 'export NAME=value' lines (default); json: one object")
    set_command(p, run)
    return p


def run(args: argparse.Namespace) -> int:
    """Print the environment in ``args.format``; raises ``UserError`` when there is none."""
    env = fmu_environment()
    if args.format == "json":
        print(json.dumps(env, indent=2))
    else:
        sys.stdout.write(shell_lines(env))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m dropfoot.fmi.host_env [--format ...]``, errors handled as ``dropfoot`` does."""
    from dropfoot.errors import UserError

    parser = ArgumentParser(prog="dropfoot")
    sub = parser.add_subparsers(dest="command")
    add_parser(sub)
    args = parser.parse_args(["fmu-env", *(sys.argv[1:] if argv is None else argv)])
    try:
        return run(args)
    except UserError as exc:
        print(f"dropfoot fmu-env: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
