"""``dropfoot export-ssp`` and ``dropfoot run-ssp``."""
from __future__ import annotations

import argparse
import sys

from dropfoot.sim.ssp_export import export_orthosis_ssp, run_ssp


# ------------------------------------------------------------------------------------ CLI
def _cmd_export(args: argparse.Namespace) -> int:
    from cosim.errors import WiringError
    from dropfoot.cli.errors import UserError, one_line
    from dropfoot.errors import SettingsError
    from dropfoot.model.parameters import ParameterError
    from dropfoot.system.scenario import parse_assignments as parse_settings

    if not str(args.out).lower().endswith(".ssp"):
        raise UserError(f"--out must name an .ssp file, got '{args.out}'")
    try:
        path = export_orthosis_ssp(args.out, args.controller, args.cycles, args.base_step,
                                   parse_settings(args.set), args.fmu_dir)
    except (SettingsError, ParameterError, WiringError, ValueError) as exc:
        raise UserError(one_line(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot write '{args.out}': {exc.strerror or exc}") from None
    print(f"wrote {path}")
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from cosim.errors import CosimError, WiringError
    from dropfoot.cli.errors import UserError, one_line
    from dropfoot.errors import SettingsError

    try:
        path = run_ssp(args.ssp, args.out, args.stop_time, args.base_step,
                       feedthrough=not args.no_feedthrough)
    except WiringError as exc:
        raise UserError(f"{args.ssp}: {one_line(exc)}") from None
    except (SettingsError, ValueError) as exc:
        raise UserError(one_line(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot write results into '{args.out}': "
                        f"{exc.strerror or exc}") from None
    except CosimError as exc:
        print(f"dropfoot run-ssp: error: {args.ssp}: simulation failed: {one_line(exc)}",
              file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


def add_parsers(subparsers) -> None:
    """Add ``export-ssp`` and ``run-ssp`` to the ``dropfoot`` subparsers."""
    from dropfoot.cli.options import add_orthosis_options

    p = subparsers.add_parser(
        "export-ssp", help="write the wired orthosis as a self-contained SSP archive",
        description="Write the gait environment, a controller FMU and the plant FMUs, wired "
                    "and parameterised as 'dropfoot simulate' runs them, into one .ssp archive "
                    "(SystemStructure.ssd + resources/*.fmu) that libcosim and OMSimulator "
                    "load as it is. Non-Python hosts need 'dropfoot fmu-env'.")
    p.add_argument("--out", required=True, metavar="FILE.ssp", help="the archive to write")
    p.add_argument("--cycles", type=int, default=2, metavar="N",
                   help="gait cycles of the default experiment (default: 2)")
    p.add_argument("--base-step", type=float, default=None, metavar="S",
                   help="fixed macro step in s (default: dropfoot simulate's, 0.001)")
    add_orthosis_options(p)
    p.set_defaults(func=_cmd_export)

    p = subparsers.add_parser(
        "run-ssp", help="run an SSP archive in this project's master; write timeseries.csv",
        description="Check the wiring of an .ssp archive (or .ssd) against its FMUs, listing "
                    "every problem, then co-simulate it and write DIR/timeseries.csv.")
    p.add_argument("ssp", metavar="FILE.ssp", help="an .ssp archive, its extracted folder, or an .ssd")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--stop-time", type=float, default=None, metavar="S",
                   help="end time in s (default: the archive's DefaultExperiment stopTime)")
    p.add_argument("--base-step", type=float, default=None, metavar="S",
                   help="macro step in s (default: the archive's fixed step)")
    p.add_argument("--no-feedthrough", action="store_true",
                   help="read outputs only after each step, as libcosim and OMSimulator do")
    p.set_defaults(func=_cmd_run)
