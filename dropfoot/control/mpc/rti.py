"""Real-time iteration (Diehl et al. 2005): one Gauss-Newton SQP step of the OCP per sample.

Per tick, deterministic work: shift the previous plan one sample (warm start: the last
command repeated, the last state propagated), evaluate the model, its Jacobians and the QP's
data in one call (:func:`~dropfoot.control.mpc.ocp.qp_data_function`, compiled C when a
compiler is there; its outputs go to the QP as casadi DMs, never through numpy), and solve it
with a QP solver bundled in casadi under an iteration cap: hpipm (the default, an interior
point method on the OCP's stage structure: the QP's rows are ordered stage by stage for it),
qrqp (dense active set, warm-started from the shifted multipliers) or osqp. The full step is
taken (no line search).

Deadline: when ``realtime`` is on, the whole of a tick's long work (the model and its Jacobians
along the plan, the QP's data, the QP) runs in a worker thread (casadi releases the GIL while
it evaluates), and the caller waits at most until ``deadline`` after the sample began (the
estimate included). The shifted previous plan is applied and the overrun counted when the
deadline had passed before the work began, when the worker is still running at the deadline
(abandoned: its late result discarded, the thread left to finish; it skips its QP if the
deadline passed before it), or when an abandoned tick still holds the model functions and the
solver. The host is never held past the deadline. An answer is used only if the solver says
it succeeded and it meets every bound and row (:data:`FEASIBILITY_TOL`). A warm-started qrqp
QP without one is solved once more from zero multipliers (``cold_restarts``: the shifted
multipliers' guess of the active set can lead qrqp into a singular step, or to a "success"
that breaks a bound), and if that fails too the shifted plan is applied (``failures``). Without
``realtime`` the work runs in the caller's thread and every solve runs to its iteration cap:
the same numbers on every run.
"""
from __future__ import annotations

import math
import threading
import time
import warnings
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import casadi as ca
import numpy as np

from dropfoot.control.mpc.compiled import compiled_function
from dropfoot.control.mpc.ocp import (
    EXHAUST,
    INFLATE,
    N_U,
    N_X,
    PULSE,
    CostWeights,
    Horizon,
    QpLayout,
    interval_function,
    qp_data_function,
    weight_vector,
)

__all__ = ["RtiSettings", "RtiStats", "RtiSolver", "QP_SOLVERS", "FALLBACK_QP_SOLVER",
           "FEASIBILITY_TOL", "available_qp_solver", "constraint_violation", "clip_commands",
           "clip_plan"]

QP_SOLVERS = ("qrqp", "osqp", "hpipm")
"""QP solvers by the ``qp_solver`` option's value (0, 1, 2)."""
FALLBACK_QP_SOLVER = "qrqp"
"""The solver of a casadi build without the one asked for (qrqp is casadi's own code, in
every build)."""
WARM_STARTED = ("qrqp",)
"""The solvers whose start is the shifted multipliers' active set (a failure is retried cold)."""


@dataclass(frozen=True)
class RtiSettings:
    """Budget of one tick."""

    max_qp_iter: int = 100
    qp_solver: str = "hpipm"
    deadline: float = 0.015
    realtime: bool = False
    pulse_probe: float = 0.0
    """Pulse width [us] at which the pulse's column of ``B`` is taken where the plan has less
    (see :func:`~dropfoot.control.mpc.ocp.qp_data_function`); 0: at the plan."""
    state_bounds: tuple[tuple[float, ...], tuple[float, ...]] = (
        (0.0, -np.inf, 0.0, 0.0, -np.inf, -np.inf), (1.0, np.inf, 1.0, np.inf, np.inf, np.inf))
    """Lower and upper bounds of the planned states (see :meth:`RtiSolver._projected`)."""


@dataclass
class RtiStats:
    """What the solver did: ticks, overruns, failures, and each tick's solve time [s] and QP
    iterations (kept for the benchmark; a list of floats, cheap)."""

    ticks: int = 0
    overruns: int = 0
    failures: int = 0
    cold_restarts: int = 0
    """Ticks whose warm-started QP failed and was solved again from zero multipliers."""
    solve_times: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    last_time: float = 0.0
    last_status: str = ""


def clip_commands(u: np.ndarray, u_max: float) -> np.ndarray:
    """Commands forced onto constraints (18) and the valve rule: pulse width in ``[0,
    u_max]``, duties in [0, 1], ``inflate + exhaust <= 1`` (both scaled down if not). The QP
    meets them to its tolerance; this removes its round-off before anything is applied.
    :func:`clip_plan` of a one-interval plan."""
    return clip_plan(np.asarray(u, dtype=float)[None, :], np.array([u_max]))[0]


