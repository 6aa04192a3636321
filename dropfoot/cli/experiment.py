"""``dropfoot experiment``: triggered cycles with fatigue probes (§4.4-4.5)."""
from __future__ import annotations

import sys

import pandas as pd

from dropfoot.errors import ExperimentError
from dropfoot.studies.experiments import (
    EXPERIMENT_CONTROLLERS,
    ControllerSession,
    ExperimentSettings,
    ProbeSettings,
    _session_task,
    estimate_run_time,
    experiment_table,
    probe_table,
    rest_state,
    run_session,
    write_experiment,
)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------
def _settings_from_args(args) -> list[ExperimentSettings]:
    """Validate the options into one :class:`ExperimentSettings` per controller (raises
    ValueError-derived errors with a user-facing message)."""
    from dropfoot.cli.cohort import _controllers_option
    from dropfoot.studies.cohort import controller_parameters
    from dropfoot.system.scenario import parse_assignments as parse_settings
    from dropfoot.system.scenario import validate_parameters

    controllers = _controllers_option(args.controllers, EXPERIMENT_CONTROLLERS)
    overrides = parse_settings(args.set)
    if "controller" in overrides:
        raise ExperimentError("--set controller.*: give controller parameters with --params "
                              "(one CSV row per controller)")
    if "triggered" in overrides.get("gait", {}):
        raise ExperimentError("--set gait.triggered: the experiment always runs triggered "
                              "cycles (triggered = 1)")
    params = controller_parameters(controllers, args.params)
    for controller in controllers:
        validate_parameters({**overrides, "controller": params[controller]}, controller)
    probe = ProbeSettings(pulse_width=args.probe_us, duration=args.probe_s)
    if not 0.0 <= probe.pulse_width <= 300.0:
        raise ExperimentError(f"--probe-us must be within 0..300 us (eq. 18), got "
                              f"{probe.pulse_width:g}")
    return [ExperimentSettings(c, args.cycles, params[c],
                               {k: v for k, v in overrides.items() if k != "gait"},
                               overrides.get("gait", {}), args.base_step, probe)
            for c in controllers]


def _time_bar(enabled: bool, total: float, label: str):
    if not enabled:
        return None, lambda: None
    from tqdm import tqdm

    bar = tqdm(total=round(total, 3), unit="s", file=sys.stderr, desc=label,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s simulated "
                          "[{elapsed}<{remaining}]")
    done = [0.0]

    def update(t: float) -> None:
        t = min(t, bar.total)
        if t > done[0]:
            bar.update(t - done[0])
            done[0] = t

    return update, bar.close


