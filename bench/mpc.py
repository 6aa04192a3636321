"""Benchmark: the MPC of eq. (19) (issue 13): solve times per horizon, do-mpc on the same OCP,
and closed-loop cost against the PID hybrid (not a test).

Usage::

    .venv/bin/python bench/mpc.py [--horizons 10 20 40] [--ticks 2000] [--dompc-ticks 200]
                                  [--cycles 60]
                                  [--qp-solver qrqp|osqp] [--terminal 0 1000]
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

Closed loop: ``--cycles`` cycles on the default patient, the same reference plant and cost: the
MPC (default, and with each ``--terminal`` weight of the terminal fatigue cost) against the
PID hybrid optimised here on the same cycles and cost (the study's search budget, population 40,
4 generations, seeded, from Table 3), per-cycle J, accuracy (eq. 23) and fatigue, their means,
and the first cycle from which the MPC's J stays above the PID's.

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
from dropfoot.model.parameters import GAIT, make_params
from dropfoot.sim.closed_loop import reference_closed_loop
from dropfoot.sim.evaluation import reference_table
from dropfoot.sim.metrics import cycle_metrics, horizon_cost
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
        self.controller, self.data = controller, None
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
        terminal = node + w.fatigue_terminal * (1.0 - x[ocp.FITNESS]) / horizon.period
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
                                    "qp_solver": 0.0 if qp_solver == "qrqp" else 1.0})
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
def _optimised_pid(cycles: int) -> dict[str, float]:
    from dropfoot.studies.search_defaults import STUDY_MAXITER, STUDY_POPSIZE
    from dropfoot.studies.study import paper_parameters
    from dropfoot.studies.tuning import optimize

    result = optimize("hybrid", cycles, popsize=STUDY_POPSIZE, maxiter=STUDY_MAXITER, seed=1,
                      starts=[paper_parameters("hybrid")])
    print(f"PID hybrid optimised over {cycles} cycles (population {STUDY_POPSIZE}, "
          f"{STUDY_MAXITER} generations, seed 1, from Table 3): "
          f"{ {k: round(v, 4) for k, v in result.parameters.items()} }, J {result.J:.2f} "
          f"(compiled engine)")
    return dict(result.parameters)


def _first_lasting_loss(mpc_j: np.ndarray, pid_j: np.ndarray) -> int | None:
    """The first cycle from which the MPC's J stays above the PID's to the end (None: never)."""
    worse = mpc_j > pid_j
    if not worse[-1]:
        return None
    k = len(worse) - 1
    while k > 0 and worse[k - 1]:
        k -= 1
    return k


def closed_loop(cycles: int, terminals: list[float]) -> None:
    """Per-cycle J, accuracy and fatigue of the MPC (each terminal fatigue weight) and of the
    PID hybrid optimised on the same cycles."""
    gait = make_params(GAIT)
    print(f"# closed loop, {cycles} cycles, default patient, reference plant, {_load()}")
    pid = cycle_metrics(reference_table(reference_closed_loop(
        "hybrid", cycles, controller_params=_optimised_pid(cycles))), gait)
    runs = {}
    for weight in terminals:
        start = time.perf_counter()
        controller = MpcController({"w_fatigue_terminal": weight})
        result, _ = sampled_closed_loop(controller.sample, cycles)
        runs[weight] = cycle_metrics(reference_table(result), gait)
        print(f"MPC w_fatigue_terminal = {weight:g}: wall {time.perf_counter() - start:.1f} s, "
              f"failed QPs {controller.rti.stats.failures}/{controller.rti.stats.ticks}")
    header = "cycle " + "".join(f"| J_mpc({w:g}) acc fatigue " for w in terminals)
    print(header + "| J_pid  acc_pid fatigue_pid")
    step = max(1, cycles // 12)
    for k in list(range(0, cycles, step)) + ([cycles - 1] if (cycles - 1) % step else []):
        row = "".join(f"| {runs[w].J.iloc[k]:9.2f} {runs[w].accuracy.iloc[k]:5.1f} "
                      f"{runs[w].fatigue.iloc[k]:.4f} " for w in terminals)
        b = pid.iloc[k]
        print(f"{k:5d} {row}| {b.J:6.2f} {b.accuracy:5.1f} {b.fatigue:.4f}")
    for w in terminals:
        m = runs[w]
        loss = _first_lasting_loss(m.J.to_numpy(), pid.J.to_numpy())
        print(f"MPC ({w:g}): mean J {horizon_cost(m)['J']:.2f} (tracking "
              f"{m.J_tracking.mean():.2f}, fatigue {m.J_fatigue.mean():.2f}, pressure "
              f"{m.J_pressure.mean():.2f}), accuracy {m.accuracy.mean():.1f} %, final fatigue "
              f"{m.fatigue.iloc[-1]:.4f}, cycles above the PID {int((m.J > pid.J).sum())}, "
              f"above it for good from cycle {loss}")
    print(f"PID hybrid: mean J {horizon_cost(pid)['J']:.2f} (tracking "
          f"{pid.J_tracking.mean():.2f}, fatigue {pid.J_fatigue.mean():.2f}, pressure "
          f"{pid.J_pressure.mean():.2f}), accuracy {pid.accuracy.mean():.1f} %, final fatigue "
          f"{pid.fatigue.iloc[-1]:.4f}")
    print(f"# end of closed loop, {_load()}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--dompc-ticks", type=int, default=200,
                        help="ticks do-mpc solves beside the RTI (the first of each run)")
    parser.add_argument("--cycles", type=int, default=60)
    parser.add_argument("--qp-solver", choices=("qrqp", "osqp"), default="qrqp")
    parser.add_argument("--terminal", type=float, nargs="+", default=[0.0])
    parser.add_argument("--skip-times", action="store_true")
    parser.add_argument("--skip-loop", action="store_true")
    args = parser.parse_args(argv)
    print(f"# {' '.join(sys.argv)}  ({time.strftime('%Y-%m-%d %H:%M:%S')})")
    if not args.skip_times:
        solve_times(args.horizons, args.ticks, args.qp_solver, args.dompc_ticks)
    if not args.skip_loop:
        closed_loop(args.cycles, args.terminal)
    return 0


if __name__ == "__main__":
    sys.exit(main())
