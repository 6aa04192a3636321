"""``dropfoot study``: FES, PAM and hybrid with their optimal parameters over many cycles."""
from __future__ import annotations

import sys

import pandas as pd

from dropfoot.errors import StudyError
from dropfoot.studies.study import (
    PARAMETER_COLUMNS,
    PLATEAU_TOLERANCE,
    PLATEAU_WINDOW,
    read_parameter_files,
    run_study,
)

# -------------------------------------------------------------------------------------- CLI
_EPILOG = """\
Parameters, per controller: a row of a --params file (the optimum_<controller>.csv that
'dropfoot optimize' writes) if one is given for it; else the optimiser (default; small settings,
seeded, started from Table 3, on the monolithic reference); else, with --no-optimize, the
paper's Table 3. Then each controller is co-simulated with its FMUs for --cycles cycles.

Writes DIR/study.csv (one row per controller), DIR/cycles_<controller>.csv, DIR/study.json and
DIR/fig7_study.png, fig8_study.png, fig9_study.png. fatigue_plateau is the final fatigue when it
changed by at most 2 % of it over the last 10 cycles, else NaN (plateau_reached false); see
docs/results.md.

examples:
  dropfoot study --cycles 60 --out out/study
  dropfoot study --cycles 60 --out out/study --no-optimize
  dropfoot study --cycles 60 --out out/study --params out/opt/optimum_fes.csv
"""


def _cmd_study(args) -> int:
    from cosim.errors import CosimError, WiringError
    from dropfoot.cli.errors import UserError, one_line
    from dropfoot.errors import SettingsError
    from dropfoot.model.parameters import ParameterError
    from dropfoot.studies.executor import EvaluationError, make_executor

    for option, value in (("--cycles", args.cycles), ("--optimize-cycles", args.optimize_cycles),
                          ("--popsize", args.popsize), ("--maxiter", args.maxiter)):
        if value < 1:
            raise UserError(f"{option} must be at least 1, got {value}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if not args.out.strip():
        raise UserError("--out must name a folder")
    try:  # every file and value checked before anything long runs
        read_parameter_files(args.params)
        from dropfoot.io.outputs import prepare_output_dir

        prepare_output_dir(args.out)
    except (StudyError, SettingsError) as exc:
        raise UserError(one_line(exc)) from None
    try:
        executor = make_executor(args.scheduler, args.workers)
    except (ValueError, OSError, ImportError) as exc:
        raise UserError(one_line(exc)) from None
    progress = not args.no_progress and sys.stderr.isatty()
    with executor:
        try:
            result = run_study(args.out, args.cycles, params_files=args.params,
                               optimize=not args.no_optimize,
                               optimize_cycles=args.optimize_cycles, popsize=args.popsize,
                               maxiter=args.maxiter, seed=args.seed, executor=executor,
                               fmu_dir=args.fmu_dir, progress=progress)
        except (StudyError, SettingsError, ParameterError, WiringError, CosimError,
                EvaluationError) as exc:
            raise UserError(one_line(exc)) from None
    shown = result.table[["controller", *PARAMETER_COLUMNS, "J", "accuracy_mean",
                          "accuracy_first", "accuracy_last", "fatigue_final",
                          "fatigue_plateau", "plateau_reached"]]
    with pd.option_context("display.float_format", "{:.4g}".format, "display.width", 200):
        print(shown.to_string(index=False))
    for name, setting in result.settings.items():
        print(f"{name}: parameters from {setting.source}")
    print(f"J: mean per cycle of eq. (20) over {args.cycles} co-simulated cycles; plateau: "
          f"fatigue change over the last {PLATEAU_WINDOW} cycles at most "
          f"{PLATEAU_TOLERANCE:.0%} of the final value")
    print(f"wall time {result.wall_time_s:.1f} s; results in {args.out}")
    return 0


def add_study_parser(subparsers) -> None:
    """Register ``dropfoot study`` on ``subparsers`` (from ``parser.add_subparsers()``)."""
    import argparse

    p = subparsers.add_parser(
        "study", help="FES, PAM and hybrid over many cycles: Figs. 7-9 and study.csv",
        description="The paper's long-run study (Section 4.3): obtain the parameters of the "
                    "fes, pam and hybrid controllers, co-simulate each with the FMUs over "
                    "--cycles gait cycles, and write Figs. 7-9 and study.csv.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=60, metavar="N",
                   help="gait cycles of each co-simulation (default: 60)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--params", action="extend", nargs="+", default=[], metavar="FILE.csv",
                   help="optimum_<controller>.csv files written by 'dropfoot optimize' "
                        "(repeatable); their controllers are not optimised again")
    p.add_argument("--no-optimize", action="store_true",
                   help="use the paper's Table 3 values for controllers without --params")
    p.add_argument("--optimize-cycles", type=int, default=3, metavar="N",
                   help="gait cycles per evaluation of the optimiser (default: 3)")
    p.add_argument("--popsize", type=int, default=4,
                   help="population per parameter of the optimiser's global search "
                        "(default: 4)")
    p.add_argument("--maxiter", type=int, default=4,
                   help="generations of the optimiser's global search (default: 4)")
    p.add_argument("--seed", type=int, default=1, help="seed of the optimiser (default: 1)")
    p.add_argument("--fmu-dir", default="build/fmus", metavar="DIR",
                   help="folder of the FMUs, built there if missing or stale "
                        "(default: build/fmus)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the evaluations and co-simulations on a Dask cluster, e.g. "
                        "tcp://host:8786; its workers must see --fmu-dir (default: local "
                        "worker processes)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per core; 1 runs in-process)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bars (they are shown on stderr only when it is a "
                        "terminal)")
    p.set_defaults(func=_cmd_study)
