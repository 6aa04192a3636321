"""Command-line interface: ``dropfoot <command> ...``.

User mistakes (bad options, unknown parameters, out-of-range values, unwritable folders) end with
one clear message on stderr and a non-zero exit code, never a traceback.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Sequence

from dropfoot._version import __version__
from dropfoot.cli.errors import UserError, one_line
from dropfoot.cli.options import add_orthosis_options

__all__ = ["main", "UserError"]


def _parse_assignments(items: Sequence[str], option: str) -> dict[str, float]:
    values = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise UserError(f"{option} expects NAME=VALUE, got '{item}'")
        try:
            values[name.strip()] = float(text)
        except ValueError:
            raise UserError(f"{option} {name}: '{text}' is not a number") from None
    return values


def _cmd_build(args: argparse.Namespace) -> int:
    from dropfoot.fmi.build import build_all

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder '{out}': {exc.strerror}") from None
    for path in build_all(out):
        print(f"built {path}")
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from dropfoot.io.docgen import parameters_markdown
    from dropfoot.model.parameters import ALL_TABLES, markdown_table

    if args.subsystem:
        print(markdown_table(args.subsystem, ALL_TABLES[args.subsystem]))
    else:
        print(parameters_markdown())
    return 0


def _cmd_docs(args: argparse.Namespace) -> int:
    from dropfoot.io.docgen import write_docs

    try:
        for path in write_docs(Path(args.out)):
            print(f"wrote {path}")
    except OSError as exc:
        raise UserError(f"cannot write into '{args.out}': {exc.strerror}") from None
    return 0


def _cmd_size_pam(args: argparse.Namespace) -> int:
    from dropfoot.model.parameters import ParameterError
    from dropfoot.model.statics import check_pam_size, minimal_pam_radius

    pam = _parse_assignments(args.pam, "--pam")
    ankle = _parse_assignments(args.ankle, "--ankle")
    try:
        check = check_pam_size(None if args.r0_mm is None else args.r0_mm * 1e-3, pam, ankle)
    except (ParameterError, ValueError, ArithmeticError) as exc:  # bad values, no equilibrium
        raise UserError(str(exc)) from None
    print(check.describe())
    try:
        print(f"smallest radius that satisfies it: {minimal_pam_radius(pam, ankle) * 1e3:.2f} mm")
    except (ValueError, ArithmeticError) as exc:
        print(f"no radius satisfies it: {exc}")
    return 0 if check.satisfied else 1


def _progress_bar(enabled: bool, total: float
                  ) -> tuple[Callable[[float], None] | None, Callable[[], None]]:
    """A tqdm bar over simulated time [s] on stderr: ``(update(t), close())``; when disabled,
    ``(None, no-op)``."""
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    total = round(total, 6)
    bar = tqdm(total=total, unit="s", file=sys.stderr, desc="simulating",
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s simulated "
                          "[{elapsed}<{remaining}]")
    done = [0.0]

    def update(t: float) -> None:
        t = min(t, total)  # k * base_step may exceed the rounded total by round-off
        bar.update(t - done[0])
        done[0] = t

    return update, bar.close


def _print_summary(summary: dict, out: Path) -> None:
    print(f"controller {summary['controller']}: {summary['cycles']} gait cycles, "
          f"{summary['simulated_time_s']:.2f} s simulated")
    print(f"J = {summary['J']:.4g} (mean per cycle; tracking {summary['J_tracking']:.4g} "
          f"+ fatigue {summary['J_fatigue']:.4g} + pressure {summary['J_pressure']:.4g})")
    print(f"tracking accuracy (eq. 23): mean {summary['accuracy_mean']:.1f} %, first cycle "
          f"{summary['accuracy_first']:.1f} %, last cycle {summary['accuracy_last']:.1f} %")
    print(f"final fatigue (1 - fitness): {summary['fatigue_final']:.4f}")
    print(f"constraint violations (eq. 18): {summary['constraint_violations']} samples")
    print(f"wall time {summary['wall_time_s']:.2f} s, real-time factor "
          f"{summary['real_time_factor']:.2f}x")
    for note in summary.get("notes", []):
        print(f"note: {note}")
    print(f"results in {out}")


def _cmd_simulate(args: argparse.Namespace) -> int:
    """``dropfoot simulate``: parse, check everything before the run, call the API, report."""
    from cosim.errors import CosimError, WiringError
    from dropfoot import api
    from dropfoot.errors import ParameterError, SettingsError
    from dropfoot.fmi.library import ensure_fmus
    from dropfoot.io.outputs import prepare_output_dir
    from dropfoot.system.scenario import Scenario, parse_assignments

    if args.cycles < 1:
        raise UserError(f"--cycles must be at least 1, got {args.cycles}")
    if not args.base_step > 0:
        raise UserError(f"--base-step must be a positive number of seconds, got {args.base_step}")
    if not args.out.strip():
        raise UserError("--out must name a folder")
    try:
        scenario = Scenario(args.controller, parse_assignments(args.set), args.cycles)
        out = prepare_output_dir(args.out)
        fmu_dir = ensure_fmus(args.fmu_dir, announce=lambda text: print(text, file=sys.stderr))
    except (SettingsError, ParameterError) as exc:
        raise UserError(one_line(exc)) from None
    update, close = _progress_bar(not args.no_progress and sys.stderr.isatty(),
                                  scenario.duration)
    try:
        run = api.simulate(scenario, base_step=args.base_step, algorithm=args.algorithm,
                           fmu_dir=fmu_dir, progress=update)
    except (SettingsError, ParameterError, WiringError) as exc:
        raise UserError(one_line(exc)) from None
    except CosimError as exc:
        print(f"dropfoot simulate: error: simulation failed: {one_line(exc)}", file=sys.stderr)
        return 1
    finally:
        close()
    try:
        run.write(out)
    except (OSError, SettingsError) as exc:
        raise UserError(f"cannot write results into '{out}': "
                        f"{getattr(exc, 'strerror', None) or exc}") from None
    _print_summary(run.summary, out)
    return 0

_SIMULATE_EPILOG = """parameter settings (--set NAME=VALUE, repeatable):
  NAME is component.parameter with component one of gait, controller, muscle,
  pam_valve, ankle; VALUE is a number in the parameter's SI unit (s, rad, Pa,
  us for pulse widths, ...), e.g.
    --set gait.cycle_period=1.2 --set controller.kp=20 --set pam_valve.r0=0.005
  'dropfoot params' lists every parameter with its unit and allowed range.
  The controller's cycle_period and t_swing are the gait's: set gait.* instead.

