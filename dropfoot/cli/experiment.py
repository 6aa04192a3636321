"""``dropfoot experiment``: triggered cycles with fatigue probes (§4.4-4.5)."""
from __future__ import annotations

import sys

from dropfoot.cli.options import (
    BASE_STEP,
    SIMULATED_CYCLES,
    Bounds,
    add_engine_option,
    add_executor_options,
    add_fmu_dir_option,
    add_gains_option,
    add_number,
    add_params_option,
    check_macro_steps,
    make_executor,
    note_unused_controller_values,
    output_folder,
    parameter_set,
    set_command,
)
from dropfoot.model.parameters import PULSE_WIDTH_LIMITS_US

PROBE_US = Bounds(*PULSE_WIDTH_LIMITS_US)
"""Probe pulse width [us]: the stimulator's range (eq. 18)."""

PROBE_S = Bounds(0.0, 60.0, open_lower=True)
"""Probe duration [s]: a probe is a twitch test of seconds (the paper's is 1 s); a minute is
already a fatiguing contraction."""


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------
def _settings_from_args(args, params) -> list:
    """Validate the options into one :class:`ExperimentSettings` per controller on the
    parameter set ``params`` (raises ValueError-derived errors with a user-facing message)."""
    from dropfoot.cli.cohort import _controllers_option
    from dropfoot.errors import ExperimentError
    from dropfoot.studies.cohort import controller_parameters
    from dropfoot.studies.experiments import EXPERIMENT_CONTROLLERS
    from dropfoot.studies.probe import ProbeSettings
    from dropfoot.studies.triggered import ExperimentSettings
    from dropfoot.system.scenario import parse_assignments as parse_settings

    controllers = _controllers_option(args.controllers, EXPERIMENT_CONTROLLERS)
    overrides = parse_settings(args.set)
    if "controller" in overrides:
        raise ExperimentError("--set controller.*: give controller parameters with --gains "
                              "(a CSV row or an .ssv per controller)")
    if "triggered" in overrides.get("gait", {}):
        raise ExperimentError("--set gait.triggered: the experiment always runs triggered "
                              "cycles (triggered = 1)")
    gains = controller_parameters(controllers, args.gains)
    probe = ProbeSettings(pulse_width=args.probe_us, duration=args.probe_s)
    plant_and_gait = params.without_controller()  # gains come from --gains only
    # each session's scenario checks its parameters (every problem, before anything runs)
    return [ExperimentSettings.of(c, args.cycles, gains[c],
                                  {k: v for k, v in overrides.items() if k != "gait"},
                                  overrides.get("gait", {}), args.base_step, probe,
                                  args.engine, plant_and_gait)
            for c in controllers]


def _session_time(s) -> float:
    """Simulated time [s] of one session: the probes and the estimated triggered run."""
    from dropfoot.studies.probe import rest_state
    from dropfoot.studies.triggered import estimate_run_time

    return (estimate_run_time(s, rest_state(s.plant))
            + 2 * (s.probe.rest_before + s.probe.duration + s.probe.rest_after))


def _cmd_experiment(args) -> int:
    import pandas as pd

    from cosim.errors import CosimError, WiringError
    from dropfoot.cli.errors import one_line
    from dropfoot.errors import ExperimentError, GainsFileError, SettingsError, UserError
    from dropfoot.fmi.library import ensure_fmus
    from dropfoot.io.outputs import staged_output
    from dropfoot.io.progress import Progress, count
    from dropfoot.model.parameters import ParameterError
    from dropfoot.studies.executor import EvaluationError
    from dropfoot.studies.experiments import (
        experiment_table,
        probe_table,
        run_session,
        session_task,
        write_experiment,
    )

    params = parameter_set(args)
    try:
        sessions_settings = _settings_from_args(args, params)
        # refuses an untriggerable foot before anything runs
        times = {s.controller: _session_time(s) for s in sessions_settings}
    except (ExperimentError, GainsFileError, SettingsError, ParameterError, ValueError) as exc:
        raise UserError(one_line(exc)) from None
    note_unused_controller_values(params)
    check_macro_steps(max(times.values()), args.base_step,
                      f"--cycles {args.cycles} at --base-step {args.base_step:g}")
    out = output_folder(args.out)
    try:
        fmu_dir = ensure_fmus(args.fmu_dir, announce=lambda text: print(text, file=sys.stderr))
    except SettingsError as exc:
        raise UserError(" ".join(str(exc).split())) from None
    progress = Progress(enabled=not args.no_progress)
    with progress:
        try:
            if args.workers == 1:
                sessions = []
                for s in sessions_settings:
                    stage = progress.stage(f"{s.controller}: simulating the probes and "
                                           f"{count(s.cycles, 'triggered cycle')}",
                                           total=round(times[s.controller], 3), unit="s",
                                           lazy=True)
                    sessions.append(run_session(s, fmu_dir, progress=stage.advance_to))
            else:
                with make_executor(args) as executor:
                    stage = progress.stage(f"simulating {len(sessions_settings)} sessions",
                                           total=len(sessions_settings), unit="session")
                    sessions = executor.map(session_task,
                                            [(s, str(fmu_dir)) for s in sessions_settings],
                                            progress=stage, description="experiment")
        except (ExperimentError, ParameterError, WiringError) as exc:
            raise UserError(" ".join(str(exc).split())) from None
        except (CosimError, EvaluationError) as exc:
            progress.close()
            print(f"dropfoot experiment: error: simulation failed: "
                  f"{' '.join(str(exc).split())}", file=sys.stderr)
            return 1
        progress.stage("writing results")
        try:
            with staged_output(out) as staging:
                write_experiment(sessions, staging, {
                    "controllers": [s.controller for s in sessions_settings],
                    "gains_files": [str(g) for g in args.gains], "workers": args.workers})
        except (OSError, SettingsError) as exc:
            raise UserError(f"cannot write results into '{out}': "
                            f"{getattr(exc, 'strerror', None) or exc}") from None
        progress.done()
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
    print(f"wall time {sum(s.wall_time_s for s in sessions):.1f} s (sum over sessions; "
          f"triggered cycles on the {args.engine} engine); results in {out}")
    return 0


