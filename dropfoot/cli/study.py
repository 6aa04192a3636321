"""``dropfoot study``: FES, PAM and hybrid with their optimal parameters over many cycles."""
from __future__ import annotations

from dropfoot.cli.options import (
    EVALUATION_CYCLES,
    SIMULATED_CYCLES,
    add_engine_option,
    add_executor_options,
    add_fmu_dir_option,
    add_gains_option,
    add_number,
    add_params_option,
    add_search_options,
    make_executor,
    note_unused_controller_values,
    output_folder,
    parameter_set,
    set_command,
)
from dropfoot.studies.search_defaults import STUDY_MAXITER, STUDY_POPSIZE

# -------------------------------------------------------------------------------------- CLI
_EPILOG = """\
Controller gains, per controller: a --gains file (the optimum_<controller>.csv or .ssv that
'dropfoot optimize' writes) if one is given for it; else the optimiser (default; seeded, started
from Table 3); else, with --no-optimize, the paper's Table 3. The optimiser scores each
candidate over --optimize-cycles cycles (default: --cycles) on --engine (default: the compiled
closed loop). Then each controller is co-simulated with its FMUs for --cycles cycles. The
patient, device and gait are the --params set (default: physiological) throughout; its
controller values, if any, are not used (give the file to --gains for those).

Writes DIR/study.csv (one row per controller), DIR/cycles_<controller>.csv, DIR/study.json and
DIR/fig7_study.png, fig8_study.png, fig9_study.png. fatigue_plateau is the final fatigue when it
changed by at most 2 % of it over the last 10 cycles, else NaN (plateau_reached false); see
docs/results.md. With --with-mpc a fourth row, mpc: the model-predictive controller of eq. (19)
(table defaults, dropfoot params; it predicts the --params patient), run on the reference plant
with the same metrics (docs/mpc.md); without it the outputs are the three controllers' only.

examples:
  dropfoot study --cycles 60 --out out/study
  dropfoot study --cycles 60 --out out/study --no-optimize
  dropfoot study --cycles 60 --out out/study --gains out/opt/optimum_fes.csv
  dropfoot study --cycles 60 --out out/study --params my-patient.ssv --no-optimize
  dropfoot study --cycles 60 --out out/study --no-optimize --with-mpc
"""


def _cmd_study(args) -> int:
    import pandas as pd

    from cosim.errors import CosimError, WiringError
    from dropfoot.cli.errors import UserError, one_line
    from dropfoot.errors import GainsFileError, SettingsError, StudyError
    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress
    from dropfoot.model.parameters import ParameterError
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.study import (
        PARAMETER_COLUMNS,
        PLATEAU_TOLERANCE,
        PLATEAU_WINDOW,
        read_gains_files,
        run_study,
    )

    params = parameter_set(args)
    try:  # every file and value checked before anything long runs
        read_gains_files(args.gains)
    except (GainsFileError, SettingsError) as exc:
        raise UserError(one_line(exc)) from None
    note_unused_controller_values(params)
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)
    with progress, make_executor(args) as executor:
        try:
            with staged_output(out) as staging:  # an interrupted study writes nothing
                result = run_study(staging, args.cycles, gains_files=args.gains, params=params,
                                   optimize=not args.no_optimize,
                                   optimize_cycles=args.optimize_cycles, popsize=args.popsize,
                                   maxiter=args.maxiter, seed=args.seed, engine=args.engine,
                                   executor=executor,
                                   fmu_dir=args.fmu_dir, progress=progress,
                                   with_mpc=args.with_mpc)
        except (StudyError, GainsFileError, SettingsError, ParameterError, WiringError,
                CosimError, EvaluationError) as exc:
            raise UserError(one_line(exc)) from None
        except OSError as exc:
            raise UserError(f"cannot write results into '{out}': "
                            f"{exc.strerror or exc}") from None
        progress.done()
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
    add_number(p, "--cycles", SIMULATED_CYCLES, default=60, metavar="N",
               help="gait cycles of each co-simulation (default: 60)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_params_option(p)
    add_gains_option(p, "their controllers are not optimised again")
    p.add_argument("--no-optimize", action="store_true",
                   help="use the paper's Table 3 values for controllers without --gains")
    add_number(p, "--optimize-cycles", EVALUATION_CYCLES, default=None, metavar="N",
               help="gait cycles per evaluation of the optimiser (default: --cycles, the "
                    "horizon the controllers are scored on)")
    add_search_options(p, popsize=STUDY_POPSIZE, maxiter=STUDY_MAXITER)
    p.add_argument("--with-mpc", action="store_true",
                   help="add the model-predictive controller (eq. 19) as a row 'mpc', run on "
                        "the reference plant (docs/mpc.md)")
    add_engine_option(p)
    add_fmu_dir_option(p)
    add_executor_options(p)
    set_command(p, _cmd_study)
