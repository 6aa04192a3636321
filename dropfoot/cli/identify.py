"""``dropfoot identify`` (a patient's model from clinical test data) and ``dropfoot clinic``
(the seven tests run on a virtual patient). Formats and method: docs/identification.md."""
from __future__ import annotations

import argparse
from pathlib import Path

from dropfoot.cli.options import (
    SEED,
    Bounds,
    add_number,
    add_params_option,
    add_progress_option,
    output_folder,
    parameter_set,
    set_command,
)
from dropfoot.errors import UserError

__all__ = ["add_parsers"]

SPLIT = Bounds(0.0, 0.95, open_lower=True)
BOOTSTRAP = Bounds(20, 10000, integer=True)
"""Bootstrap refits per test: fewer than 20 leave no 2.5 % tail to read."""
"""The share fitted: something must be left to predict."""
PAPER_SHORTCUTS = ("irc_free", "pam_joint", "pam_volume", "valve_flow")
"""Section 4.2: theta in place of h for test 2, fatigue constants from the literature (no
test 3), rigid-body terms from ref. [44] (no test 1), f_FL and f_FV omitted (no test 4)."""


def _tests_option(text: str | None) -> list[str] | None:
    from dropfoot.identification.data import FORMATS

    if text is None:
        return None
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = [n for n in names if n not in FORMATS]
    if unknown or not names:
        raise UserError(f"--tests: unknown test(s) {', '.join(unknown) or '(none given)'} "
                        f"(known: {', '.join(FORMATS)})")
    return list(dict.fromkeys(names))


def _report_dir(args: argparse.Namespace, out: Path) -> Path:
    return Path(args.report) if args.report else out.with_name(f"{out.stem}_report")