outputs (in --out DIR):
  timeseries.csv   every recorded signal, plain headers (SI units in
                   timeseries.units.json)
  cycles.csv       one row per gait cycle: accuracy (eq. 23), fatigue, cost terms
  summary.json     J (mean per cycle, eq. 20) and its terms, accuracies, fatigue,
                   constraint violations (eq. 18), timings and the settings used
  fig7_tracking.png, fig8_accuracy.png, fig9_fatigue.png, actuation.png
  SystemStructure.ssd  the wiring of the run (SSP 1.0), for other FMI/SSP tools

exit codes: 0 done, 1 the simulation failed, 2 bad options, parameters or files."""


def _add_simulate(sub) -> None:
    p = sub.add_parser(
        "simulate", help="co-simulate the orthosis over gait cycles; write results and plots",
        description="Co-simulate the gait environment, a controller FMU and the plant FMUs "
                    "(fixed-step FMI master) over whole gait cycles, then score every cycle "
                    "with the paper's tracking accuracy (eq. 23), fatigue and cost (eq. 20) "
                    "and plot Figs. 7-9. The FMUs are (re)built into --fmu-dir when missing "
                    "or built from another commit.",
        epilog=_SIMULATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=60, metavar="N",
                   help="number of gait cycles to simulate, at least 1 (default: 60)")
    add_orthosis_options(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder; created if needed, only our files in it are replaced")
    p.add_argument("--base-step", type=float, default=1e-3, metavar="S",
                   help="macro step of the master in s; must divide the controller's sample "
                        "period (0.025 s) and the 0.005 s recording interval (default: 0.001)")
    p.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default="jacobi",
                   help="coupling scheme of the master (default: jacobi)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (it is shown on stderr only when that is a terminal)")
    p.set_defaults(func=_cmd_simulate)


def _value_list(text: str, option: str) -> tuple[str, tuple[float, ...]]:
    """``NAME=v1,v2,...`` -> ``(NAME, (v1, v2, ...))``."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip():
        raise UserError(f"{option} expects NAME=v1,v2,..., got '{text}'")
    try:
        numbers = tuple(float(v) for v in values.split(",") if v.strip())
    except ValueError:
        raise UserError(f"{option} {name}: '{values}' is not a comma-separated list of "
                        f"numbers") from None
    if not numbers:
        raise UserError(f"{option} {name}: no values given")
    return name.strip(), numbers