def _cmd_experiment(args) -> int:
    from cosim.errors import CosimError, WiringError
    from dropfoot.errors import SettingsError, UserError
    from dropfoot.fmi.library import ensure_fmus
    from dropfoot.io.outputs import prepare_output_dir
    from dropfoot.model.parameters import ParameterError
    from dropfoot.studies.executor import EvaluationError, make_executor, tqdm_progress

    if args.cycles < 1:
        raise UserError(f"--cycles must be at least 1, got {args.cycles}")
    if not args.base_step > 0:
        raise UserError(f"--base-step must be a positive number of seconds, got {args.base_step}")
    if args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    if not args.out.strip():
        raise UserError("--out must name a folder")
    try:
        sessions_settings = _settings_from_args(args)
        for s in sessions_settings:  # refuse an untriggerable foot before anything runs
            estimate_run_time(s, rest_state(s.plant))
        out = prepare_output_dir(args.out)
        fmu_dir = ensure_fmus(args.fmu_dir, announce=lambda text: print(text, file=sys.stderr))
    except (ExperimentError, SettingsError, ParameterError, ValueError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    show = not args.no_progress and sys.stderr.isatty()
    sessions: list[ControllerSession] = []
    try:
        if args.workers == 1:
            for s in sessions_settings:
                total = (estimate_run_time(s, rest_state(s.plant))
                         + 2 * (s.probe.rest_before + s.probe.duration + s.probe.rest_after))
                update, close = _time_bar(show, total, s.controller)
                try:
                    sessions.append(run_session(s, fmu_dir, progress=update))
                finally:
                    close()
        else:
            bar, close_bar = tqdm_progress(len(sessions_settings), "experiment",
                                           enabled=show)
            try:
                with make_executor(None, args.workers) as executor:
                    sessions = executor.map(_session_task,
                                            [(s, str(fmu_dir)) for s in sessions_settings],
                                            progress=bar, description="experiment")
            finally:
                close_bar()
    except (ExperimentError, ParameterError, WiringError) as exc:
        raise UserError(" ".join(str(exc).split())) from None
    except (CosimError, EvaluationError) as exc:
        print(f"dropfoot experiment: error: simulation failed: {' '.join(str(exc).split())}",
              file=sys.stderr)
        return 1
    try:
        write_experiment(sessions, out)
    except OSError as exc:
        raise UserError(f"cannot write results into '{out}': {exc.strerror or exc}") from None
    table6, table7 = experiment_table(sessions), probe_table(sessions)
    with pd.option_context("display.float_format", "{:.2f}".format, "display.width", 200):
        print(f"Table 6 analogue: tracking accuracy (eq. 23) over {args.cycles} triggered "
              f"cycle(s) [%]")
        print(table6[["controller", "cycles", "accuracy_mean", "accuracy_first",
                      "accuracy_last", "fatigue_final", "peak_pressure_kPa"]]
              .to_string(index=False))
        print(f"Table 7 analogue: change in ankle angle for {args.probe_us:g} us, "
              f"{args.probe_s:g} s, before and after the run [deg]")
        print(table7[["controller", "dtheta_pre_deg", "dtheta_post_deg", "fitness_pre",
                      "fitness_post"]].to_string(index=False))
    print(f"wall time {sum(s.wall_time_s for s in sessions):.1f} s (sum over sessions); "
          f"results in {out}")
    return 0


_EXPERIMENT_EPILOG = """what runs, per controller (a session):
  pre probe   foot at rest, PAM vented, no ground: 2 s rest, 300 us for 1 s, 1 s rest
  run         threshold-triggered cycles (gait.triggered = 1) until --cycles completed,
              then the pause after the last one
  post probe  the same pulse on the muscle the run fatigued
The phases hand over the muscle's fitness, the ankle's angle and velocity and the PAM
pressure through the FMUs' start parameters (see dropfoot/experiments.py).

outputs (in --out DIR):
  experiment.csv          Table 6 analogue: accuracy (eq. 23) per controller, fatigue
  experiment_cycles.csv   every triggered cycle: accuracy, fatigue, peaks
  probe.csv               Table 7 analogue: dtheta_pre_deg, dtheta_post_deg, fitness
  experiment_accuracy.png accuracy per cycle (as Fig. 10); probe.png the probes

exit codes: 0 done, 1 the simulation failed, 2 bad options, parameters or files."""


def add_experiment_parser(subparsers) -> None:
    """Register ``dropfoot experiment`` on an ``argparse`` subparsers object."""
    import argparse

    p = subparsers.add_parser(
        "experiment", help="the triggered-cycle experiment and fatigue probe of §4.4-4.5",
        description="Simulate the paper's experiments (§4.4-4.5) by FMU co-simulation: for "
                    "each controller, a 300 us, 1 s probe pulse, threshold-triggered gait "
                    "cycles, and the probe again on the fatigued muscle. Writes the "
                    "analogues of Table 6 (tracking accuracy) and Table 7 (change in ankle "
                    "angle before and after).",
        epilog=_EXPERIMENT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=60, metavar="N",
                   help="triggered cycles per controller (default: 60)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--controllers", default="fes,hybrid", metavar="LIST",
                   help="comma-separated, from fes, hybrid, pam, none (default: fes,hybrid)")
    p.add_argument("--params", action="append", default=[], metavar="CSV",
                   help="controller parameters from a CSV with a 'controller' column (e.g. "
                        "optimum_fes.csv of dropfoot optimize); repeatable; default Table 3")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a gait, muscle, pam_valve or ankle parameter in SI units, "
                        "e.g. gait.pause=1.0 (repeatable)")
    p.add_argument("--probe-us", type=float, default=300.0, metavar="US",
                   help="probe pulse width (default: 300, §4.5)")
    p.add_argument("--probe-s", type=float, default=1.0, metavar="S",
                   help="probe duration (default: 1, §4.5)")
    p.add_argument("--base-step", type=float, default=1e-3, metavar="S",
                   help="macro step of the master in s (default: 0.001)")
    p.add_argument("--fmu-dir", default="build/fmus", metavar="DIR",
                   help="folder of the FMUs, built there if missing or stale "
                        "(default: build/fmus)")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="run the controllers' sessions in N local processes (default: 1, "
                        "in-process with a progress bar over simulated time)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_experiment)
