"""``dropfoot cohort``: every controller across a cohort of virtual patients."""
from __future__ import annotations

from typing import Sequence

from dropfoot.cli.options import (
    EVALUATION_CYCLES,
    SEED,
    Bounds,
    add_engine_option,
    add_executor_options,
    add_gains_option,
    add_number,
    add_params_option,
    make_executor,
    note_unused_controller_values,
    output_folder,
    parameter_set,
    set_command,
)

PATIENTS = Bounds(1, 100_000, integer=True)
"""Virtual patients: 100000 x 3 controllers x 5 cycles is already some 10 CPU-hours."""


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------
def _controllers_option(text: str, allowed: Sequence[str]) -> list[str]:
    """``"fes,pam"`` -> ``["fes", "pam"]``; raises ValueError naming an unknown one."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise ValueError(f"--controllers: unknown controller(s) "
                         f"{', '.join(unknown) or '(none given)'} (known: {', '.join(allowed)})")
    return list(dict.fromkeys(names))


def _cmd_cohort(args) -> int:
    import time

    import pandas as pd

    from dropfoot.errors import GainsFileError, SettingsError, UserError
    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress
    from dropfoot.studies.cohort import (
        COHORT_CONTROLLERS,
        controller_parameters,
        run_cohort,
        summarize,
        write_cohort,
    )
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.mpc_runs import MPC_CONTROLLER, MPC_ENGINE

    params = parameter_set(args)
    try:
        controllers = _controllers_option(args.controllers, COHORT_CONTROLLERS)
        gains = controller_parameters(controllers, args.gains)
    except (GainsFileError, ValueError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    note_unused_controller_values(params)
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)
    with progress, make_executor(args) as executor:
        total = args.n * len(controllers)
        evaluating = progress.stage(f"evaluating {args.n} patients x {len(controllers)} "
                                    f"controllers", total=total, unit="eval")
        started = time.perf_counter()
        try:
            patients, results = run_cohort(args.n, args.seed, args.cycles, controllers,
                                           executor=executor, gains=gains,
                                           progress=evaluating, engine=args.engine,
                                           params=params)
        except EvaluationError as exc:
            raise UserError(" ".join(str(exc).split())) from None
        wall = time.perf_counter() - started
        progress.stage("writing results")
        try:
            with staged_output(out) as staging:
                write_cohort(patients, results, staging, cycles=args.cycles, provenance={
                    "n": args.n, "seed": args.seed, "cycles": args.cycles,
                    "controllers": controllers, "engine": args.engine,
                    **({"mpc_engine": MPC_ENGINE} if MPC_CONTROLLER in controllers else {}),
                    "gains_files": [str(g) for g in args.gains], "gains": gains,
                    "parameter_set": params.without_controller().provenance()})
        except (OSError, SettingsError) as exc:
            raise UserError(f"cannot write results into '{out}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
    summary = summarize(results)
    with pd.option_context("display.float_format", "{:.4g}".format, "display.width", 200):
        cols = ["controller", "n"] + [f"{m}_{s}" for m in ("accuracy", "J", "fatigue")
                                      for s in ("mean", "sd", "p5", "p50", "p95")]
        print(summary[cols].to_string(index=False))
    print(f"{args.n} patients x {len(controllers)} controllers, {args.cycles} gait cycles each, "
          f"seed {args.seed}, {args.engine} engine; {wall:.1f} s wall. Results in {out}")
    return 0


_COHORT_EPILOG = """distributions (cohort_distributions.csv lists them with their sources):
  f_min, tau_fat, tau_rec      fatigue constants of eq. (1)
  u_threshold, u_saturation    recruitment curve
  passive_stiffness_scale      both exponential terms of the passive moment
  foot_scale                   foot mass and inertia together
Each value is clipped to its parameter's allowed range (dropfoot params). Every parameter
the cohort does not sample is the --params set's (default: physiological).

outputs (in --out DIR):
  cohort.csv              one row per patient x controller: sampled values, J and its
                          terms, accuracy (eq. 23), fatigue, controller parameters used
  cohort_summary.csv      one row per controller: mean, sd, 5/50/95 % of accuracy, J,
                          fatigue and its fixed point (the plateau estimate)
  cohort_patients.csv     the sampled patients and every parameter they set
  cohort_distributions.csv, cohort_boxplots.png
  cohort.json             the settings: seed, engine, gains, the parameter set (name,
                          file and SHA-256), commit and version

The same --seed gives the same cohort and tables whatever --workers or --scheduler."""


def add_cohort_parser(subparsers) -> None:
    """Register ``dropfoot cohort`` on an ``argparse`` subparsers object."""
    import argparse

    p = subparsers.add_parser(
        "cohort", help="score the controllers on a cohort of virtual patients",
        description="Sample virtual patients (fatigue constants, recruitment curve, passive "
                    "stiffness, foot mass and inertia) from documented distributions, score "
                    "each with each controller on the compiled closed loop (--engine) over gait "
                    "cycles, and report per controller the distribution of accuracy (eq. 23), "
                    "J (eq. 20) and fatigue.",
        epilog=_COHORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_number(p, "--n", PATIENTS, default=100, metavar="N",
               help="number of patients (default: 100)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_number(p, "--seed", SEED, default=1, help="base seed of the cohort (default: 1)")
    add_number(p, "--cycles", EVALUATION_CYCLES, default=5, metavar="N",
               help="gait cycles per evaluation (default: 5)")
    p.add_argument("--controllers", default="fes,pam,hybrid", metavar="LIST",
                   help="comma-separated, from fes, pam, hybrid, none, mpc (default: "
                        "fes,pam,hybrid; mpc: the model-predictive controller of eq. 19 on the "
                        "reference plant, docs/mpc.md)")
    add_params_option(p)
    add_gains_option(p, "default: the paper's Table 3")
    add_engine_option(p)
    add_executor_options(p)
    set_command(p, _cmd_cohort)
