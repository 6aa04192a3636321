"""``dropfoot export-ssp`` and ``dropfoot run-ssp``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dropfoot.cli.options import (
    BASE_STEP,
    SIMULATED_CYCLES,
    Bounds,
    add_number,
    add_orthosis_options,
    check_macro_steps,
    orthosis_scenario,
    output_folder,
    set_command,
)

RUN_STEP = Bounds(1e-6, 10.0)
"""Macro step of any archive [s]: 1 us to 10 s covers mechanical and physiological models; a
finer step is rounding noise, a coarser one no co-simulation of this kind."""

STOP_TIME = Bounds(0.0, 86_400.0, open_lower=True)
"""End time [s]: up to one simulated day."""

MAX_RECORDED_STEPS = 5_000_000
"""run-ssp records every macro step: 5 million rows of some 20 columns are about 1 GB."""


def _cmd_export(args: argparse.Namespace) -> int:
    from cosim.errors import WiringError
    from dropfoot.cli.errors import UserError, one_line
    from dropfoot.errors import SettingsError
    from dropfoot.model.parameters import ParameterError
    from dropfoot.sim.ssp_export import export_orthosis_ssp

    if not str(args.out).lower().endswith(".ssp"):
        raise UserError(f"--out must name an .ssp file, got '{args.out}'")
    scenario = orthosis_scenario(args, args.cycles)
    try:
        path = export_orthosis_ssp(args.out, scenario, args.base_step, args.fmu_dir)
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
    from dropfoot.io.outputs import staged_output
    from dropfoot.sim.ssp_export import run_ssp

    if not Path(args.ssp).exists():
        raise UserError(f"no such file: {args.ssp}")
    if args.stop_time is not None and args.base_step is not None:
        check_macro_steps(args.stop_time, args.base_step,
                          f"--stop-time {args.stop_time:g} at --base-step {args.base_step:g}",
                          limit=MAX_RECORDED_STEPS)
    out = output_folder(args.out)
    try:
        with staged_output(out) as staging:  # a failed or interrupted run writes nothing
            written = run_ssp(args.ssp, staging, args.stop_time, args.base_step,
                              feedthrough=not args.no_feedthrough)
    except WiringError as exc:
        raise UserError(f"{args.ssp}: {one_line(exc)}") from None
    except (SettingsError, ValueError) as exc:
        raise UserError(one_line(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot write results into '{out}': "
                        f"{exc.strerror or exc}") from None
    except CosimError as exc:
        print(f"dropfoot run-ssp: error: {args.ssp}: simulation failed: {one_line(exc)}",
              file=sys.stderr)
        return 1
    print(f"wrote {out / written.name}")
    return 0


def add_parsers(subparsers) -> None:
    """Add ``export-ssp`` and ``run-ssp`` to the ``dropfoot`` subparsers."""
    p = subparsers.add_parser(
        "export-ssp", help="write the wired orthosis as a self-contained SSP archive",
        description="Write the gait environment, a controller FMU and the plant FMUs, wired "
                    "and parameterised as 'dropfoot simulate' runs them, into one .ssp archive "
                    "(SystemStructure.ssd + resources/*.fmu) that libcosim and OMSimulator "
                    "load as it is. The --params set's values that differ from the FMUs' "
                    "defaults, and --set, are the parameter "
                    "bindings; the set's name, file and SHA-256 are annotated in the .ssd. "
                    "Non-Python hosts need 'dropfoot fmu-env'.")
    p.add_argument("--out", required=True, metavar="FILE.ssp", help="the archive to write")
    add_number(p, "--cycles", SIMULATED_CYCLES, default=2, metavar="N",
               help="gait cycles of the default experiment (default: 2)")
    add_number(p, "--base-step", BASE_STEP, metavar="S",
               help="fixed macro step in s (default: dropfoot simulate's, 0.001)")
    add_orthosis_options(p)
    set_command(p, _cmd_export)

    p = subparsers.add_parser(
        "run-ssp", help="run an SSP archive in this project's master; write timeseries.csv",
        description="Check the wiring of an .ssp archive (or .ssd) against its FMUs, listing "
                    "every problem, then co-simulate it and write DIR/timeseries.csv.")
    p.add_argument("ssp", metavar="FILE.ssp",
                   help="an .ssp archive, its extracted folder, or an .ssd")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_number(p, "--stop-time", STOP_TIME, metavar="S",
               help="end time in s (default: the archive's DefaultExperiment stopTime)")
    add_number(p, "--base-step", RUN_STEP, metavar="S",
               help="macro step in s (default: the archive's fixed step)")
    p.add_argument("--no-feedthrough", action="store_true",
                   help="read outputs only after each step, as libcosim and OMSimulator do")
    set_command(p, _cmd_run)
