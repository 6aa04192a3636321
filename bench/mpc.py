"""Benchmark: the MPC of eq. (19) (issue 13): solve times per horizon, do-mpc on the same OCP,
and closed-loop cost against the PID hybrid (not a test).

Usage::

    .venv/bin/python bench/mpc.py [--horizons 10 20 40] [--ticks 2000] [--dompc-ticks 200]
                                  [--cycles 60] [--params NAME|FILE ...] [--pid-budget 40 4]
                                  [--cohort N] [--cohort-seed 1] [--cohort-params NAME|FILE]
                                  [--cohort-budget 4 2]
                                  [--qp-solver qrqp|osqp|hpipm]
                                  [--mpc w_fatigue_to_go=0 --mpc w_fatigue_terminal=3000,...]
                                  [--skip-times] [--skip-loop]

Solve times: each horizon runs ``--ticks`` real-time iterations in the monolithic closed loop
and prints the median, 99th percentile and maximum of the tick of :meth:`RtiSolver.step`
(shift, model and Jacobians, QP assembly, QP; the estimate excluded), the QP iterations,
ticks past the 15 ms deadline (measured, not enforced: ``realtime`` = 0) and failed QPs.

do-mpc, when it is installed (an optional extra, ``pip install dropfoot[bench]``; not a
dependency): on the **same ticks** (the RTI's state estimate and cycle time of each of the
first ``--dompc-ticks`` samples of a run: IPOPT to convergence takes 0.1 to 1.3 s a tick,
median, at N = 10 to 40), do-mpc solves the same OCP (the same discrete model:
:func:`~dropfoot.control.mpc.ocp.interval_function` with the same step tables, the same stage
costs and bounds) to convergence with IPOPT, warm-started from its previous solution. Printed:
its solve times, the ratio of medians, and how far the RTI's applied command is from do-mpc's.
Differences of formulation: do-mpc's stage cost is on the nodes ``0..N-1`` plus a terminal cost
on node N (ours on ``1..N``), and its valve rule ``inflate + exhaust <= 1`` is a nonlinear
constraint.

Closed loop: ``--cycles`` cycles on each ``--params`` set (repeatable: ``default``, the
built-in ``physiological``; ``paper-fit``; an ``.ssv`` file), the reference plant and the same
cost: the MPC (once per ``--mpc`` variant, ``name=value,...`` overrides of its parameters; by
default eq. 19 as written, ``w_fatigue_to_go=0``, and the defaults), its prediction model
the same set as the plant (:func:`dropfoot.studies.mpc_runs.run_mpc_task`), against the PID
hybrid tuned on that set over the same cycles by the study's tuning
(:func:`dropfoot.studies.study.obtain_parameters`: FES and PAM first, the hybrid started from
Table 3 and their optima; ``--pid-budget``, the study's by default). Printed: per-cycle J,
accuracy (eq. 23) and fatigue, the first cycle from which the MPC's J stays above the PID's,
and per controller mean J and its terms, accuracy, final fatigue, how much of swing each
actuator worked (pulse above the recruitment threshold, inflate valve open, peak pressure) and
whether both did, failed QPs.

``--cohort N``: the first N patients of ``dropfoot cohort``'s virtual cohort
(:func:`dropfoot.studies.population.sample_cohort`, ``--cohort-seed``, on ``--cohort-params``)
over the same cycles: per patient the MPC (reference plant, its model the patient) against the
PID hybrid with the base set's optimum for every patient (what ``dropfoot cohort --gains``
does) and re-tuned on the patient (``--cohort-budget``, started from Table 3 and the base
set's FES, PAM and hybrid optima, so no worse than the base optimum on the compiled engine).
The PID rows run on the compiled closed loop, the MPC's on the reference plant, as in
``dropfoot cohort --controllers hybrid,mpc``.

All timings are wall-clock on whatever else the machine runs (the load average is printed):
run horizons side by side in one process to compare them.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from typing import Any

import numpy as np

from dropfoot.control.mpc import ocp
from dropfoot.control.mpc.controller import MpcController
from dropfoot.control.mpc.rti import QP_SOLVERS
from dropfoot.model.parameters import GAIT, MPC, make_params
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import PAM_WORKING_KPA, cycle_metrics, horizon_cost
from dropfoot.sim.mpc_loop import sampled_closed_loop

PERIOD = 0.025
DEADLINE = 0.015


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} cores"


def _summary(times_s: list[float]) -> str:
    ms = np.asarray(times_s) * 1e3
    return (f"median {np.median(ms):7.2f} ms  p99 {np.percentile(ms, 99):7.2f} ms  "
            f"max {ms.max():7.2f} ms")


# ------------------------------------------------------------------------------------ do-mpc
class DoMpcTwin:
    """do-mpc on the OCP of one :class:`MpcController`: same model, cost, bounds."""

    def __init__(self, controller: MpcController) -> None:
        import casadi as ca
        import do_mpc

        c, horizon = controller.ctrl, controller.horizon
        self.controller = controller
        self.data: dict[str, np.ndarray] | None = None
        m = horizon.substeps
        model = do_mpc.model.Model("discrete")
        x = model.set_variable("_x", "x", (ocp.N_X, 1))
        u = model.set_variable("_u", "u", (ocp.N_U, 1))
        table = model.set_variable("_tvp", "table", (len(ocp.STEP_ROWS) * m, 1))
        theta_ref = model.set_variable("_tvp", "theta_ref")
        swing = model.set_variable("_tvp", "swing")
        interval = ocp.interval_function(m)
        x_next = interval(x, u, ca.reshape(table, len(ocp.STEP_ROWS), m), controller.p)[0]
        model.set_rhs("x", x_next)
        model.setup()
        # the cost over the model's own symbols (do-mpc builds its functions from them)
        x, u = model.x["x"], model.u["u"]
        theta_ref, swing = model.tvp["theta_ref"], model.tvp["swing"]
        w = controller.rti.weights
        deg = 180.0 / np.pi
        node = (swing * (deg * (theta_ref - x[ocp.THETA])) ** 2
                + w.w1 * (1.0 - x[ocp.FITNESS]) ** 2
                + w.w2 * ((x[ocp.PRESSURE] - w.p_atm) / 1e3) ** 2)
        mpc = do_mpc.controller.MPC(model)
        mpc.settings.n_horizon = horizon.samples
        mpc.settings.t_step = horizon.period
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                                    "ipopt.max_iter": 200}
        reg = (w.reg_pulse * (u[ocp.PULSE] / w.u_max) ** 2
               + w.reg_valve * (u[ocp.INFLATE] ** 2 + u[ocp.EXHAUST] ** 2))
        terminal = node + (w.fatigue_terminal * (1.0 - x[ocp.FITNESS])
                           + w.fatigue_to_go * (1.0 - x[ocp.FITNESS]) ** 2) / horizon.period
        mpc.set_objective(lterm=horizon.period * (node + reg),
                          mterm=horizon.period * terminal)
        mpc.bounds["lower", "_u", "u"] = np.zeros(ocp.N_U)
        mpc.bounds["upper", "_u", "u"] = np.array([c.u_max, 1.0, 1.0])
        mpc.set_nl_cons("valves", u[ocp.INFLATE] + u[ocp.EXHAUST], ub=1.0)
        template = mpc.get_tvp_template()

        def tvp(_t: float) -> Any:
            d = self.data
            if d is None:  # do-mpc's own check at set_tvp_fun, before any tick
                return template
            for k in range(horizon.samples + 1):
                j = min(k, horizon.samples - 1)  # node N: the last interval's table
                template["_tvp", k, "table"] = d["tables"][:, j * m:(j + 1) * m].ravel(
                    order="F")
                template["_tvp", k, "theta_ref"] = d["theta_ref_k"][k]
                template["_tvp", k, "swing"] = d["swing_k"][k]
            return template

        mpc.set_tvp_fun(tvp)
        mpc.setup()
        self.mpc, self.started = mpc, False
        self.times: list[float] = []
        self.gaps: list[float] = []
        self.iterations: list[int] = []
        self.failures = 0

    def step(self, x_hat: np.ndarray, cycle_time: float, applied: np.ndarray) -> None:
        """Solve the tick ``(x_hat, cycle_time)`` and record the time and the command gap."""
        ctl = self.controller
        data = ocp.horizon_tables(ctl.horizon, cycle_time, ctl.gait, ctl.ctrl)
        node0 = ocp.horizon_tables(ctl.horizon, round(cycle_time - PERIOD, 9) % ctl.gait.
                                   cycle_period, ctl.gait, ctl.ctrl)
        data["theta_ref_k"] = node0["theta_ref"]  # nodes 0..N: t_k + j T, j = 0..N
        data["theta_ref_k"] = np.append(data["theta_ref_k"], data["theta_ref"][-1])
        data["swing_k"] = np.append(node0["swing"], data["swing"][-1])
        self.data = data
        x0 = np.asarray(x_hat, float).reshape(-1, 1)
        if not self.started:
            self.mpc.x0 = x0
            self.mpc.set_initial_guess()
            self.started = True
        start = time.perf_counter()
        u = np.asarray(self.mpc.make_step(x0)).ravel()
        self.times.append(time.perf_counter() - start)
        stats = self.mpc.solver_stats
        self.iterations.append(int(stats.get("iter_count", 0)))
        self.failures += not stats.get("success", False)
        self.gaps.append(float(np.abs((u - applied) / ocp.U_SCALE).max()))


def _with_twin(controller: MpcController, twin: DoMpcTwin | None, ticks: int):
    """The controller's sample function, also stepping do-mpc on the estimate of each of the
    first ``ticks`` ticks (IPOPT to convergence is far slower than one RTI tick)."""
    if twin is None:
        return controller.sample

    def sample(theta: float, theta_dot: float, cycle_time: float, pressure: float):
        out = controller.sample(theta, theta_dot, cycle_time, pressure)
        if len(twin.times) < ticks:
            twin.step(np.array(out.x_hat), cycle_time,
                      np.array([out.pulse_width, out.valve_inflate, out.valve_exhaust]))
        return out

    return sample


def solve_times(horizons: list[int], ticks: int, qp_solver: str, dompc_ticks: int) -> None:
    """Solve-time statistics of each horizon over ``ticks`` ticks of the closed loop, and
    do-mpc's on the same ticks when it is installed."""
    cycles = ticks * PERIOD / make_params(GAIT).cycle_period
    has_dompc = importlib.util.find_spec("do_mpc") is not None
    print(f"# solve times, {ticks} ticks each ({cycles:.1f} gait cycles), QP solver "
          f"{qp_solver}, {_load()}")
    if not has_dompc:
        print("do-mpc: not installed, side-by-side comparison skipped (pip install "
              "'dropfoot[bench]' in a separate environment to run it)")
    for n in horizons:
        controller = MpcController({"horizon": n * PERIOD,
                                    "qp_solver": float(QP_SOLVERS.index(qp_solver))})
        twin = DoMpcTwin(controller) if has_dompc else None
        sampled_closed_loop(_with_twin(controller, twin, dompc_ticks), cycles)
        stats = controller.rti.stats
        late = sum(t > DEADLINE for t in stats.solve_times)
        print(f"N = {n:3d} (t_m = {n * PERIOD:.3f} s, {controller.engine}): RTI "
              f"{_summary(stats.solve_times)}  QP iterations median "
              f"{np.median(stats.iterations):.0f} max {max(stats.iterations)}  "
              f"past 15 ms {late}  failed QPs {stats.failures}/{stats.ticks}")
        if twin is not None:
            same = stats.solve_times[:len(twin.times)]  # the RTI on the very same ticks
            ratio = np.median(twin.times) / np.median(same)
            gaps = np.asarray(twin.gaps)
            print(f"           do-mpc (IPOPT, first {len(twin.times)} ticks): "
                  f"{_summary(twin.times)}  IPOPT iterations median "
                  f"{np.median(twin.iterations):.0f} max {max(twin.iterations)}  failed "
                  f"{twin.failures}  past 15 ms {int(np.sum(np.asarray(twin.times) > DEADLINE))}")
            print(f"           RTI on those ticks: {_summary(same)}  median ratio do-mpc/RTI "
                  f"{ratio:.0f}  RTI command's gap to do-mpc's (per command scale: 100 us, "
                  f"duty) median {np.median(gaps):.3f} p95 {np.percentile(gaps, 95):.3f}")
    print(f"# end of solve times, {_load()}")