def _cmd_identify(args: argparse.Namespace) -> int:
    """``dropfoot identify``: read, fit in order, check the set in closed loop, then write the
    report and the set."""
    import pandas as pd

    from dropfoot import api
    from dropfoot.errors import ParameterSetError, SettingsError
    from dropfoot.identification.data import DataError
    from dropfoot.identification.procedure import IdentificationError
    from dropfoot.io.progress import Progress

    out = Path(args.out)
    if out.suffix.lower() != ".ssv":
        raise UserError(f"--out '{out}': the parameter set is written as an .ssv file")
    base = parameter_set(args)
    tests = _tests_option(args.tests)
    if args.paper_shortcuts:
        tests = [t for t in PAPER_SHORTCUTS if tests is None or t in tests]
    report = output_folder(str(_report_dir(args, out)), "--report")
    progress = Progress(enabled=not args.no_progress)
    with progress:
        try:
            found = api.identify(args.data, params=base, tests=tests, split=args.split,
                                 ci=args.ci, samples=args.bootstrap_samples, seed=args.seed,
                                 name=args.name, progress=progress.stage)
        except (DataError, IdentificationError, ParameterSetError) as exc:
            raise UserError(" ".join(str(exc).split())) from None
        progress.stage("writing the report and the parameter set")
        found.settings["paper_shortcuts"] = args.paper_shortcuts
        try:
            found.write(out, report)
        except (OSError, SettingsError) as exc:
            raise UserError(f"cannot write '{out}' or '{report}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
    with pd.option_context("display.float_format", "{:.4g}".format, "display.width", 200):
        print(found.accuracy[["test", "name", "scored_on", "fitting_accuracy",
                              "prediction_accuracy", "split"]].to_string(index=False))
        print()
        print(found.parameters[["parameter", "value", "ci_low", "ci_high",
                                "status"]].to_string(index=False))
    print()
    for test, how in found.settings["ci_by_test"].items():
        print(f"95 % CI of {test}: {how}")
    if not found.identification.coupled_converged:
        print(f"note: tests 2-3 had not settled after {found.identification.coupled_passes} "
              f"passes")
    print(f"closed-loop check (hybrid, 2 cycles, compiled): J = {found.J_check:.4g}")
    print(f"parameter set: {out}; report: {report}")
    return 0


def _patient(text: str):
    """The truth of ``--patient``: a seed of the virtual population, or an .ssv file."""
    from dropfoot import api
    from dropfoot.errors import ParameterSetError
    from dropfoot.system.parameter_files import load_parameter_set

    text = text.strip()
    if text.isdigit():
        seed = int(text)
        SEED.parse("--patient", "patient", seed)
        return api.virtual_patient(seed)
    try:
        return load_parameter_set(text)
    except ParameterSetError as exc:
        raise UserError(f"--patient: {' '.join(str(exc).split())} (or give a seed, an "
                        f"integer)") from None


def _cmd_clinic(args: argparse.Namespace) -> int:
    """``dropfoot clinic``: run the tests on the patient, write CSVs and the truth."""
    from dropfoot import api
    from dropfoot.errors import SettingsError
    from dropfoot.identification.clinic import TRUTH_FILE
    from dropfoot.io.progress import Progress

    truth = _patient(args.patient)
    tests = _tests_option(args.tests)
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)
    with progress:
        progress.stage(f"running the tests on {truth.name}")
        visit = api.clinic(truth, seed=args.seed, tests=tests)
        try:
            visit.write(out)
        except (OSError, SettingsError) as exc:
            raise UserError(f"cannot write into '{out}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
    print(f"{len(visit.records)} tests of {truth.name} in {out} (ground truth: "
          f"{out / TRUTH_FILE})")
    return 0


def add_parsers(sub) -> None:
    """Register ``dropfoot identify`` and ``dropfoot clinic``."""
    p = sub.add_parser(
        "identify", help="identify a patient's model from clinical test data",
        description="Fit the tests of Definition 1 in the paper's order (each using the "
                    "earlier ones), report eq. (22) fitting and prediction accuracy on a split "
                    "of each data set (by trial, else by time), 95 % confidence intervals and "
                    "residual plots, and write the parameter set (--params loads it). Formats: "
                    "docs/identification.md.")
    p.add_argument("data", nargs="+", metavar="DIR_OR_FILES",
                   help="a folder of <test>.csv files, or files named after their tests")
    p.add_argument("--out", required=True, metavar="FILE.ssv", help="parameter set to write")
    p.add_argument("--report", metavar="DIR",
                   help="report folder (default: <out>_report beside --out)")
    p.add_argument("--tests", metavar="LIST",
                   help="comma-separated tests to fit (default: every file found)")
    add_number(p, "--split", SPLIT, default=0.5,
               help="share of the trials (or rows) fitted; the rest is predicted (default: 0.5)")
    p.add_argument("--paper-shortcuts", action="store_true",
                   help="Section 4.2: irc_free in place of irc, fatigue and rigid-body terms "
                        "from the literature, f_FL/f_FV omitted (fits irc_free, pam_joint, "
                        "pam_volume, valve_flow)")
    p.add_argument("--name", default="identified", help="name of the parameter set")
    p.add_argument("--ci", choices=["auto", "bootstrap", "jacobian"], default="auto",
                   help="95 %% confidence intervals: bootstrap (seeded refits to resampled "
                        "data: trials when there are >= 10, else blocks of residuals; irc and "
                        "fatigue jointly), jacobian (assumes independent residuals), or auto "
                        "(default): bootstrap where there are >= 3 trials or blocks, else "
                        "jacobian; the report states which (docs/identification.md)")
    add_number(p, "--bootstrap-samples", BOOTSTRAP, default=100, metavar="N",
               help="bootstrap refits per test (default: 100)")
    add_number(p, "--seed", SEED, default=0, help="seed of the bootstrap (default: 0)")
    add_params_option(p, help="the set that starts the fits and keeps every value not "
                              "identified: physiological (default), paper-fit or an .ssv file")
    add_progress_option(p)
    set_command(p, _cmd_identify)

    p = sub.add_parser(
        "clinic", help="run the identification tests on a virtual patient",
        description="Simulate the seven tests of Definition 1 on a virtual patient and write "
                    "them as the clinic would (realistic sensor noise, quantisation, sample "
                    "rates), one CSV per test, with the ground truth in truth.ssv.")
    p.add_argument("--patient", required=True, metavar="SEED|FILE.ssv",
                   help="a seed of the virtual population (dropfoot cohort's distributions) "
                        "or a parameter set file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_number(p, "--seed", SEED, default=0, help="seed of the sensor noise (default: 0)")
    p.add_argument("--tests", metavar="LIST", help="comma-separated tests (default: all)")
    add_progress_option(p)
    set_command(p, _cmd_clinic)
