"""Command-line interface: ``dropfoot <command> ...``.

User mistakes (bad options, unknown parameters, out-of-range values, unwritable folders) end with
one clear message on stderr and exit code 2, never a traceback; a failed simulation exits with 1
and Ctrl-C with 130. Progress goes to stderr (:mod:`dropfoot.io.progress`), results to stdout.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from dropfoot._version import __version__
from dropfoot.cli import interrupted
from dropfoot.cli.errors import UserError, one_line
from dropfoot.cli.options import (
    BASE_STEP,
    EVALUATION_CYCLES,
    SIMULATED_CYCLES,
    ArgumentParser,
    Bounds,
    add_engine_option,
    add_executor_options,
    add_fmu_dir_option,
    add_number,
    add_orthosis_options,
    add_params_option,
    add_progress_option,
    add_search_options,
    check_macro_steps,
    component_assignments,
    make_executor,
    orthosis_scenario,
    output_folder,
    parameter_set,
    set_command,
)

__all__ = ["main", "build_parser", "UserError"]

MAX_AXIS_VALUES = 100
"""Values per axis of a sweep: a grid of at most 100 x 100 evaluations."""


def _cmd_build(args: argparse.Namespace) -> int:
    """``dropfoot build``: every FMU (or one controller, from a parameter set) into a staging
    folder, then into place."""
    from dropfoot.errors import SettingsError
    from dropfoot.fmi.build import build_all, build_controller
    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress

    if args.params is not None and args.controller is None:
        raise UserError(f"--params '{args.params}' sets a controller's start values: give "
                        f"--controller hybrid|fes|pam|none with it")
    plan = _controller_build_plan(args) if args.controller else None
    out = Path(args.out)
    progress = Progress(enabled=not args.no_progress)
    try:
        with progress, staged_output(out) as staging:
            if plan is None:
                progress.stage(f"building the FMUs into {out}")
                names = [path.name for path in build_all(staging)]
            else:
                progress.stage(f"building {plan['file_name']}.fmu into {out}")
                names = [build_controller(args.controller, staging, **plan).name]
    except SettingsError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot write into '{out}': {exc.strerror or exc}") from None
    progress.done()
    for name in names:
        print(f"built {out / name}")
    if plan is not None and plan["values"]:
        shown = ", ".join(f"{k}={v:.6g}" for k, v in plan["values"].items())
        print(f"start values from {args.params}: {shown}")
    return 0


def _controller_build_plan(args: argparse.Namespace) -> dict:
    """What ``build --controller [--params]`` builds: the file name, the start values (the
    set's controller values when they are for this controller, its gait timing) and the set's
    provenance, every check done before anything is built."""
    import re

    from dropfoot.model.parameters import BOUND_TO_GAIT

    stem = f"controller_{args.controller}"
    if args.params is None:
        return {"file_name": stem, "values": None}
    params = parameter_set(args)
    if params.values("controller") and params.controller != args.controller:
        raise UserError(f"--params '{args.params}': its controller values are for "
                        f"'{params.controller}', not for --controller {args.controller}")
    _check_set_for(params, args.controller)
    gait = params.values("gait")
    values = {name: gait[name] for name in BOUND_TO_GAIT if name in gait}
    values.update(params.values("controller"))
    # Named after the set, never controller_<name>.fmu: a tuned FMU must not shadow the
    # default one that simulate/optimize bind their own values to.
    label = Path(params.path).stem if params.path else params.name
    label = re.sub(r"[^A-Za-z0-9_-]+", "_", label)
    record = {"name": params.name, "path": params.path, "sha256": params.sha256}
    return {"file_name": f"{stem}_{label}", "values": values, "parameter_set": record,
            "parameter_file": Path(params.path) if params.path else None}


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

    params = parameter_set(args)  # the set's PAM and ankle, --pam/--ankle on top
    pam = {**params.values("pam_valve"), **component_assignments(args.pam, "--pam", "pam_valve")}
    ankle = {**params.values("ankle"), **component_assignments(args.ankle, "--ankle", "ankle")}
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


def _set_label(provenance: dict | None) -> str:
    """``physiological`` or ``my.ssv (sha256 1a2b3c4d...)``: a set as a line names it."""
    if not provenance:
        return "physiological"
    if provenance.get("path"):
        return f"{provenance['path']} (sha256 {str(provenance.get('sha256'))[:12]}...)"
    return str(provenance.get("name"))


def _print_summary(summary: dict, out: Path) -> None:
    print(f"controller {summary['controller']}: {summary['cycles']} gait cycles, "
          f"{summary['simulated_time_s']:.2f} s simulated, parameter set "
          f"{_set_label(summary['settings'].get('parameter_set'))}")
    by = summary["J_by_horizon"]
    print(f"J = {summary['J']:.4g} (J_horizon {summary['J_horizon']}; tracking "
          f"{summary['J_tracking']:.4g} + fatigue {summary['J_fatigue']:.4g} + pressure "
          f"{summary['J_pressure']:.4g}); mean per cycle {by['mean']:.4g}, first cycle "
          f"{by['first']:.4g}, sum {by['sum']:.4g} (docs/equations.md §8)")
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
    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress, count

    scenario = orthosis_scenario(args, args.cycles)
    check_macro_steps(scenario.duration, args.base_step,
                      f"--cycles {args.cycles} at --base-step {args.base_step:g}")
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)
    with progress:
        # Shown at the master's first step, after every check: a refused run prints one line.
        simulating = progress.stage(f"simulating {count(args.cycles, 'gait cycle')}",
                                    total=round(scenario.duration, 6), unit="s", lazy=True,
                                    then="scoring")
        try:
            # The time series streams into the staging folder while the run goes on, so
            # memory stays bounded; a failed or interrupted run leaves --out as it was.
            with staged_output(out) as staging:
                run = api.simulate(scenario, base_step=args.base_step,
                                   algorithm=args.algorithm, fmu_dir=args.fmu_dir,
                                   progress=simulating.advance_to, stream_to=staging,
                                   announce=lambda text: print(text, file=sys.stderr))
                progress.stage("writing results")
                run.write_into(staging)
        except (SettingsError, ParameterError, WiringError) as exc:
            raise UserError(one_line(exc)) from None
        except CosimError as exc:
            progress.close()
            print(f"dropfoot simulate: error: simulation failed: {one_line(exc)}",
                  file=sys.stderr)
            return 1
        except OSError as exc:
            raise UserError(f"cannot write results into '{out}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
    _print_summary(run.summary, out)
    return 0

_SIMULATE_EPILOG = """parameter set (--params NAME|FILE.ssv):
  physiological   the literature values of 'dropfoot params' (default)
  paper-fit       the fit to the paper's figures (refused until it is calibrated)
  FILE.ssv        an SSP 1.0 parameter set, e.g. optimum_hybrid.ssv of 'dropfoot
                  optimize' (a tuned controller and the set it was tuned on);
                  format in docs/parameters.md
  The set's name (and a file's path and SHA-256) is recorded in summary.json.