# ------------------------------------------------------------------------------- closed loop
ACTIVE_DUTY = 1e-3
"""An inflate duty above this counts as inflating (the QP's round-off is far below it)."""
DEFAULT_NAMES = {"default": "physiological"}
"""``--params default`` is the built-in set every run starts from."""


def _parameter_set(spec: str):
    from dropfoot.system.parameter_files import load_parameter_set

    return load_parameter_set(DEFAULT_NAMES.get(spec, spec))


def actuator_use(table, u_threshold: float) -> dict[str, float | bool]:
    """How much of swing each actuator worked: the fraction of swing samples with a pulse
    above the recruitment threshold (below it the pulse does nothing), with the inflate valve
    open, the peak gauge pressure in swing [kPa], and whether both were used (a pulse above
    the threshold, the inflate valve open and the pressure past
    :data:`~dropfoot.sim.metrics.PAM_WORKING_KPA`, each somewhere in swing)."""
    swing = table["gait.in_swing"].to_numpy() > 0.5
    stim = float(np.mean(table["controller.pulse_width"].to_numpy()[swing] > u_threshold))
    inflate = float(np.mean(table["controller.valve_inflate"].to_numpy()[swing] > ACTIVE_DUTY))
    peak = float(table["pam_valve.pressure"].to_numpy()[swing].max()) / 1e3
    return {"stim_swing": stim, "inflate_swing": inflate, "peak_swing_kPa": peak,
            "both": stim > 0.0 and inflate > 0.0 and peak > PAM_WORKING_KPA}