_EXPERIMENT_EPILOG = """what runs, per controller (a session):
  pre probe   foot at rest, PAM vented, no ground: 2 s rest, 300 us for 1 s, 1 s rest
  run         threshold-triggered cycles (gait.triggered = 1) until --cycles completed,
              then the pause after the last one, on --engine (compiled by default:
              60 cycles in 1-2 s against 20-25 s for cosim, and within 2e-4 deg of the
              scipy reference; see docs/engines.md)
  post probe  the same pulse on the muscle the run fatigued
The phases hand over the muscle's fitness, the ankle's angle and velocity and the PAM
pressure through the plant's start parameters (see dropfoot/studies/experiments.py).

outputs (in --out DIR):
  experiment.csv          Table 6 analogue: accuracy (eq. 23) per controller, fatigue,
                          the engine of the run
  experiment_cycles.csv   every triggered cycle: accuracy, fatigue, peaks
  probe.csv               Table 7 analogue: dtheta_pre_deg, dtheta_post_deg, fitness
  experiment_accuracy.png accuracy per cycle (as Fig. 10); probe.png the probes
  experiment.json         each session's settings, the parameter set (name, file and
                          SHA-256), commit and version

exit codes: 0 done, 1 the simulation failed, 2 bad options, parameters or files."""


def add_experiment_parser(subparsers) -> None:
    """Register ``dropfoot experiment`` on an ``argparse`` subparsers object."""
    import argparse

    p = subparsers.add_parser(
        "experiment", help="the triggered-cycle experiment and fatigue probe of §4.4-4.5",
        description="Simulate the paper's experiments (§4.4-4.5): for each controller, a "
                    "300 us, 1 s probe pulse, threshold-triggered gait cycles, and the probe "
                    "again on the fatigued muscle. Writes the "
                    "analogues of Table 6 (tracking accuracy) and Table 7 (change in ankle "
                    "angle before and after).",
        epilog=_EXPERIMENT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_number(p, "--cycles", SIMULATED_CYCLES, default=60, metavar="N",
               help="triggered cycles per controller (default: 60)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--controllers", default="fes,hybrid", metavar="LIST",
                   help="comma-separated, from fes, hybrid, pam, none (default: fes,hybrid)")
    add_params_option(p)
    add_gains_option(p, "default: the paper's Table 3")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a gait, muscle, pam_valve or ankle parameter of the set in SI "
                        "units, e.g. gait.pause=1.0 (repeatable)")
    add_number(p, "--probe-us", PROBE_US, default=PULSE_WIDTH_LIMITS_US[1], metavar="US",
               help="probe pulse width (default: 300, §4.5)")
    add_number(p, "--probe-s", PROBE_S, default=1.0, metavar="S",
               help="probe duration in s, a multiple of the base step (default: 1, §4.5)")
    add_number(p, "--base-step", BASE_STEP, default=1e-3, metavar="S",
               help="macro step of the master in s, at which the trigger is checked (default: "
                    "0.001)")
    add_engine_option(p, ("compiled", "cosim", "reference"),
                      note=". Where the triggered cycles run; the probes always run on the "
                           "plant FMUs")
    add_fmu_dir_option(p)
    add_executor_options(p, scheduler=False, default_workers=1,
                         workers_help="run the controllers' sessions in N local processes "
                                      "(default: 1, in-process with progress over simulated "
                                      "time)")
    set_command(p, _cmd_experiment)
