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
    """``dropfoot identify``: read, fit in order, then write the report and the set."""
    import pandas as pd

    from dropfoot.errors import ParameterSetError, SettingsError
    from dropfoot.identification.data import DataError, read_protocol
    from dropfoot.identification.procedure import (
        IdentificationError,
        identified_set,
        identify,
    )
    from dropfoot.identification.report import accuracy_table, parameter_table, write_report
    from dropfoot.io.outputs import staged_output, write_provenance
    from dropfoot.io.progress import Progress
    from dropfoot.system.parameter_files import write_parameter_set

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
            protocol = read_protocol(args.data, tests)
            ident = identify(protocol, base, args.split,
                             progress=lambda name: progress.stage(f"fitting {name}"))
            params = identified_set(ident, args.name)
        except (DataError, IdentificationError, ParameterSetError) as exc:
            raise UserError(" ".join(str(exc).split())) from None
        progress.stage("writing the report and the parameter set")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            with staged_output(report) as staging:
                write_report(ident, staging)
                write_provenance(staging / "identification.json", {
                    "data": [str(d) for d in args.data], "tests": list(ident.results),
                    "split": args.split, "paper_shortcuts": args.paper_shortcuts,
                    "base": base.provenance(), "out": str(out)})
            write_parameter_set(params, out)
        except (OSError, SettingsError) as exc:
            raise UserError(f"cannot write '{out}' or '{report}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
    with pd.option_context("display.float_format", "{:.4g}".format, "display.width", 200):
        table = accuracy_table(ident)
        print(table[["test", "name", "scored_on", "fitting_accuracy", "prediction_accuracy",
                     "split"]].to_string(index=False))
        print()
        pars = parameter_table(ident)
        print(pars[["parameter", "value", "ci_low", "ci_high", "status"]].to_string(index=False))
    print(f"parameter set: {out}; report: {report}")
    return 0


def _patient(text: str):
    """The truth of ``--patient``: a seed of the virtual population, or an .ssv file."""
    from dropfoot.errors import ParameterSetError
    from dropfoot.model.parameter_sets import physiological
    from dropfoot.studies.population import patient_overrides, sample_patient
    from dropfoot.system.parameter_files import load_parameter_set

    text = text.strip()
    if text.isdigit():
        seed = int(text)
        SEED.parse("--patient", "patient", seed)
        return physiological().with_values(
            patient_overrides(sample_patient(seed)),
            f"virtual patient of seed {seed} (dropfoot.studies.population)",
            name=f"patient-{seed}", description=f"virtual patient of seed {seed}: the "
            f"sampled values of dropfoot.studies.population, the rest physiological")
    try:
        return load_parameter_set(text)
    except ParameterSetError as exc:
        raise UserError(f"--patient: {' '.join(str(exc).split())} (or give a seed, an "
                        f"integer)") from None


def _cmd_clinic(args: argparse.Namespace) -> int:
    """``dropfoot clinic``: run the tests on the patient, write CSVs and the truth."""
    from dropfoot.errors import SettingsError
    from dropfoot.identification.clinic import (
        TRUTH_FILE,
        Sensors,
        run_clinic,
        sensors_record,
        write_clinic,
    )
    from dropfoot.io.outputs import staged_output, write_provenance
    from dropfoot.io.progress import Progress
    from dropfoot.system.parameter_files import write_parameter_set

    truth = _patient(args.patient)
    tests = _tests_option(args.tests)
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)
    with progress:
        progress.stage(f"running the tests on {truth.name}")
        records = run_clinic(truth, args.seed, Sensors(), tests)
        try:
            with staged_output(out) as staging:
                write_clinic(records, staging, {"patient": truth.name, "noise seed": args.seed,
                                                "generated by": "dropfoot clinic"})
                write_parameter_set(truth, staging / TRUTH_FILE)
                write_provenance(staging / "clinic.json", {
                    "patient": args.patient, "seed": args.seed, "tests": list(records),
                    "sensors": sensors_record(Sensors()), "truth": TRUTH_FILE})
        except (OSError, SettingsError) as exc:
            raise UserError(f"cannot write into '{out}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
    print(f"{len(records)} tests of {truth.name} in {out} (ground truth: {out / TRUTH_FILE})")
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