def _row(name: str, cycles, table, u_threshold: float, failures: str = "-",
         wall: float | None = None) -> dict[str, Any]:
    cost = horizon_cost(cycles)
    return {"controller": name, "J": cost["J"], "tracking": cost["J_tracking"],
            "fatigue": cost["J_fatigue"], "pressure": cost["J_pressure"],
            "accuracy": float(cycles.accuracy.mean()),
            "final_fatigue": float(cycles.fatigue.iloc[-1]),
            **actuator_use(table, u_threshold), "failed_qps": failures,
            "wall_s": wall}


def _print_rows(rows: list[dict[str, Any]], label: str = "") -> None:
    print(f"{label:>8} {'controller':34} {'mean J':>8} {'track':>7} {'fatigue':>8} "
          f"{'press':>7} {'acc %':>6} {'fat_end':>7} {'stim%sw':>7} {'infl%sw':>7} "
          f"{'p_sw kPa':>8} both  failed QPs  wall s")
    for r in rows:
        wall = "" if r["wall_s"] is None else f"{r['wall_s']:.1f}"
        print(f"{label:>8} {r['controller']:34} {r['J']:8.2f} {r['tracking']:7.2f} "
              f"{r['fatigue']:8.2f} {r['pressure']:7.2f} {r['accuracy']:6.1f} "
              f"{r['final_fatigue']:7.4f} {100 * r['stim_swing']:7.1f} "
              f"{100 * r['inflate_swing']:7.1f} {r['peak_swing_kPa']:8.1f} "
              f"{'yes' if r['both'] else 'no ':4} {r['failed_qps']:>11}  {wall}")