parameter settings (--set NAME=VALUE, repeatable; they override the set):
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
  summary.json     J (mean per cycle, eq. 20; J_by_horizon) and its terms, accuracies, fatigue,
                   constraint violations (eq. 18), timings and the settings used
  fig7_tracking.png, fig8_accuracy.png, fig9_fatigue.png, actuation.png
  SystemStructure.ssd  the wiring of the run (SSP 1.0), for other FMI/SSP tools

exit codes: 0 done, 1 the simulation failed, 2 bad options, parameters or files."""


def _add_simulate(sub) -> None:
    from dropfoot.fmi.build import DEFAULT_MACRO_STEP

    p = sub.add_parser(
        "simulate", help="co-simulate the orthosis over gait cycles; write results and plots",
        description="Co-simulate the gait environment, a controller FMU and the plant FMUs "
                    "(fixed-step FMI master) over whole gait cycles, then score every cycle "
                    "with the paper's tracking accuracy (eq. 23), fatigue and cost (eq. 20) "
                    "and plot Figs. 7-9. The FMUs are (re)built into --fmu-dir when missing "
                    "or built from another commit.",
        epilog=_SIMULATE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_number(p, "--cycles", SIMULATED_CYCLES, default=60, metavar="N",
               help="number of gait cycles to simulate (default: 60)")
    add_orthosis_options(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder; created if needed, only our files in it are replaced")
    add_number(p, "--base-step", BASE_STEP, default=DEFAULT_MACRO_STEP, metavar="S",
               help="macro step of the master in s; must divide the controller's sample "
                    "period (0.025 s) and the 0.005 s recording interval (default: "
                    f"{DEFAULT_MACRO_STEP:g}, about 0.4 deg from the monolithic reference on the "
                    "default plant; 0.0025 for 0.06 deg: docs/cosimulation.md)")
    p.add_argument("--algorithm", choices=["jacobi", "gauss-seidel"], default="jacobi",
                   help="coupling scheme of the master (default: jacobi)")
    add_progress_option(p)
    set_command(p, _cmd_simulate)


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
    if len(numbers) > MAX_AXIS_VALUES:
        raise UserError(f"{option} {name}: {len(numbers)} values: at most {MAX_AXIS_VALUES}")
    return name.strip(), numbers


def _check_set_for(params, controller: str) -> None:
    """Refuse, on one line, a parameter set ``controller`` cannot run on (controller values
    for another controller, or values inconsistent with its defaults)."""
    from dropfoot.cli.errors import one_line
    from dropfoot.errors import ParameterError
    from dropfoot.system.scenario import Scenario

    try:
        Scenario(controller, cycles=1, params=params)
    except ParameterError as exc:
        raise UserError(f"--params: {one_line(exc)}") from None


def _check_tuned_values(controller: str, values: dict) -> None:
    from dropfoot.control.laws import CONTROLLER_LAWS
    from dropfoot.model.parameters import ParameterError, make_params

    try:
        make_params(CONTROLLER_LAWS[controller].parameters, values)
    except ParameterError as exc:
        raise UserError(str(exc)) from None


def _cmd_sweep(args: argparse.Namespace) -> int:
    import pandas as pd

    from dropfoot.io import plots
    from dropfoot.io.outputs import staged_output, write_provenance
    from dropfoot.io.progress import Progress
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.tuning import TABLE4, TABLE5, sweep

    spec = {"4": TABLE4, "5": TABLE5}[args.table]
    params = parameter_set(args)
    x = _value_list(args.x, "--x") if args.x else spec["x"]
    y = _value_list(args.y, "--y") if args.y else spec["y"]
    fixed = dict(spec["fixed"])
    fixed.update(component_assignments(args.fixed, "--fixed", "controller"))
    controller = spec["controller"]
    _check_set_for(params, controller)
    for vx in x[1]:
        for vy in y[1]:
            _check_tuned_values(controller, {**fixed, x[0]: vx, y[0]: vy})
    out = output_folder(args.out)
    progress = Progress(enabled=not args.no_progress)
    with progress, make_executor(args) as executor:
        evaluating = progress.stage(f"table {args.table}: evaluating {len(x[1]) * len(y[1])} "
                                    f"grid points", total=len(x[1]) * len(y[1]), unit="eval")
        try:
            grid = sweep(controller, x, y, fixed, args.cycles, executor, progress=evaluating,
                         engine=args.engine, params=params)
        except EvaluationError as exc:
            raise UserError(str(exc)) from None
        progress.stage("writing results")
        stem = f"table{args.table}"
        pivot = grid.pivot(index=x[0], columns=y[0], values="J")
        with staged_output(out) as staging:
            grid.to_csv(staging / f"{stem}.csv", index=False)
            pivot.to_csv(staging / f"{stem}_J.csv")
            plots.sweep_heatmap(grid, x[0], y[0], staging, f"{stem}.png",
                                title=f"Table {args.table} analogue: {controller}, mean J per "
                                      f"cycle over {args.cycles} cycle(s)")
            write_provenance(staging / f"{stem}.json", {
                "table": args.table, "controller": controller, "x": list(x), "y": list(y),
                "fixed": fixed, "cycles": args.cycles, "engine": args.engine,
                "parameter_set": params.provenance()})
        progress.done()
    with pd.option_context("display.float_format", "{:.1f}".format):
        print(f"J (eq. 20, mean per cycle over {args.cycles} cycle(s)), {controller}, "
              f"rows {x[0]}, columns {y[0]} (NaN: N/A, t_pc > t_pr):")
        print(pivot.to_string())
    print(f"results in {out}")
    return 0


def _cmd_optimize(args: argparse.Namespace) -> int:
    import pandas as pd

    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress
    from dropfoot.model.parameters import CONTROLLERS
    from dropfoot.sim.evaluation import evaluate
    from dropfoot.sim.metrics import J_HORIZONS
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.tuning import optimize, pid_form_of, tuned_names
    from dropfoot.system.parameter_files import write_parameter_set
    from dropfoot.system.scenario import Scenario

    params = parameter_set(args)
    _check_set_for(params, args.controller)
    out = output_folder(args.out)
    own = params.values("controller") if params.controller == args.controller else {}
    table3 = {p.name: p.default for p in CONTROLLERS[args.controller] if p.name in
              tuned_names(args.controller, pid_form_of(args.controller, own))}
    progress = Progress(enabled=not args.no_progress)
    with progress, make_executor(args) as executor:
        searching = progress.stage(f"optimizing {args.controller}", unit="eval")
        try:
            result = optimize(args.controller, args.cycles, executor=executor, starts=[table3],
                              engine=args.engine, params=params, J_horizon=args.J_horizon,
                              popsize=args.popsize, maxiter=args.maxiter, seed=args.seed,
                              progress=searching.add_batch)
        except EvaluationError as exc:
            raise UserError(str(exc)) from None
        if not args.no_confirm:
            progress.stage("confirming the optimum by FMU co-simulation")
            optimum = Scenario(args.controller, {"controller": result.parameters}, args.cycles,
                               params)
            confirmed = evaluate(optimum, engine="cosim", fmu_dir=args.fmu_dir,
                                 J_horizon=args.J_horizon)
            result.J_cosim, result.accuracy_cosim = confirmed.J, confirmed.accuracy_mean
        progress.stage("scoring the paper's Table 3 values")
        paper = evaluate(Scenario(args.controller, {"controller": table3}, args.cycles,
                                  params), engine=args.engine, J_horizon=args.J_horizon)
        progress.stage("writing results")
        rows = pd.DataFrame([result.row(),
                             {"controller": f"{args.controller} (Table 3)", **table3,
                              "J": paper.J, "J_horizon": args.J_horizon,
                              "accuracy_mean": paper.accuracy_mean}])
        name = f"optimum_{args.controller}.csv"
        with staged_output(out) as staging:
            rows.to_csv(staging / name, index=False)
            write_parameter_set(result.tuned_set(), staging / f"optimum_{args.controller}.ssv")
        progress.done()
    with pd.option_context("display.float_format", "{:.4g}".format):
        print(rows.to_string(index=False))
    print(f"J: {J_HORIZONS[args.J_horizon]} of eq. (20) over {args.cycles} cycles, on the "
          f"{args.engine} engine"
          f"{', J_cosim confirmed by FMU co-simulation' if not args.no_confirm else ''}"
          f"; {result.evaluations} evaluations. Saved {out / name} and "
          f"{out / f'optimum_{args.controller}.ssv'} (the tuned controller on its parameter "
          f"set: --params or --gains of other commands)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    from dropfoot.model.parameters import ALL_TABLES, PAM_VALVE

    parser = ArgumentParser(
        prog="dropfoot",
        description="Hybrid FES + pneumatic-muscle ankle-foot orthosis: FMUs, simulation, sizing.")
    parser.add_argument("--version", action="version", version=f"dropfoot {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("build", help="build every FMU into a folder",
                       description="Build the plant (muscle, pam_valve, ankle), the gait "
                                   "environment (gait) and the controllers "
                                   "(controller_hybrid/fes/pam/none) as FMI 2.0 co-simulation "
                                   "FMUs with pythonfmu, all from this checkout. They are "
                                   "built beside the folder and moved into it together: an "
                                   "interrupted build leaves the folder as it was.")
    p.add_argument("--out", default="build/fmus", metavar="DIR",
                   help="output folder (default: build/fmus)")
    from dropfoot.control.laws import CONTROLLER_NAMES

    p.add_argument("--controller", choices=list(CONTROLLER_NAMES),
                   help="build only this controller FMU (controller_<name>.fmu)")
    p.add_argument("--params", default=None, metavar="NAME|FILE.ssv",
                   help="with --controller: start the FMU's parameters from this set (its "
                        "controller values, e.g. optimum_hybrid.ssv of 'dropfoot optimize', "
                        "and its gait timing), recorded in the FMU; written as "
                        "controller_<name>_<set>.fmu, for the device runtime")
    add_progress_option(p)
    set_command(p, _cmd_build)

    p = sub.add_parser("params", help="print the parameter tables with units and sources",
                       description="Print every model parameter with default, unit, allowed "
                                   "range and source as Markdown.")
    p.add_argument("subsystem", nargs="?", choices=list(ALL_TABLES),
                   help="only this table")
    set_command(p, _cmd_params)

    p = sub.add_parser("docs", help="regenerate docs/interface.md and docs/parameters.md",
                       description="Write the FMU interface contract and the parameter tables "
                                   "(generated from the code) as Markdown.")
    p.add_argument("--out", default="docs", metavar="DIR", help="output folder (default: docs)")
    set_command(p, _cmd_docs)

    p = sub.add_parser("sweep", help="cost J over a grid of two controller parameters",
                       description="The sensitivity grids of the paper's Table 4 (FES: kp x kd, "
                                   "ki = 5) and Table 5 (PAM: t_pc x t_pr; N/A where t_pc > "
                                   "t_pr, t_pc = t_pr means no inflation), evaluated on the "
                                   "compiled closed loop (--engine). Writes tableN.csv (one "
                                   "row per point, J and its terms, mean accuracy), "
                                   "tableN_J.csv (the grid) and tableN.png (heat map).")
    p.add_argument("--table", choices=["4", "5"], required=True, help="which grid")
    p.add_argument("--x", default=None, metavar="NAME=v1,v2,...",
                   help=f"rows: parameter and values, at most {MAX_AXIS_VALUES} (default: the "
                        f"paper's)")
    p.add_argument("--y", default=None, metavar="NAME=v1,v2,...",
                   help=f"columns: parameter and values, at most {MAX_AXIS_VALUES} (default: "
                        f"the paper's)")
    p.add_argument("--fixed", action="append", default=[], metavar="NAME=VALUE",
                   help="hold another controller parameter (default for Table 4: ki=5)")
    add_number(p, "--cycles", EVALUATION_CYCLES, default=3, metavar="N",
               help="gait cycles per evaluation; J is the mean per cycle (default: 3)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_params_option(p)
    add_engine_option(p)
    add_executor_options(p)
    set_command(p, _cmd_sweep)

    from dropfoot.sim.metrics import DEFAULT_J_HORIZON, J_HORIZONS

    p = sub.add_parser("optimize", help="minimise J of eq. (20) over a controller's parameters",
                       description="Minimise J of eq. (20) (--J-horizon: mean per cycle by "
                                   "default; hybrid: kp, ki, "
                                   "kd, t_pc, t_pr; fes: kp, ki, kd; pam: t_pc, t_pr) with "
                                   "t_pc <= t_pr, by differential evolution and a local polish "
                                   "on the compiled closed loop (--engine), then confirm the "
                                   "optimum by FMU co-simulation. Prints and saves a row like "
                                   "Table 3, beside the paper's Table 3 values scored in our "
                                   "model.")
    p.add_argument("--controller", choices=["hybrid", "fes", "pam"], required=True)
    add_number(p, "--cycles", EVALUATION_CYCLES, default=3, metavar="N",
               help="gait cycles per evaluation (default: 3)")
    add_search_options(p, popsize=6, maxiter=8)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    add_fmu_dir_option(p, help="FMUs for the confirming co-simulation, built there if needed")
    p.add_argument("--no-confirm", action="store_true",
                   help="skip the confirming FMU co-simulation")
    p.add_argument("--J-horizon", dest="J_horizon", choices=list(J_HORIZONS),
                   default=DEFAULT_J_HORIZON,
                   help="the reading of J minimised: mean per cycle (default), the first cycle "
                        "from a rested muscle, or the sum over the cycles (docs/equations.md §8)")
    add_params_option(p, help="the parameter set to tune on: physiological (default), "
                              "paper-fit or an .ssv file; optimum_<controller>.ssv carries it "
                              "with the tuned controller")
    add_engine_option(p)
    add_executor_options(p)
    set_command(p, _cmd_optimize)

    from dropfoot.cli.calibrate import add_calibrate_parser
    from dropfoot.cli.cohort import add_cohort_parser
    from dropfoot.cli.device import add_parsers as add_device_parsers
    from dropfoot.cli.experiment import add_experiment_parser
    from dropfoot.cli.fmu_env import add_parser as add_fmu_env_parser
    from dropfoot.cli.identify import add_parsers as add_identify_parsers
    from dropfoot.cli.ssp import add_parsers as add_ssp_parsers
    from dropfoot.cli.study import add_study_parser
    from dropfoot.cli.validate import add_parser as add_validate_parser

    add_study_parser(sub)
    add_experiment_parser(sub)
    add_cohort_parser(sub)
    add_calibrate_parser(sub)
    add_fmu_env_parser(sub)
    add_validate_parser(sub)
    add_ssp_parsers(sub)
    add_identify_parsers(sub)
    add_device_parsers(sub)

    p = sub.add_parser("size-pam", help="check the PAM radius against Section 4.1",
                       description="Check by static torque balance (eqs. 2, 3, 10 with passive "
                                   "and gravity moments) that every angle in -15..5 deg is "
                                   "reachable with 0..600 kPa; exit code 1 if not.")
    r0 = next(q for q in PAM_VALVE if q.name == "r0")  # the parameter table's range, in mm
    add_number(p, "--r0-mm", Bounds(r0.lower * 1e3, r0.upper * 1e3, open_lower=r0.lower_open),
               metavar="MM", help="PAM radius to check in mm (default: the parameter table's r0)")
    p.add_argument("--pam", action="append", default=[], metavar="NAME=VALUE",
                   help="override a pam_valve parameter (SI units), repeatable")
    p.add_argument("--ankle", action="append", default=[], metavar="NAME=VALUE",
                   help="override an ankle parameter (SI units), repeatable")
    add_params_option(p, help="the parameter set whose PAM and ankle are checked: "
                              "physiological (default), paper-fit or an .ssv file; --r0-mm, "
                              "--pam and --ankle override it")
    set_command(p, _cmd_size_pam)

    _add_simulate(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``dropfoot`` with ``argv`` (default: the command line); return the exit code.

    Argument errors exit through ``SystemExit`` (code 2, one line); a :class:`UserError` prints
    one line and returns 2; Ctrl-C at any moment prints ``dropfoot: interrupted`` and returns
    130. The console script's entry point is :func:`dropfoot.cli.main`, which also covers the
    imports before this function exists.
    """
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        try:
            return args.func(args)
        except UserError as exc:
            print(f"dropfoot {args.command}: error: {exc}", file=sys.stderr)
            return 2
    except KeyboardInterrupt:
        return interrupted()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