def _executor(args: argparse.Namespace):
    from dropfoot.studies.executor import make_executor

    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    try:
        return make_executor(args.scheduler, args.workers)
    except (ValueError, OSError, ImportError) as exc:
        raise UserError(str(exc)) from None


class _CountingBar:
    """An open-ended tqdm counter fed by per-batch ``progress(done, total)`` callbacks."""

    def __init__(self, enabled: bool, description: str):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(desc=description, unit="eval", file=sys.stderr)
        self.last = 0

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            self.bar.update(done - self.last if done >= self.last else done)
        self.last = done if done < total else 0

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _check_tuned_values(controller: str, values: dict) -> None:
    from dropfoot.control.laws import CONTROLLER_LAWS
    from dropfoot.model.parameters import ParameterError, make_params

    try:
        make_params(CONTROLLER_LAWS[controller].parameters, values)
    except ParameterError as exc:
        raise UserError(str(exc)) from None


def _cycles_and_output_folder(args: argparse.Namespace) -> Path:
    """Check ``--cycles`` and create ``--out`` (sweep, optimize)."""
    if args.cycles < 1:
        raise UserError(f"--cycles must be at least 1, got {args.cycles}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create output folder '{out}': {exc.strerror}") from None
    return out


def _cmd_sweep(args: argparse.Namespace) -> int:
    import pandas as pd

    from dropfoot.io import plots
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.tuning import TABLE4, TABLE5, sweep

    spec = {"4": TABLE4, "5": TABLE5}[args.table]
    x = _value_list(args.x, "--x") if args.x else spec["x"]
    y = _value_list(args.y, "--y") if args.y else spec["y"]
    fixed = dict(spec["fixed"])
    fixed.update(_parse_assignments(args.fixed, "--fixed"))
    controller = spec["controller"]
    for vx in x[1]:
        for vy in y[1]:
            _check_tuned_values(controller, {**fixed, x[0]: vx, y[0]: vy})
    out = _cycles_and_output_folder(args)
    bar = _CountingBar(not args.no_progress and sys.stderr.isatty(), f"table {args.table}")
    with _executor(args) as executor:
        try:
            grid = sweep(controller, x, y, fixed, args.cycles, executor, progress=bar)
        except EvaluationError as exc:
            raise UserError(str(exc)) from None
        finally:
            bar.close()
    stem = f"table{args.table}"
    grid.to_csv(out / f"{stem}.csv", index=False)
    pivot = grid.pivot(index=x[0], columns=y[0], values="J")
    pivot.to_csv(out / f"{stem}_J.csv")
    plots.sweep_heatmap(grid, x[0], y[0], out, f"{stem}.png",
                        title=f"Table {args.table} analogue: {controller}, mean J per cycle "
                              f"over {args.cycles} cycle(s)")
    with pd.option_context("display.float_format", "{:.1f}".format):
        print(f"J (eq. 20, mean per cycle over {args.cycles} cycle(s)), {controller}, "
              f"rows {x[0]}, columns {y[0]} (NaN: N/A, t_pc > t_pr):")
        print(pivot.to_string())
    print(f"results in {out}")
    return 0