def _optimised_pids(params, cycles: int, budget: tuple[int, int]) -> dict[str, Any]:
    """The study's tuning on ``params`` (:func:`dropfoot.studies.study.obtain_parameters`:
    FES and PAM first, the hybrid from Table 3 and from their optima) over the same cycles."""
    from dropfoot.studies.study import obtain_parameters

    start = time.perf_counter()
    settings = obtain_parameters(("fes", "pam", "hybrid"), optimize_cycles=cycles,
                                 popsize=budget[0], maxiter=budget[1], seed=1, params=params)
    for name, setting in settings.items():
        print(f"  {name} optimum on '{params.name}' (population {budget[0]}, {budget[1]} "
              f"generations, seed 1, {cycles} cycles): "
              f"{ {k: round(v, 6) for k, v in setting.parameters.items()} }, J "
              f"{setting.J_tuning:.2f} (compiled engine), {setting.evaluations:.0f} evaluations")
    print(f"  tuning wall {time.perf_counter() - start:.1f} s")
    return settings


def _pid_run(scenario, engine: str):
    """The PID run of a scenario and its per-cycle metrics: on the reference plant (as the
    MPC) or the compiled closed loop (the cohort's engine for the PID rows)."""
    from dropfoot.sim.compiled import run_compiled

    if engine == "compiled":
        result = run_compiled(scenario)
    else:
        result = reference_closed_loop(scenario.controller, scenario.cycles,
                                       plant=scenario.plant(),
                                       gait=scenario.component("gait") or None,
                                       controller_params=scenario.component("controller"))
    table = reference_table(result)
    return cycle_metrics(table, scenario.gait), table