def clip_plan(u: np.ndarray, u_max: np.ndarray) -> np.ndarray:
    """:func:`clip_commands`' rule on every interval of a plan ``(N, n_u)`` at once, with the
    pulse bound ``u_max[k]`` of each interval."""
    out = np.array(u, dtype=float)
    out[:, PULSE] = np.minimum(np.maximum(out[:, PULSE], 0.0), u_max)
    out[:, INFLATE:] = np.clip(out[:, INFLATE:], 0.0, 1.0)
    total = out[:, INFLATE] + out[:, EXHAUST]
    over = total > 1.0
    out[over, INFLATE] /= total[over]
    out[over, EXHAUST] = 1.0 - out[over, INFLATE]
    return out


FEASIBILITY_TOL = 1e-6
"""Largest violation of a bound or row (in the QP's scaled variables) of an answer the RTI
uses. qrqp from the shifted multipliers has returned "success" with a duty bound broken by
3.5 (tests/control/test_mpc.py); such an answer counts as failed (and is solved again cold)."""


def constraint_violation(dz: Any, qp_args: dict[str, Any]) -> float:
    """Largest violation of the bounds and rows of the QP ``qp_args`` at ``dz`` (scaled; NaN
    when ``dz`` is not finite). Computed on casadi's DMs, the QP's own data."""
    dz = ca.DM(dz)
    if not dz.is_regular():
        return math.nan
    lbx, ubx, lba, uba = (ca.DM(qp_args[k]) for k in ("lbx", "ubx", "lba", "uba"))
    rows = ca.mtimes(ca.DM(qp_args["a"]), dz)
    return float(ca.mmax(ca.vertcat(lbx - dz, dz - ubx, lba - rows, rows - uba, 0.0)))


def available_qp_solver(name: str) -> str:
    """``name`` if this casadi build has its plugin, else :data:`FALLBACK_QP_SOLVER`."""
    try:
        return name if ca.has_conic(name) else FALLBACK_QP_SOLVER
    except RuntimeError:  # a plugin that fails to load
        return FALLBACK_QP_SOLVER


def _qp_options(name: str, max_iter: int) -> dict[str, Any]:
    if name == "qrqp":
        return {"max_iter": max_iter, "print_iter": False, "print_header": False,
                "print_info": False, "error_on_fail": False, "print_time": False}
    if name == "osqp":
        return {"osqp": {"max_iter": max_iter, "verbose": False, "polish": True,
                         "eps_abs": 1e-6, "eps_rel": 1e-6},
                "warm_start_primal": True, "warm_start_dual": True,
                "error_on_fail": False, "print_time": False}
    if name == "hpipm":
        # hpipm's own option names. "balance" rather than "speed": in speed mode the QPs of a
        # patient standing still (the cycle time held at heel strike) took 40-100 iterations
        # (10-15 ms) against 9-10. Residual tolerances: stationarity and complementarity at
        # 1e-6 (the QP is scaled to order one), equalities and inequalities at 1e-8.
        return {"hpipm": {"iter_max": max_iter, "mode": "balance", "res_g_max": 1e-6,
                          "res_b_max": 1e-8, "res_d_max": 1e-8, "res_m_max": 1e-6},
                "error_on_fail": False, "print_time": False}
    raise ValueError(f"qp_solver must be one of {', '.join(QP_SOLVERS)}, got {name!r}")


@dataclass
class _Outcome:
    """What the work of one tick (:meth:`RtiSolver._work`) produced: the plan it linearised
    at (the shifted one, or a first plan) and its multipliers, the QP's result (None: fall
    back to that plan), the QP's status and iterations, the failures met, whether the
    deadline passed before the QP (real time), and whether the QP was solved again cold."""

    plan: tuple[np.ndarray, np.ndarray]
    lam_g: np.ndarray
    lam_x: np.ndarray
    result: dict[str, Any] | None
    status: str
    iterations: int
    failures: int
    late: bool = False
    cold_restarts: int = 0