def _cmd_optimize(args: argparse.Namespace) -> int:
    import pandas as pd

    from dropfoot.model.parameters import CONTROLLERS
    from dropfoot.sim.evaluation import evaluate
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.tuning import TUNED, optimize

    out = _cycles_and_output_folder(args)
    table3 = {p.name: p.default for p in CONTROLLERS[args.controller] if p.name in
              TUNED[args.controller]}
    bar = _CountingBar(not args.no_progress and sys.stderr.isatty(), "evaluations")
    with _executor(args) as executor:
        try:
            result = optimize(args.controller, args.cycles, executor=executor, starts=[table3],
                              popsize=args.popsize, maxiter=args.maxiter, seed=args.seed,
                              progress=bar)
        except EvaluationError as exc:
            raise UserError(str(exc)) from None
        finally:
            bar.close()
    if not args.no_confirm:
        confirmed = evaluate(args.controller, args.cycles, controller_params=result.parameters,
                             engine="cosim", fmu_dir=args.fmu_dir)
        result.J_cosim, result.accuracy_cosim = confirmed.J, confirmed.accuracy_mean
    paper = evaluate(args.controller, args.cycles, controller_params=table3)
    rows = pd.DataFrame([result.row(), {"controller": f"{args.controller} (Table 3)", **table3,
                                        "J": paper.J, "accuracy_mean": paper.accuracy_mean}])
    path = out / f"optimum_{args.controller}.csv"
    rows.to_csv(path, index=False)
    with pd.option_context("display.float_format", "{:.4g}".format):
        print(rows.to_string(index=False))
    print(f"J: mean per cycle of eq. (20) over {args.cycles} cycles; J on the monolithic "
          f"reference{', J_cosim confirmed by FMU co-simulation' if not args.no_confirm else ''}"
          f"; {result.evaluations} evaluations. Saved {path}")
    return 0