def _variant_label(variant: dict[str, float]) -> str:
    """``w_fatigue_to_go=0`` or ``defaults``: how a row names its MPC variant."""
    return ",".join(f"{k}={v:g}" for k, v in variant.items()) or "defaults"


def _parse_variant(text: str) -> dict[str, float]:
    """``"name=value,name=value"`` (``""`` or ``defaults``: none) -> overrides."""
    if text in ("", "defaults"):
        return {}
    out = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"expected name=value, got {item!r}")
        out[name.strip()] = float(value)
    return out


def _mpc_runs(scenario, variants: list[dict[str, float]]
              ) -> list[tuple[str, dict[str, Any]]]:
    """The MPC on the scenario's patient (its prediction model the same patient), once per
    variant of its parameters (:func:`dropfoot.studies.mpc_runs.run_mpc_task`)."""
    from dropfoot.studies.mpc_runs import MpcTask, run_mpc_task

    runs = []
    for variant in variants:
        w = _variant_label(variant)
        run = run_mpc_task(MpcTask.from_scenario(scenario, variant))
        times = run["solve_times"]
        print(f"  MPC {w}: {run['substeps']} RK4 steps per sample, tick "
              f"{_summary(times)}, past 15 ms {sum(t > DEADLINE for t in times)}/{len(times)}, "
              f"wall {run['wall_time_s']:.1f} s")
        runs.append((w, run))
    return runs


def _first_lasting_loss(mpc_j: np.ndarray, pid_j: np.ndarray) -> int | None:
    """The first cycle from which the MPC's J stays above the PID's to the end (None: never)."""
    worse = mpc_j > pid_j
    if not worse[-1]:
        return None
    k = len(worse) - 1
    while k > 0 and worse[k - 1]:
        k -= 1
    return k


