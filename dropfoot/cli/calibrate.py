"""``dropfoot calibrate``: fit the unpublished plant parameters to the paper's published numbers."""
from __future__ import annotations

import argparse

from dropfoot.cli.options import (
    EVALUATION_CYCLES,
    Bounds,
    add_executor_options,
    add_number,
    add_params_option,
    add_search_options,
    make_executor,
    output_folder,
    parameter_set,
    set_command,
)

__all__ = ["add_calibrate_parser", "BUDGET"]

BUDGET = Bounds(0, 7 * 24 * 3600)
"""Seconds of the fit: 0 screens the readings only; a week is more than any calibration needs."""

_EPILOG = """\
The targets (--targets paper): the static swing angles of §4.1, Table 3's hybrid J and
accuracy, the 12 cells of Table 4 and the 13 of Table 5 (J, log ratio), Fig. 9's fatigue
plateaus after 60 cycles and their flattening, and Fig. 8's accuracy trends. The free
parameters and the range of each, with why, are the table FREE of
dropfoot/studies/calibration.py. The readings of the paper (pid_form, valve_origin,
exhaust_law, J_horizon) are screened at the start point first; the fit runs under the best
(--fit-best 2: the best two, the better fit kept).

Writes DIR/paper-fit.ssv (the set, every fitted value with its provenance),
DIR/calibration.json and DIR/calibration.md (every target: paper, ours before and after,
residual; the issue's goals; the screening). To install the result as the built-in
paper-fit set, see docs/calibration.md.

examples:
  dropfoot calibrate --targets paper --out out/calib --budget 600
  dropfoot calibrate --targets paper --out out/calib --budget 0     # screening only
"""


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from dropfoot.cli.errors import UserError, one_line
    from dropfoot.errors import ParameterError
    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress
    from dropfoot.studies.calibration import TARGET_SETS, Settings, calibrate, write_calibration
    from dropfoot.studies.executor import EvaluationError

    if args.targets not in TARGET_SETS:
        raise UserError(f"--targets: unknown target set '{args.targets}' (known: "
                        f"{', '.join(TARGET_SETS)})")
    base = parameter_set(args)
    settings = Settings(j_cycles=args.j_cycles, long_cycles=args.long_cycles)
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)

    def stage(text: str, total: int | None):
        return progress.stage(text, total=total, unit="eval" if total else "").advance_to

    with progress, make_executor(args) as executor:
        try:
            result = calibrate(args.targets, base=base, settings=settings, executor=executor,
                               workers=getattr(executor, "workers", None) or args.workers or 1,
                               seed=args.seed, maxiter=args.maxiter, popsize=args.popsize,
                               budget=args.budget, fit_best=args.fit_best, stage=stage)
        except (EvaluationError, ParameterError, ValueError) as exc:
            raise UserError(one_line(exc)) from None
        progress.stage("writing results")
        try:
            with staged_output(out) as staging:  # an interrupted run writes nothing
                write_calibration(result, staging)
        except OSError as exc:
            raise UserError(f"cannot write results into '{out}': "
                            f"{exc.strerror or exc}") from None
        progress.done()
    r = result.result
    print(f"reading {r.problem.reading.label()}: loss {r.start_loss:.4g} at the start, "
          f"{r.loss:.4g} fitted ({r.evaluations} evaluations, {r.generations} generations"
          f"{', stopped by the budget' if r.stopped_by_budget else ''}); wall time "
          f"{result.wall_time_s:.0f} s")
    print(f"results in {out}: paper-fit.ssv, calibration.json, calibration.md")
    return 0


def add_calibrate_parser(subparsers) -> None:
    """Register ``dropfoot calibrate`` on ``subparsers``."""
    p = subparsers.add_parser(
        "calibrate", help="fit the unpublished plant parameters to the paper's numbers",
        description="Fit the parameters the paper does not publish (fatigue, recruitment, "
                    "activation, muscle force, passive moment, valve flows, PAM geometry "
                    "within §4.1, ground contact) to every number it publishes, on the "
                    "compiled closed loop, with the paper's gains as inputs; write the "
                    "parameter set paper-fit and a report.",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--targets", default="paper", metavar="SET",
                   help="the target set (default: paper, the only one)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_number(p, "--budget", BUDGET, default=600, metavar="SECONDS",
               help="wall time of screening and fit; the best point so far is kept when it "
                    "runs out (default: 600)")
    add_search_options(p, popsize=4, maxiter=30)
    add_number(p, "--fit-best", Bounds(1, 2, integer=True), default=1, metavar="N",
               help="fit under the best N readings of the screening (default: 1)")
    add_number(p, "--j-cycles", EVALUATION_CYCLES, default=3, metavar="N",
               help="gait cycles of each J evaluation (1 under J_horizon first) (default: 3)")
    add_number(p, "--long-cycles", EVALUATION_CYCLES, default=60, metavar="N",
               help="gait cycles of the Fig. 8/9 runs (default: 60, the paper's)")
    add_params_option(p, help="the parameter set the fit starts from and whose other values "
                              "paper-fit keeps: physiological (default) or an .ssv file")
    add_executor_options(p, scheduler=False)
    set_command(p, _cmd_calibrate)