def _add_executor_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the evaluations on a Dask cluster, e.g. tcp://host:8786 "
                        "(default: local worker processes)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per core; 1 runs in-process)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="dropfoot",
        description="Hybrid FES + pneumatic-muscle ankle-foot orthosis: FMUs, simulation, sizing.")
    parser.add_argument("--version", action="version", version=f"dropfoot {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("build", help="build every FMU into a folder",
                       description="Build the plant (muscle, pam_valve, ankle), the gait "
                                   "environment (gait) and the controllers "
                                   "(controller_hybrid/fes/pam/none) as FMI 2.0 co-simulation "
                                   "FMUs with pythonfmu, all from this checkout.")
    p.add_argument("--out", default="build/fmus", metavar="DIR",
                   help="output folder (default: build/fmus)")
    p.set_defaults(func=_cmd_build)

    p = sub.add_parser("params", help="print the parameter tables with units and sources",
                       description="Print every model parameter with default, unit, allowed "
                                   "range and source as Markdown.")
    from dropfoot.model.parameters import ALL_TABLES

    p.add_argument("subsystem", nargs="?", choices=list(ALL_TABLES),
                   help="only this table")
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("docs", help="regenerate docs/interface.md and docs/parameters.md",
                       description="Write the FMU interface contract and the parameter tables "
                                   "(generated from the code) as Markdown.")
    p.add_argument("--out", default="docs", metavar="DIR", help="output folder (default: docs)")
    p.set_defaults(func=_cmd_docs)

    p = sub.add_parser("sweep", help="cost J over a grid of two controller parameters",
                       description="The sensitivity grids of the paper's Table 4 (FES: kp x kd, "
                                   "ki = 5) and Table 5 (PAM: t_pc x t_pr; N/A where t_pc > "
                                   "t_pr, t_pc = t_pr means no inflation), evaluated on the "
                                   "monolithic reference. Writes tableN.csv (one row per "
                                   "point, J and its terms, mean accuracy), tableN_J.csv (the "
                                   "grid) and tableN.png (heat map).")
    p.add_argument("--table", choices=["4", "5"], required=True, help="which grid")
    p.add_argument("--x", default=None, metavar="NAME=v1,v2,...",
                   help="rows: parameter and values (default: the paper's)")
    p.add_argument("--y", default=None, metavar="NAME=v1,v2,...",
                   help="columns: parameter and values (default: the paper's)")
    p.add_argument("--fixed", action="append", default=[], metavar="NAME=VALUE",
                   help="hold another controller parameter (default for Table 4: ki=5)")
    p.add_argument("--cycles", type=int, default=3,
                   help="gait cycles per evaluation; J is the mean per cycle (default: 3)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    _add_executor_options(p)
    p.set_defaults(func=_cmd_sweep)

    p = sub.add_parser("optimize", help="minimise J of eq. (20) over a controller's parameters",
                       description="Minimise the mean per-cycle J of eq. (20) (hybrid: kp, ki, "
                                   "kd, t_pc, t_pr; fes: kp, ki, kd; pam: t_pc, t_pr) with "
                                   "t_pc <= t_pr, by differential evolution and a local polish "
                                   "on the monolithic reference, then confirm the optimum by "
                                   "FMU co-simulation. Prints and saves a row like Table 3, "
                                   "beside the paper's Table 3 values scored in our model.")
    p.add_argument("--controller", choices=["hybrid", "fes", "pam"], required=True)
    p.add_argument("--cycles", type=int, default=3,
                   help="gait cycles per evaluation (default: 3)")
    p.add_argument("--popsize", type=int, default=6,
                   help="population per parameter of the global search (default: 6)")
    p.add_argument("--maxiter", type=int, default=8,
                   help="generations of the global search (default: 8)")
    p.add_argument("--seed", type=int, default=1, help="seed of the global search")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--fmu-dir", default="build/fmus", metavar="DIR",
                   help="FMUs for the confirming co-simulation (built if needed)")
    p.add_argument("--no-confirm", action="store_true",
                   help="skip the confirming FMU co-simulation")
    _add_executor_options(p)
    p.set_defaults(func=_cmd_optimize)

    from dropfoot.cli.cohort import add_cohort_parser
    from dropfoot.cli.experiment import add_experiment_parser
    from dropfoot.cli.fmu_env import add_parser as add_fmu_env_parser
    from dropfoot.cli.ssp import add_parsers as add_ssp_parsers
    from dropfoot.cli.study import add_study_parser
    from dropfoot.cli.validate import add_parser as add_validate_parser

    add_study_parser(sub)
    add_experiment_parser(sub)
    add_cohort_parser(sub)
    add_fmu_env_parser(sub)
    add_validate_parser(sub)
    add_ssp_parsers(sub)

    p = sub.add_parser("size-pam", help="check the PAM radius against Section 4.1",
                       description="Check by static torque balance (eqs. 2, 3, 10 with passive "
                                   "and gravity moments) that every angle in -15..5 deg is "
                                   "reachable with 0..600 kPa; exit code 1 if not.")
    p.add_argument("--r0-mm", type=float, default=None, metavar="MM",
                   help="PAM radius to check in mm (default: the parameter table's r0)")
    p.add_argument("--pam", action="append", default=[], metavar="NAME=VALUE",
                   help="override a pam_valve parameter (SI units), repeatable")
    p.add_argument("--ankle", action="append", default=[], metavar="NAME=VALUE",
                   help="override an ankle parameter (SI units), repeatable")
    p.set_defaults(func=_cmd_size_pam)

    _add_simulate(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dropfoot`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except UserError as exc:
        print(f"dropfoot {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dropfoot: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