class RtiSolver:
    """The RTI solver of one horizon.

    Parameters
    ----------
    horizon
        Discretisation (:class:`~dropfoot.control.mpc.ocp.Horizon`).
    p
        Plant and contact parameter vector (:func:`~dropfoot.model.codegen.parameter_vector`).
    weights
        Cost weights.
    settings
        Iteration cap, QP solver, deadline.
    compiled
        Use the compiled QP-data function when a C compiler is there (else, or False,
        casadi's evaluator: the same numbers).
    """

    def __init__(self, horizon: Horizon, p: np.ndarray, weights: CostWeights,
                 settings: RtiSettings = RtiSettings(), compiled: bool = True) -> None:
        self.horizon, self.p, self.weights, self.settings = horizon, np.asarray(p), weights, \
            settings
        self.layout = QpLayout(horizon)
        self.qp_data, self.engine = compiled_function(
            qp_data_function(horizon, settings.pulse_probe), compiled)
        self._weights = weight_vector(weights)
        self.interval, _ = compiled_function(interval_function(horizon.substeps), compiled)
        solver = available_qp_solver(settings.qp_solver)
        if solver != settings.qp_solver:
            warnings.warn(f"the casadi build has no {settings.qp_solver} plugin: the MPC's QPs "
                          f"are solved by {solver}", RuntimeWarning, stacklevel=2)
            settings = self.settings = replace(settings, qp_solver=solver)
        self.qp = ca.conic("dropfoot_mpc_qp", settings.qp_solver,
                           {"h": self.layout.h_sparsity, "a": self.layout.a_sparsity},
                           _qp_options(settings.qp_solver, settings.max_qp_iter))
        self.stats = RtiStats()
        self.x_plan: np.ndarray | None = None
        self.u_plan: np.ndarray | None = None
        self.lam_g = np.zeros(self.layout.n_g)
        self.lam_x = np.zeros(self.layout.n_w)
        self._worker: threading.Thread | None = None
        self.work_hook: Callable[[], None] | None = None
        """Called where the tick's work begins, before the model evaluation (tests force a slow
        evaluation with it)."""
        self.qp_hook: Callable[[], None] | None = None
        """Called in the tick's work before each QP (tests force a slow solve with it)."""

    # -- plan ----------------------------------------------------------------------------------
    def initialise(self, x0: np.ndarray, data: dict[str, np.ndarray]) -> None:
        """A first plan (:meth:`_initial_plan`), the multipliers zero."""
        self.x_plan, self.u_plan = self._initial_plan(x0, data)
        self.lam_g[:] = 0.0
        self.lam_x[:] = 0.0

    def _initial_plan(self, x0: np.ndarray, data: dict[str, np.ndarray]
                      ) -> tuple[np.ndarray, np.ndarray]:
        """The PAM vented, no FES, the states simulated from ``x0``."""
        n = self.horizon.samples
        u = np.zeros((n, N_U))
        u[:, EXHAUST] = 1.0
        x = np.empty((n + 1, N_X))
        x[0] = x0
        m = self.horizon.substeps
        for k in range(n):
            nxt, _, _ = self.interval(x[k], u[k], data["tables"][:, k * m:(k + 1) * m], self.p)
            x[k + 1] = np.asarray(nxt).ravel()
        return x, u

    def shifted(self, data: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """The previous plan one sample on: the last command repeated, the last state
        propagated one interval with it (the warm start and the fallback of a tick)."""
        assert self.x_plan is not None and self.u_plan is not None
        x = np.vstack([self.x_plan[1:], self.x_plan[-1:]])
        u = np.vstack([self.u_plan[1:], self.u_plan[-1:]])
        u[:, PULSE] = np.minimum(u[:, PULSE], data["u_max"])
        return x, u

    def _shift_multipliers(self) -> None:
        block = N_X + N_U
        dyn, valve = self.layout.split_rows(self.lam_g)
        self.lam_g = self.layout.rows(np.vstack([dyn[1:], dyn[-1:]]),
                                      np.append(valve[1:], valve[-1]))
        self.lam_x = np.concatenate([self.lam_x[block:], self.lam_x[-block:]])[:self.layout.n_w]

    # -- one tick ------------------------------------------------------------------------------
    def step(self, x_hat: np.ndarray, data: dict[str, np.ndarray],
             start: float | None = None) -> np.ndarray:
        """One real-time iteration from the state estimate ``x_hat``; returns the command to
        apply now (clipped onto the constraints) and keeps the new plan.

        ``start`` is the :func:`time.perf_counter` instant the sample began (default: now),
        from which the deadline counts: the caller's own work (the estimate) is in it. The
        recorded solve time counts from this call."""
        entered = time.perf_counter()
        start = entered if start is None else start
        self.stats.ticks += 1
        if self.x_plan is None:
            plan = None  # the first plan is simulated inside the tick's work
        else:
            plan = self.shifted(data)
            self._shift_multipliers()
        outcome: _Outcome | None
        if not self.settings.realtime:
            outcome = self._work(x_hat, plan, self.lam_g, self.lam_x, data, start)
        else:
            outcome = self._timed(x_hat, plan, data, start)
        elapsed = time.perf_counter() - entered
        self.stats.solve_times.append(elapsed)
        self.stats.last_time = elapsed
        if outcome is None:  # overrun: the shifted plan as it is
            self._fall_back(x_hat, plan)
            return self._first_command(data)
        self.stats.failures += outcome.failures
        self.stats.cold_restarts += outcome.cold_restarts
        self.stats.iterations.append(outcome.iterations)
        self.stats.last_status = outcome.status
        if outcome.late:
            self.stats.overruns += 1
        if outcome.result is None:
            self.lam_g, self.lam_x = outcome.lam_g, outcome.lam_x
            self._fall_back(x_hat, outcome.plan)
        else:
            x_bar, u_bar = outcome.plan
            dx, du = self.layout.unpack(outcome.result["x"])
            # The QP meets the command bounds to its tolerance only: kept in the plan, that
            # round-off would reach the plant through the shifted fallback of an overrun.
            self.x_plan = self._projected(x_bar + dx)
            self.u_plan = clip_plan(u_bar + du, data["u_max"])
            self.lam_g = np.asarray(outcome.result["lam_a"]).ravel()
            self.lam_x = np.asarray(outcome.result["lam_x"]).ravel()
        return self._first_command(data)

    def _first_command(self, data: dict[str, np.ndarray]) -> np.ndarray:
        """The plan's first command, clipped; without a plan (a first tick that overran) the
        first plan's: the PAM vented, no FES."""
        if self.u_plan is None:
            return np.array([0.0, 0.0, 1.0])
        return clip_commands(self.u_plan[0], float(data["u_max"][0]))

    def _fall_back(self, x_hat: np.ndarray,
                   plan: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Keep ``plan`` (the shifted one) as the new plan, its first state the estimate."""
        if plan is None:
            self.x_plan = self.u_plan = None
            return
        self.x_plan, self.u_plan = plan
        self.x_plan[0] = x_hat

    def _timed(self, x_hat: np.ndarray, plan: tuple[np.ndarray, np.ndarray] | None,
               data: dict[str, np.ndarray], start: float) -> _Outcome | None:
        """The tick's work in a worker thread, waited for until the deadline (real time);
        None, the overrun counted, when the deadline passes first, when it had passed before
        the work began, or when an abandoned tick still holds the model functions and the
        solver."""
        if self._worker is not None and self._worker.is_alive():
            self._overrun("overrun (solver busy)")
            return None
        if self._time_left(start) <= 0.0:
            self._overrun("overrun (before the model evaluation)")
            return None
        box: dict[str, Any] = {}
        # the worker may outlive the tick: it gets copies of what the tick then goes on with
        lam_g, lam_x = self.lam_g.copy(), self.lam_x.copy()
        plan = None if plan is None else (plan[0].copy(), plan[1].copy())

        def work() -> None:
            try:
                box["out"] = self._work(x_hat, plan, lam_g, lam_x, data, start)
            except Exception as exc:  # re-raised by the tick, if it is still waiting
                box["error"] = exc

        worker = threading.Thread(target=work, daemon=True)
        worker.start()
        worker.join(max(0.0, self._time_left(start)))
        if worker.is_alive():
            self._worker = worker
            self._overrun("overrun")
            return None
        if "error" in box:
            raise box["error"]
        return box["out"]

    def _time_left(self, start: float) -> float:
        """Seconds left to the deadline of the sample that began at ``start``."""
        return self.settings.deadline - (time.perf_counter() - start)

    def _overrun(self, status: str) -> None:
        """Count an overrun whose tick solved no QP."""
        self.stats.overruns += 1
        self.stats.iterations.append(0)
        self.stats.last_status = status

    def _work(self, x_hat: np.ndarray, plan: tuple[np.ndarray, np.ndarray] | None,
              lam_g: np.ndarray, lam_x: np.ndarray, data: dict[str, np.ndarray],
              start: float) -> _Outcome:
        """The tick's long work: the model and its Jacobians along the plan, the QP's
        assembly and, unless the deadline (real time) has passed by then, the QP. It changes
        nothing of the solver's state (it may run in an abandoned thread)."""
        failures = 0
        if self.work_hook is not None:
            self.work_hook()
        if plan is None:
            plan, lam_g, lam_x = self._initial_plan(x_hat, data), 0.0 * lam_g, 0.0 * lam_x
        qp_args = self._qp_arguments(x_hat, *plan, data, lam_g, lam_x)
        if qp_args is None:  # the plan left the model's domain: start again from the estimate
            failures += 1
            plan, lam_g, lam_x = self._initial_plan(x_hat, data), 0.0 * lam_g, 0.0 * lam_x
            qp_args = self._qp_arguments(x_hat, *plan, data, lam_g, lam_x)
        if qp_args is None:
            raise RuntimeError("the MPC's prediction from the estimate is not finite")
        if self.settings.realtime and self._time_left(start) < 0.0:
            return _Outcome(plan, lam_g, lam_x, None, "overrun (before the QP)", 0, failures,
                            late=True)
        result, status, iterations, cold = self._solve_warm_then_cold(qp_args, start)
        if result is None:
            return _Outcome(plan, lam_g, lam_x, None, f"failed ({status})", iterations,
                            failures + 1, cold_restarts=cold)
        return _Outcome(plan, lam_g, lam_x, result, status, iterations, failures,
                        cold_restarts=cold)

    def _solve_warm_then_cold(self, qp_args: dict[str, Any], start: float
                              ) -> tuple[dict[str, Any] | None, str, int, int]:
        """The QP from the shifted multipliers, and if that fails, once more from none.

        The shifted multipliers guess the active set; qrqp can follow a wrong guess into a
        singular step ("Failed to calculate search direction") on a QP it solves from
        none. The cold solve is skipped when the QP was not warm-started (an interior-point
        solver, :data:`WARM_STARTED`, does not start from the multipliers) or (real time) the
        deadline has passed. Returns the result (None: failed), status, iterations of both
        solves and 1 if the cold solve ran."""
        result, status, iterations = self._solve(qp_args)
        warm = self.settings.qp_solver in WARM_STARTED and bool(
            np.any(qp_args["lam_a0"]) or np.any(qp_args["lam_x0"]))
        late = self.settings.realtime and self._time_left(start) < 0.0
        if result is not None or not warm or late:
            return result, status, iterations, 0
        cold = {**qp_args, "lam_a0": np.zeros_like(qp_args["lam_a0"]),
                "lam_x0": np.zeros_like(qp_args["lam_x0"])}
        result, status, more = self._solve(cold)
        return result, status, iterations + more, 1

    def _solve(self, qp_args: dict[str, Any]) -> tuple[dict[str, Any] | None, str, int]:
        """One QP: its result (None when it failed, is not finite or breaks a constraint),
        status, iterations."""
        if self.qp_hook is not None:
            self.qp_hook()
        result = self.qp(**qp_args)
        stats = self.qp.stats()
        iterations = int(stats.get("iter_count", stats.get("iter", 0)) or 0)
        status = str(stats.get("return_status", ""))
        if not stats.get("success", False):
            return None, status, iterations
        violation = constraint_violation(result["x"], qp_args)
        dz = np.asarray(result["x"]).ravel()
        if not violation <= FEASIBILITY_TOL:  # NaN included
            return None, f"{status}, but a constraint broken by {violation:.3g}", iterations
        return {**result, "x": dz}, status, iterations  # x as numpy, converted once

    def _projected(self, x: np.ndarray) -> np.ndarray:
        """The planned states clipped onto the model's invariant set (fitness in [f_min, 1],
        activation in [0, 1], pressure within the supply): a full Gauss-Newton step on the
        linearised model can overshoot it, and the model is not meant to be evaluated there."""
        low, high = self.settings.state_bounds
        return np.clip(x, low, high)

    def _qp_arguments(self, x_hat: np.ndarray, x_bar: np.ndarray, u_bar: np.ndarray,
                      data: dict[str, np.ndarray], lam_g: np.ndarray, lam_x: np.ndarray
                      ) -> dict[str, Any] | None:
        """The QP at the plan ``(x_bar, u_bar)`` with the initial state fixed to ``x_hat``,
        warm-started from the multipliers ``lam_g``, ``lam_x``; None when the model is not
        finite along the plan."""
        h, g, a, lba, uba, lbx, ubx, x0, model = self.qp_data(
            x_bar.T, u_bar.T, data["tables"], self.p, x_hat, data["theta_ref"], data["swing"],
            data["u_max"], self._weights)
        if not model.is_regular():   # a NaN or an infinity in the model along the plan
            return None
        return {"h": h, "g": g, "a": a, "lba": lba, "uba": uba, "lbx": lbx, "ubx": ubx,
                "x0": x0, "lam_a0": lam_g, "lam_x0": lam_x}
