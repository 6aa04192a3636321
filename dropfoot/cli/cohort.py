"""``dropfoot cohort``: every controller across a cohort of virtual patients."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import pandas as pd

from dropfoot.studies.cohort import (
    COHORT_CONTROLLERS,
    controller_parameters,
    run_cohort,
    summarize,
    write_cohort,
)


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

    from dropfoot.errors import UserError
    from dropfoot.studies.executor import EvaluationError, make_executor, tqdm_progress

    if args.n < 1:
        raise UserError(f"--n must be at least 1, got {args.n}")
    if args.cycles < 1:
        raise UserError(f"--cycles must be at least 1, got {args.cycles}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if not args.out.strip():
        raise UserError("--out must name a folder")
    try:
        controllers = _controllers_option(args.controllers, COHORT_CONTROLLERS)
        params = controller_parameters(controllers, args.params)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    out = Path(args.out)
    try:
        if out.exists() and not out.is_dir():
            raise UserError(f"output path '{out}' exists and is not a folder")
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder '{out}': {exc.strerror}") from None
    try:
        executor = make_executor(args.scheduler, args.workers)
    except (ValueError, OSError, ImportError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    total = args.n * len(controllers)
    bar, close_bar = tqdm_progress(total, "cohort",
                                   enabled=False if args.no_progress else None)
    started = time.perf_counter()
    with executor:
        try:
            patients, results = run_cohort(args.n, args.seed, args.cycles, controllers,
                                           executor=executor, params=params, progress=bar)
        except EvaluationError as exc:
            raise UserError(" ".join(str(exc).split())) from None
        finally:
            close_bar()
    wall = time.perf_counter() - started
    try:
        write_cohort(patients, results, out, cycles=args.cycles)
    except OSError as exc:
        raise UserError(f"cannot write results into '{out}': {exc.strerror or exc}") from None
    summary = summarize(results)
    with pd.option_context("display.float_format", "{:.4g}".format, "display.width", 200):
        cols = ["controller", "n"] + [f"{m}_{s}" for m in ("accuracy", "J", "fatigue")
                                      for s in ("mean", "sd", "p5", "p50", "p95")]
        print(summary[cols].to_string(index=False))
    print(f"{args.n} patients x {len(controllers)} controllers, {args.cycles} gait cycles each, "
          f"seed {args.seed}, monolithic reference; {wall:.1f} s wall. Results in {out}")
    return 0


_COHORT_EPILOG = """distributions (cohort_distributions.csv lists them with their sources):
  f_min, tau_fat, tau_rec      fatigue constants of eq. (1)
  u_threshold, u_saturation    recruitment curve
  passive_stiffness_scale      both exponential terms of the passive moment
  foot_scale                   foot mass and inertia together
Each value is clipped to its parameter's allowed range (dropfoot params).

outputs (in --out DIR):
  cohort.csv              one row per patient x controller: sampled values, J and its
                          terms, accuracy (eq. 23), fatigue, controller parameters used
  cohort_summary.csv      one row per controller: mean, sd, 5/50/95 % of accuracy, J,
                          fatigue and its fixed point (the plateau estimate)
  cohort_patients.csv     the sampled patients and every parameter they set
  cohort_distributions.csv, cohort_boxplots.png

The same --seed gives the same cohort and tables whatever --workers or --scheduler."""


def add_cohort_parser(subparsers) -> None:
    """Register ``dropfoot cohort`` on an ``argparse`` subparsers object."""
    import argparse

    p = subparsers.add_parser(
        "cohort", help="score the controllers on a cohort of virtual patients",
        description="Sample virtual patients (fatigue constants, recruitment curve, passive "
                    "stiffness, foot mass and inertia) from documented distributions, score "
                    "each with each controller on the monolithic reference over periodic gait "
                    "cycles, and report per controller the distribution of accuracy (eq. 23), "
                    "J (eq. 20) and fatigue.",
        epilog=_COHORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=100, metavar="N",
                   help="number of patients (default: 100)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--seed", type=int, default=1, help="base seed of the cohort (default: 1)")
    p.add_argument("--cycles", type=int, default=5, metavar="N",
                   help="gait cycles per evaluation (default: 5)")
    p.add_argument("--controllers", default="fes,pam,hybrid", metavar="LIST",
                   help="comma-separated, from fes, pam, hybrid, none (default: fes,pam,hybrid)")
    p.add_argument("--params", action="append", default=[], metavar="CSV",
                   help="controller parameters from a CSV with a 'controller' column, e.g. "
                        "optimum_hybrid.csv of dropfoot optimize (repeatable; default: the "
                        "paper's Table 3)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the evaluations on a Dask cluster, e.g. tcp://host:8786 "
                        "(default: local worker processes)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per core; 1 runs in-process)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_cohort)