def _per_cycle(runs: list[tuple[str, Any]], pid) -> None:
    header = "cycle " + "".join(f"| J_mpc({w}) acc fatigue " for w, _ in runs)
    print(header + "| J_pid  acc_pid fatigue_pid")
    cycles = len(pid)
    step = max(1, cycles // 12)
    for k in list(range(0, cycles, step)) + ([cycles - 1] if (cycles - 1) % step else []):
        row = "".join(f"| {m.J.iloc[k]:9.2f} {m.accuracy.iloc[k]:5.1f} {m.fatigue.iloc[k]:.4f} "
                      for _, m in runs)
        b = pid.iloc[k]
        print(f"{k:5d} {row}| {b.J:6.2f} {b.accuracy:5.1f} {b.fatigue:.4f}")
    for w, m in runs:
        loss = _first_lasting_loss(m.J.to_numpy(), pid.J.to_numpy())
        print(f"MPC ({w}): cycles with J above the PID's {int((m.J > pid.J).sum())} of "
              f"{cycles}, above it for good from cycle {loss}")


def closed_loop_set(spec: str, cycles: int, variants: list[dict[str, float]],
                    budget: tuple[int, int]) -> dict[str, Any]:
    """One parameter set: the PID hybrid tuned on it over ``cycles`` (the study's tuning),
    both on the reference plant, against the MPC whose prediction model is the same set."""
    from dropfoot.system.scenario import Scenario

    params = _parameter_set(spec).without_controller()
    print(f"# closed loop, {cycles} cycles, parameter set '{params.name}' "
          f"({params.source}), reference plant, {_load()}")
    settings = _optimised_pids(params, cycles, budget)
    pid_scenario = Scenario("hybrid", {"controller": settings["hybrid"].parameters}, cycles,
                            params)
    start = time.perf_counter()
    pid, pid_table = _pid_run(pid_scenario, "reference")
    u_threshold = make_params_muscle(pid_scenario).u_threshold
    rows = [_row("PID hybrid (optimised)", pid, pid_table, u_threshold,
                 wall=time.perf_counter() - start)]
    runs = []
    for w, run in _mpc_runs(Scenario("none", {}, cycles, params), variants):
        rows.append(_row(f"MPC, {w}", run["cycles"], run["table"],
                         u_threshold, f"{run['failures']}/{run['ticks']}", run["wall_time_s"]))
        runs.append((w, run["cycles"]))
    _per_cycle(runs, pid)
    _print_rows(rows)
    print(f"# end of closed loop on '{params.name}', {_load()}")
    return {"params": params, "settings": settings, "rows": rows}


def make_params_muscle(scenario) -> Any:
    """The muscle parameters of a scenario (its set and overrides)."""
    from dropfoot.model.parameters import MUSCLE

    return make_params(MUSCLE, scenario.component("muscle"))


def closed_loop_cohort(n: int, seed: int, cycles: int, variants: list[dict[str, float]],
                       base_spec: str, base_settings: dict[str, Any] | None,
                       budget: tuple[int, int], base_budget: tuple[int, int]) -> None:
    """The cohort of ``dropfoot cohort`` (its patients, drawn by
    :func:`dropfoot.studies.population.sample_cohort`, on ``base_spec``): per patient the MPC
    (reference plant, its model the patient) against the PID hybrid with the base set's
    optimum for every patient (the cohort's ``--gains`` way) and re-tuned on the patient
    (``budget``, started from Table 3 and the base set's FES, PAM and hybrid optima). The PID
    rows run on the compiled closed loop, the cohort's engine."""
    from dropfoot.studies.population import DISTRIBUTIONS, patient_overrides, sample_cohort
    from dropfoot.studies.study import paper_parameters
    from dropfoot.studies.tuning import cycle_period_of, hybrid_starts, optimize, pid_form_of
    from dropfoot.system.scenario import Scenario

    base = _parameter_set(base_spec).without_controller()
    print(f"# cohort, {n} patients (seed {seed}) on '{base.name}', {cycles} cycles, {_load()}")
    if base_settings is None:
        base_settings = _optimised_pids(base, cycles, base_budget)
    tuned = {k: dict(v.parameters) for k, v in base_settings.items()}
    form = pid_form_of("hybrid", tuned["hybrid"])
    starts = [paper_parameters("hybrid"), tuned["hybrid"],
              *hybrid_starts(tuned["fes"], tuned["pam"], cycle_period_of(base), form)]
    patients = sample_cohort(n, seed)
    names = [d.name for d in DISTRIBUTIONS]
    every = []
    for _, row in patients.iterrows():
        i = int(row["patient"])
        plant = patient_overrides({k: float(row[k]) for k in names})
        start = time.perf_counter()
        own = optimize("hybrid", cycles, starts=starts, popsize=budget[0], maxiter=budget[1],
                       seed=1, params=base.with_values(plant, f"cohort patient {i}, seed {seed}",
                                                       name=f"{base.name}+patient{i}"))
        wall = time.perf_counter() - start
        rows = []
        for label, gains in (("PID hybrid, base-set optimum", tuned["hybrid"]),
                             ("PID hybrid, re-tuned on patient", own.parameters)):
            scenario = Scenario("hybrid", {**plant, "controller": gains}, cycles, base)
            t0 = time.perf_counter()
            metrics, table = _pid_run(scenario, "compiled")
            rows.append(_row(label, metrics, table, make_params_muscle(scenario).u_threshold,
                             wall=time.perf_counter() - t0))
        print(f"patient {i}: {', '.join(f'{k} {float(row[k]):.4g}' for k in names)}; "
              f"re-tuned hybrid {({k: round(v, 5) for k, v in own.parameters.items()})} "
              f"({own.evaluations} evaluations, {wall:.1f} s)")
        scenario = Scenario("none", dict(plant), cycles, base)
        u_threshold = make_params_muscle(scenario).u_threshold
        for w, run in _mpc_runs(scenario, variants):
            rows.append(_row(f"MPC, {w}", run["cycles"], run["table"],
                             u_threshold, f"{run['failures']}/{run['ticks']}",
                             run["wall_time_s"]))
        _print_rows(rows, f"p{i}")
        every += [{**r, "patient": i} for r in rows]
    print("cohort summary: per controller, mean J over the patients (min, max), patients with "
          "J below the re-tuned PID's, patients using both actuators, failed QPs")
    import pandas as pd

    table = pd.DataFrame(every)
    retuned = table[table.controller == "PID hybrid, re-tuned on patient"].set_index("patient").J
    for name, part in table.groupby("controller", sort=False):
        part = part.set_index("patient")
        below = int((part.J < retuned.loc[part.index]).sum())
        fails = part.failed_qps.tolist() if name.startswith("MPC") else "-"
        print(f"  {name:34} J {part.J.mean():8.2f} ({part.J.min():.2f}, {part.J.max():.2f})  "
              f"accuracy {part.accuracy.mean():5.1f} %  final fatigue "
              f"{part.final_fatigue.mean():.4f}  below re-tuned PID {below}/{len(part)}  "
              f"both actuators {int(part.both.sum())}/{len(part)}  failed QPs {fails}")
    print(f"# end of cohort, {_load()}")


def main(argv: list[str] | None = None) -> int:
    from dropfoot.studies.search_defaults import STUDY_MAXITER, STUDY_POPSIZE

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--dompc-ticks", type=int, default=200,
                        help="ticks do-mpc solves beside the RTI (the first of each run)")
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--qp-solver", choices=QP_SOLVERS, default=None,
                        help="the solve times' QP solver (default: the MPC's default)")
    parser.add_argument("--mpc", type=_parse_variant, action="append", metavar="NAME=V,...",
                        help="an MPC variant of the closed loop (repeatable; 'defaults': "
                             "none); default: w_fatigue_to_go=0 and defaults")
    parser.add_argument("--params", action="append", metavar="NAME|FILE",
                        help="a parameter set of the closed loop (repeatable): default "
                             "(= physiological), paper-fit or an .ssv file; default: default")
    parser.add_argument("--pid-budget", type=int, nargs=2, metavar=("POP", "GEN"),
                        default=[STUDY_POPSIZE, STUDY_MAXITER],
                        help="the PID tuning on each set (the study's by default)")
    parser.add_argument("--cohort", type=int, default=0, metavar="N",
                        help="also N patients of the virtual cohort (dropfoot cohort's)")
    parser.add_argument("--cohort-seed", type=int, default=1)
    parser.add_argument("--cohort-params", default="default", metavar="NAME|FILE",
                        help="the set the cohort's patients start from (default: default)")
    parser.add_argument("--cohort-budget", type=int, nargs=2, metavar=("POP", "GEN"),
                        default=[4, 2], help="the hybrid's re-tuning on each patient")
    parser.add_argument("--skip-times", action="store_true")
    parser.add_argument("--skip-loop", action="store_true")
    args = parser.parse_args(argv)
    for name in ("cycles", "cohort_seed"):
        if getattr(args, name) < (1 if name == "cycles" else 0):
            parser.error(f"--{name.replace('_', '-')} must be positive")
    if args.cohort < 0 or min(args.pid_budget + args.cohort_budget) < 1:
        parser.error("--cohort must be >= 0 and each budget >= 1")
    sets = args.params or ["default"]
    variants = args.mpc or [{"w_fatigue_to_go": 0.0}, {}]

    try:
        for variant in variants:
            make_params(MPC, variant)  # a bad name or value fails now
    except ValueError as exc:
        parser.error(str(exc))
    from dropfoot.errors import ParameterSetError

    try:
        for spec in sets + ([args.cohort_params] if args.cohort else []):
            _parameter_set(spec)  # a bad name or file fails now, not after an hour
    except ParameterSetError as exc:
        parser.error(str(exc))
    print(f"# {' '.join(sys.argv)}  ({time.strftime('%Y-%m-%d %H:%M:%S')})")
    if not args.skip_times:
        default = QP_SOLVERS[int(make_params(MPC).qp_solver)]
        solve_times(args.horizons, args.ticks, args.qp_solver or default, args.dompc_ticks)
    if not args.skip_loop:
        done = {}
        for spec in sets:
            out = closed_loop_set(spec, args.cycles, variants, tuple(args.pid_budget))
            done[out["params"].name] = out["settings"]
        if args.cohort:
            base = _parameter_set(args.cohort_params).name
            closed_loop_cohort(args.cohort, args.cohort_seed, args.cycles, variants,
                               args.cohort_params, done.get(base), tuple(args.cohort_budget),
                               tuple(args.pid_budget))
    return 0


if __name__ == "__main__":
    sys.exit(main())
