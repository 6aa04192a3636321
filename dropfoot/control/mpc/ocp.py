"""The optimal control problem of eq. (19) over the plant's own equations, and its QP data.

Prediction model
    The coupled plant (:class:`dropfoot.model.plant.CoupledPlant`, six states
    :data:`~dropfoot.model.codegen.STATE_NAMES`: activation, its rate, fitness, absolute PAM
    pressure, ankle angle and velocity) with the ground contact inside, one shooting interval per
    control sample: ``substeps`` classic RK4 steps of
    :func:`dropfoot.model.codegen.step_function` (no equation is written here). Each step reads
    its row of a *step table* (:data:`~dropfoot.model.codegen.STEP_ROWS`: length, the contact
    reference at its start and its slope, the fraction of the step in stance), tabulated per tick
    from the cycle time by :func:`horizon_tables`: the gait is assumed periodic over the horizon.

Decision variables
    Multiple shooting, interleaved ``[x0, u0, x1, u1, ..., x_N]`` (the order of structure
    exploiting solvers such as hpipm), scaled by :data:`X_SCALE` and :data:`U_SCALE` so that
    Pa, us and rad meet in the QP as numbers of order one. The commands of interval ``k`` are
    held over it (the controller's zero-order hold): pulse width [us], inflate and exhaust duty.

Cost (eq. 19) on the shooting nodes ``t_k + j T`` (``j = 1..N``, the rectangle rule; node 0 is
    fixed by the estimate): ``(θ_ref - θ)²`` in degrees where the node is in swing, ``w1 (1 -
    fit)²``, ``w2 p²`` in kPa, each times the sample period, plus small regularisations of the
    commands (parameters ``reg_pulse``, ``reg_valve``). The cost is quadratic in the states, so
    its Gauss-Newton Hessian is exact: the only approximation of one real-time iteration is
    the linearised dynamics.

Terminal fatigue cost
    ``fatigue_terminal (1 - fit_N)`` on the last node (parameter ``w_fatigue_terminal``): eq.
    (19) over a horizon much shorter than the fatigue time constants sees the fatigue a plan
    causes only while it lasts in the horizon; the fatigue left behind costs the later cycles
    tracking (a tired muscle needs longer pulses) and ``w1 (1 - fit)²``. Linear, so the QP
    stays diagonal and its Gauss-Newton Hessian exact.

Fatigue cost-to-go
    ``w_fatigue_to_go · w1 τ_rec / 2 · (1 - fit_N)²`` on the last node
    (:func:`fatigue_cost_to_go`): eq. (19)'s fatigue term ``w1 (1 - fit)²`` integrated from the
    horizon's end to infinity, the muscle resting there (eq. 1 without activation: ``1 - fit``
    decays as ``exp(-t / τ_rec)``). Quadratic in the fitness, so its Hessian is exact and
    diagonal too.

Constraints (18) and the valve relaxation
    ``0 <= u <= u_max`` (0 outside the FES window of eq. 21 when ``fes_window_only``), duties in
    [0, 1] and ``inflate + exhaust <= 1``: within one 25 ms period the two valves can then be
    opened one after the other, never together (the relaxation of eq. 8 the plant models). The
    pressure bound of (18) holds by the plant itself (supply <= 600 kPa, relief and collapse
    gates), so it is not a QP constraint that linearisation error could make infeasible.

casadi is imported at module level: only the MPC (and its FMU) imports this module.
"""
from __future__ import annotations

import math
from dataclasses import astuple, dataclass, fields
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from dropfoot.model.codegen import (
    COMMANDS,
    PARAMETER_NAMES,
    STATE_NAMES,
    STEP_ROWS,
    step_function,
)
from dropfoot.model.gait import reference_angle, reference_rate

__all__ = ["X_SCALE", "U_SCALE", "N_X", "N_U", "Horizon", "horizon_samples",
           "RK4_STABLE_RADIUS", "stance_substeps",
           "interval_function", "estimator_interval_function", "pulse_sensitivity_function",
           "shooting_function", "step_tables", "horizon_tables", "QpLayout",
           "cost_terms", "fatigue_cost_to_go", "qp_data_function", "weight_vector", "PULSE",
           "INFLATE", "EXHAUST"]

N_X = len(STATE_NAMES)
N_U = COMMANDS
PULSE, INFLATE, EXHAUST = range(N_U)
ACTIVATION, ACTIVATION_RATE, FITNESS, PRESSURE, THETA, THETA_DOT = range(N_X)
if STATE_NAMES != ("muscle.activation", "muscle.activation_rate", "muscle.fitness",
                   "pam_valve.pressure_abs", "ankle.theta", "ankle.theta_dot"):
    raise RuntimeError(f"the MPC expects the plant states in this order, got {STATE_NAMES}")

X_SCALE = np.array([1.0, 10.0, 1.0, 1e5, 0.2, 2.0])
"""Typical magnitude of each state (activation, 1/s, fitness, Pa, rad, rad/s): the QP's
variables are the states divided by it."""
U_SCALE = np.array([100.0, 1.0, 1.0])
"""Typical magnitude of each command (us, duty, duty)."""

_DEG = 180.0 / math.pi


@dataclass(frozen=True)
class Horizon:
    """Discretisation of the horizon: ``samples`` shooting intervals of ``period`` seconds,
    each ``substeps`` RK4 steps."""

    samples: int
    substeps: int
    period: float

    @property
    def n_w(self) -> int:
        """Number of decision variables."""
        return (self.samples + 1) * N_X + self.samples * N_U


def horizon_samples(horizon: float, period: float) -> int:
    """Shooting intervals of a horizon ``t_m`` [s] at the sample period (at least 1)."""
    return max(1, int(round(horizon / period)))


RK4_STABLE_RADIUS = 2.5
"""``|h λ|`` kept by the prediction's RK4 steps on the stance contact's eigenvalues: the
classic RK4's region of stability reaches at least 2.62 in every direction of the left half
plane (2.79 on the negative real axis, 2.83 on the imaginary one); 2.5 leaves a margin."""


def stance_substeps(period: float, ankle: Any, gait: Any,
                    radius: float = RK4_STABLE_RADIUS) -> int:
    """The fewest RK4 steps per sample at which the stance contact is stable.

    In stance the ankle is held by the contact's spring and damper, ``I θ̈ = -k θ - (b_c +
    b) θ̇ + ...`` (``contact_stiffness`` k, ``contact_damping`` b_c, the ankle's viscous
    ``damping`` b, ``inertia`` I). Its fastest eigenvalue λ must satisfy ``|h λ| <=
    radius`` for the RK4 step ``h = period / substeps``, or the prediction diverges in one
    stance (on the paper-fit set, b_c = 9.4 N.m.s/rad gives λ = -510 1/s: 2 steps of 12.5 ms
    diverge, 5 do not). The passive elastic moment's slope is left out: near the stance
    angles it is small beside the contact's stiffness.
    """
    roots = np.roots([ankle.inertia, ankle.damping + gait.contact_damping,
                      gait.contact_stiffness])
    fastest = float(np.max(np.abs(roots))) if roots.size else 0.0
    return max(1, int(math.ceil(period * fastest / radius - 1e-12)))


def _one_interval(substeps: int, per_step_commands: bool = False) -> tuple[Any, ...]:
    """Symbols ``(x, u, table, p)`` and ``x_next``: ``substeps`` RK4 steps of the plant, the
    command held (``u`` ``n_u``) or one per step (``u`` ``n_u x substeps``)."""
    step = step_function()
    x = ca.SX.sym("x", N_X)
    u = ca.SX.sym("u", N_U, substeps if per_step_commands else 1)
    table = ca.SX.sym("table", len(STEP_ROWS), substeps)
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    x_next = x
    for j in range(substeps):
        x_next = step(x_next, u[:, j] if per_step_commands else u, table[:, j], p)
    return x, u, table, p, x_next


def interval_function(substeps: int) -> Any:
    """SX Function ``(x, u, table[4 x substeps], p) -> (x_next, A, B)``: one sample of the
    plant, the commands held, and its Jacobians ``dx_next/dx``, ``dx_next/du``."""
    x, u, table, p, x_next = _one_interval(substeps)
    return ca.Function(f"dropfoot_mpc_interval_{substeps}", [x, u, table, p],
                       [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, u)],
                       ["x", "u", "table", "p"], ["x_next", "A", "B"], {"cse": True})


def estimator_interval_function(substeps: int) -> Any:
    """SX Function ``(x, U[n_u x substeps], table, p) -> (x_next, A)``: one interval of the
    plant with a command per RK4 step (so that the command can switch inside it: the one in
    flight, then the new one; the step lengths are the table's) and ``dx_next/dx``, all the
    estimator needs."""
    x, u, table, p, x_next = _one_interval(substeps, per_step_commands=True)
    return ca.Function(f"dropfoot_mpc_estimator_interval_{substeps}", [x, u, table, p],
                       [x_next, ca.jacobian(x_next, x)], ["x", "U", "table", "p"],
                       ["x_next", "A"], {"cse": True})


def pulse_sensitivity_function(substeps: int) -> Any:
    """SX Function ``(x, u, table, p) -> dx_next/du_pulse`` (``n_x x 1``): the pulse width's
    column of :func:`interval_function`'s ``B`` alone (one forward direction)."""
    x, u, table, p, x_next = _one_interval(substeps)
    return ca.Function(f"dropfoot_mpc_pulse_sensitivity_{substeps}", [x, u, table, p],
                       [ca.jacobian(x_next, u[PULSE])], ["x", "u", "table", "p"], ["B_pulse"],
                       {"cse": True})


def shooting_function(horizon: Horizon) -> Any:
    """:func:`interval_function` over the ``N`` intervals of the horizon at once
    (``map``, serial): inputs ``X[n_x x N]``, ``U[n_u x N]``, ``U_probe[n_u x N]``,
    ``tables[4 x N*M]``, ``p``; outputs ``X_next``, ``A``, ``B`` at ``U`` and ``B_pulse``, the
    pulse width's column of ``B`` at ``U_probe`` (:func:`qp_data_function` uses it below the
    recruitment threshold): one call for the tick's model."""
    n, m = horizon.samples, horizon.substeps
    mapped = interval_function(m).map(n)
    probed = pulse_sensitivity_function(m).map(n)
    x = ca.MX.sym("X", N_X, n)
    u = ca.MX.sym("U", N_U, n)
    u_probe = ca.MX.sym("U_probe", N_U, n)
    tables = ca.MX.sym("tables", len(STEP_ROWS), n * m)
    p = ca.MX.sym("p", len(PARAMETER_NAMES))
    params = ca.repmat(p, 1, n)
    x_next, a, b = mapped(x, u, tables, params)
    b_pulse = probed(x, u_probe, tables, params)
    return ca.Function(f"dropfoot_mpc_shooting_{n}x{m}", [x, u, u_probe, tables, p],
                       [x_next, a, b, b_pulse], ["X", "U", "U_probe", "tables", "p"],
                       ["X_next", "A", "B", "B_pulse"])


def _cycle_times(cycle_time: float, times: np.ndarray, cycle_period: float,
                 triggered: bool = False) -> np.ndarray:
    """Cycle times ``times`` seconds after ``cycle_time``, rounded to the nanosecond as the
    gait does: periodic gait, wrapped into the next cycles; triggered cycles (§4.4), held at
    ``cycle_period`` past the cycle's end (when the next trigger comes is not known, and the
    runtime's triggered clock rests there until it does)."""
    later = cycle_time + times
    if triggered:
        return np.round(np.minimum(later, cycle_period), 9)
    return np.round(np.mod(later, cycle_period), 9)


def _stance_fraction(tau: np.ndarray, h: float, gait: Any) -> np.ndarray:
    """Fraction of each step ``[τ, τ + h)`` in stance (``[0, t_swing)`` of this cycle or the
    next). The contact law is linear in its stiffness and damping, so a step that toe-off (or
    heel strike) splits gets the contact averaged over it: a flag at the step's midpoint put
    the stiff contact's release up to half a step off, which the estimator read as a change of
    fitness."""
    end = tau + h
    this = np.clip(np.minimum(end, gait.t_swing) - tau, 0.0, None)
    nxt = np.clip(np.minimum(end, gait.cycle_period + gait.t_swing) - gait.cycle_period,
                  0.0, None)
    return np.minimum((this + nxt) / h, 1.0)


def step_tables(cycle_time: float, duration: float, steps: int, gait: Any,
                triggered: bool = False) -> np.ndarray:
    """The step table ``(4, steps)`` of ``steps`` equal RK4 steps over ``duration`` seconds
    from ``cycle_time``: each step's length, the contact reference at its start and its slope,
    its fraction in stance (:data:`~dropfoot.model.codegen.STEP_ROWS`; 0 in triggered mode:
    seated, the foot never touches the ground)."""
    h = duration / steps
    tau = _cycle_times(cycle_time, np.arange(steps) * h, gait.cycle_period, triggered)
    stance = np.zeros(steps) if triggered else _stance_fraction(tau, h, gait)
    return np.vstack([np.full(steps, h), reference_angle(tau, gait.cycle_period),
                      reference_rate(tau, gait.cycle_period), stance])


def horizon_tables(horizon: Horizon, cycle_time: float, gait: Any, ctrl: Any
                   ) -> dict[str, np.ndarray]:
    """The time-varying data of one tick: step tables, node references, cost weights and the
    pulse-width bound of each interval.

    Parameters
    ----------
    horizon
        The discretisation.
    cycle_time
        Cycle time of the current sample [s].
    gait
        ``cycle_period``, ``t_swing``, and the contact's ``contact_stiffness`` and
        ``contact_damping`` are in the parameter vector (stance flag only here).
    ctrl
        The MPC's parameters (``fes_window_only``, ``fes_window``, ``u_max``, ``triggered``).

    Returns
    -------
    dict
        ``tables`` ``(4, N*M)``; ``theta_ref`` and ``swing`` at the nodes ``1..N``; ``u_max``
        per interval.
    """
    n, m, period = horizon.samples, horizon.substeps, horizon.period
    triggered = bool(ctrl.triggered)
    tables = step_tables(cycle_time, n * period, n * m, gait, triggered)
    nodes = _cycle_times(cycle_time, np.arange(1, n + 1) * period, gait.cycle_period,
                         triggered)
    interval = _cycle_times(cycle_time, np.arange(n) * period, gait.cycle_period, triggered)
    swing = nodes >= gait.t_swing
    if triggered:   # between triggered cycles nothing is tracked: the foot drops (§4.4)
        swing &= nodes < gait.cycle_period
    window = np.ones(n)
    if ctrl.fes_window_only:
        end = min(gait.t_swing + ctrl.fes_window, gait.cycle_period)
        window = ((interval >= gait.t_swing) & (interval < end)).astype(float)
    return {"tables": tables, "theta_ref": reference_angle(nodes, gait.cycle_period),
            "swing": swing.astype(float), "u_max": ctrl.u_max * window}


@dataclass(frozen=True)
class CostWeights:
    """Weights of the cost (eq. 19 and the regularisation)."""

    w1: float
    w2: float
    reg_pulse: float
    reg_valve: float
    u_max: float
    p_atm: float
    fatigue_terminal: float = 0.0
    """Weight of the terminal fatigue cost ``fatigue_terminal (1 - fit_N)`` at the last node:
    the value of the fatigue a plan leaves to the cycles beyond the horizon (linear: the
    quadratic ``w1 (1 - fit)²`` has no slope at a rested muscle, so on its own it lets the
    first cycles tire the muscle for free)."""
    fatigue_to_go: float = 0.0
    """Coefficient ``c`` of the fatigue cost-to-go ``c (1 - fit_N)²`` at the last node
    (:func:`fatigue_cost_to_go` times ``w_fatigue_to_go``)."""


def fatigue_cost_to_go(w1: float, tau_rec: float) -> float:
    """Coefficient ``c`` of the fatigue left at the horizon's end, ``c (1 - fit_N)²``: eq.
    (19)'s ``∫ w1 (1 - fit)² dt`` from there on with the muscle resting.

    Without activation eq. (1) is ``d(1 - fit)/dt = -(1 - fit) / τ_rec``, so ``1 - fit(t) =
    (1 - fit_N) exp(-t / τ_rec)`` and ``∫_0^∞ w1 (1 - fit_N)² exp(-2 t / τ_rec) dt = w1 τ_rec /
    2 (1 - fit_N)²``. Later stimulation can only add fatigue, so this is a lower bound of the
    fatigue term's cost-to-go whatever the later commands; it leaves out the tracking a tired
    muscle loses."""
    return w1 * tau_rec / 2.0


def cost_terms(theta: np.ndarray, theta_ref: np.ndarray, swing: np.ndarray,
               fitness: np.ndarray, pressure_abs: np.ndarray, period: float,
               weights: CostWeights) -> dict[str, float]:
    """The three terms of eq. (19) on node values (the rectangle rule of the OCP): tracking
    [deg² s] over the swing nodes, ``w1 ∫ (1 - fit)²``, ``w2 ∫ p²`` with p in kPa."""
    error = _DEG * (np.asarray(theta_ref) - np.asarray(theta))
    gauge_kpa = (np.asarray(pressure_abs) - weights.p_atm) / 1e3
    return {"tracking": float(period * np.sum(np.asarray(swing) * error ** 2)),
            "fatigue": float(weights.w1 * period * np.sum((1.0 - np.asarray(fitness)) ** 2)),
            "pressure": float(weights.w2 * period * np.sum(gauge_kpa ** 2))}


class QpLayout:
    """The structure of the QP of one real-time iteration, in the scaled deviations ``dz``
    from the current plan: ``min ½ dzᵀ H dz + gᵀ dz`` subject to ``lba <= A dz <= uba`` and
    ``lbx <= dz <= ubx``.

    Rows of ``A``, interval by interval: its linearised dynamics (``n_x`` equalities), then
    its valve row (``inflate + exhaust <= 1``); this per-stage order is the one hpipm's
    structure detection accepts. ``H`` is diagonal. The sparsity is fixed;
    :func:`qp_data_function` fills the nonzeros from the Jacobians in that order.
    """

    def __init__(self, horizon: Horizon) -> None:
        self.horizon = horizon
        n = horizon.samples
        self.block = N_X + N_U
        self.n_w = horizon.n_w
        self.n_g = n * (N_X + 1)
        self.x_index = np.array([[k * self.block + i for i in range(N_X)] for k in range(n + 1)])
        self.u_index = np.array([[k * self.block + N_X + j for j in range(N_U)]
                                 for k in range(n)])
        stage = N_X + 1  # the rows of interval k: its dynamics, then its valve row
        self.dynamics_rows = np.array([[k * stage + i for i in range(N_X)] for k in range(n)])
        self.valve_rows = np.array([k * stage + N_X for k in range(n)])
        rows, cols = [], []
        for k in range(n):
            for i in range(N_X):  # A_k dx_k + B_k du_k - dx_{k+1}
                rows += [self.dynamics_rows[k][i]] * (N_X + N_U + 1)
                cols += list(self.x_index[k]) + list(self.u_index[k]) + [self.x_index[k + 1][i]]
        for k in range(n):
            rows += [self.valve_rows[k]] * 2
            cols += [self.u_index[k][INFLATE], self.u_index[k][EXHAUST]]
        self.a_sparsity = ca.Sparsity.triplet(self.n_g, self.n_w, rows, cols)
        self.h_sparsity = ca.Sparsity.diag(self.n_w)
        # map our triplets onto casadi's column-major nonzero order
        dense = np.full((self.n_g, self.n_w), -1, dtype=int)
        dense[rows, cols] = np.arange(len(rows))
        sp_rows, sp_cols = self.a_sparsity.get_triplet()
        self.a_order = dense[np.asarray(sp_rows), np.asarray(sp_cols)]
        """Position in casadi's column-major nonzeros of ``A`` of each triplet: interval by
        interval, row by row ``[A_k row, B_k row, -1]``, then the valve rows."""

    def rows(self, dynamics: np.ndarray, valve: np.ndarray) -> np.ndarray:
        """One vector over the rows of ``A`` from a value per dynamics row ``(N, n_x)`` and
        per valve row ``(N,)``."""
        out = np.empty(self.n_g)
        out[self.dynamics_rows] = dynamics
        out[self.valve_rows] = valve
        return out

    def split_rows(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`rows`: ``(N, n_x)`` dynamics and ``(N,)`` valve values."""
        values = np.asarray(values)
        return values[self.dynamics_rows], values[self.valve_rows]

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States ``(N+1, n_x)`` and commands ``(N, n_u)`` (physical units) of a scaled
        vector ``w``."""
        return w[self.x_index] * X_SCALE, w[self.u_index] * U_SCALE

    def pack(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The scaled vector of states ``(N+1, n_x)`` and commands ``(N, n_u)``."""
        w = np.empty(self.n_w)
        w[self.x_index] = x / X_SCALE
        w[self.u_index] = u / U_SCALE
        return w

    def cost(self, x: np.ndarray, u: np.ndarray, data: dict[str, np.ndarray],
             weights: CostWeights) -> tuple[np.ndarray, np.ndarray]:
        """Diagonal Hessian and gradient of the cost at the plan ``(x, u)`` in the scaled
        deviations (exact: the cost is quadratic): :func:`cost_function` evaluated."""
        h, g = _cost_function(self.horizon)(x.T, u.T, data["theta_ref"], data["swing"],
                                            weight_vector(weights))
        return np.asarray(h).ravel(), np.asarray(g).ravel()


_N_WEIGHTS = len(fields(CostWeights))


def weight_vector(weights: CostWeights) -> np.ndarray:
    """The cost weights as the generated functions take them, in field order."""
    return np.array(astuple(weights), dtype=float)


def _cost_terms(layout: QpLayout, x: Any, u: Any, theta_ref: Any, swing: Any,
                w: Any) -> tuple[Any, Any]:
    """The diagonal Hessian and the gradient (casadi, ``n_w`` each) of the cost at the plan:
    states ``x`` ``(n_x, N+1)``, commands ``u`` ``(n_u, N)``, node references and swing flags
    ``(N,)``, weights :func:`weight_vector`. The one definition of the QP's cost."""
    w1, w2, reg_pulse, reg_valve, u_max, p_atm, fatigue_terminal, fatigue_to_go = (
        w[i] for i in range(_N_WEIGHTS))
    period, n = layout.horizon.period, layout.horizon.samples
    h: list[Any] = [1e-9] * layout.n_w  # a floor on the states the cost does not see
    g: list[Any] = [0.0] * layout.n_w
    c = _DEG * X_SCALE[THETA]
    kpa = X_SCALE[PRESSURE] / 1e3
    for j in range(1, n + 1):
        node, ix = x[:, j], layout.x_index[j]
        wt = 2.0 * period * swing[j - 1]
        h[ix[THETA]] += wt * c * c
        g[ix[THETA]] += -wt * c * _DEG * (theta_ref[j - 1] - node[THETA])
        wf = 2.0 * period * w1
        h[ix[FITNESS]] += wf * X_SCALE[FITNESS] ** 2
        g[ix[FITNESS]] += -wf * X_SCALE[FITNESS] * (1.0 - node[FITNESS])
        wp = 2.0 * period * w2
        h[ix[PRESSURE]] += wp * kpa * kpa
        g[ix[PRESSURE]] += wp * kpa * (node[PRESSURE] - p_atm) / 1e3
    # the terminal fatigue costs: linear (no Hessian term) and the quadratic cost-to-go
    last = layout.x_index[-1][FITNESS]
    g[last] += -fatigue_terminal * X_SCALE[FITNESS]
    h[last] += 2.0 * fatigue_to_go * X_SCALE[FITNESS] ** 2
    g[last] += -2.0 * fatigue_to_go * X_SCALE[FITNESS] * (1.0 - x[FITNESS, n])
    regs = (reg_pulse / u_max ** 2, reg_valve, reg_valve)
    for k in range(n):
        for i, index in enumerate(layout.u_index[k]):
            wu = 2.0 * period * regs[i]
            h[index] += wu * U_SCALE[i] ** 2
            g[index] += wu * U_SCALE[i] * u[i, k]
    return ca.vertcat(*h), ca.vertcat(*g)


def _cost_symbols(horizon: Horizon) -> tuple[Any, ...]:
    n = horizon.samples
    return (ca.MX.sym("X", N_X, n + 1), ca.MX.sym("U", N_U, n), ca.MX.sym("theta_ref", n),
            ca.MX.sym("swing", n), ca.MX.sym("w", _N_WEIGHTS))


@lru_cache(maxsize=8)
def _cost_function(horizon: Horizon) -> Any:
    """``(X, U, theta_ref, swing, w) -> (h, g)``: :func:`_cost_terms` as a Function."""
    symbols = _cost_symbols(horizon)
    h, g = _cost_terms(QpLayout(horizon), *symbols)
    return ca.Function(f"dropfoot_mpc_cost_{horizon.samples}", list(symbols), [h, g],
                       ["X", "U", "theta_ref", "swing", "w"], ["h", "g"])


def _placed(size: int, parts: Any) -> Any:
    """A casadi vector of ``size`` entries from ``(index, values)`` parts: entry
    ``index[k][i]`` is ``values[i, k]`` (the layout's indices, :class:`QpLayout`, the one
    definition of where each variable and row goes)."""
    entries: list[Any] = [None] * size
    for index, values in parts:
        for k, positions in enumerate(index):
            for i, position in enumerate(positions):
                entries[position] = values[i, k]
    return ca.vertcat(*entries)


def qp_data_function(horizon: Horizon, pulse_probe: float) -> Any:
    """The QP of one real-time iteration as one Function, so that its data never passes
    through numpy (a numpy array of a thousand numbers takes some 70 us to become a casadi
    DM, and a tick has a dozen).

    Inputs: the plan ``X`` ``(n_x, N+1)`` and ``U`` ``(n_u, N)``, the step ``tables``, the
    parameter vector ``p``, the estimate ``x_hat``, the node references ``theta_ref`` and swing
    flags, the pulse bound ``u_max`` of each interval, the weights ``w``
    (:func:`weight_vector`). Outputs: the QP's ``h`` (diagonal), ``g``, ``a``, ``lba``,
    ``uba``, ``lbx``, ``ubx``, the start ``x0`` (all in the scaled deviations of
    :class:`QpLayout`), and ``model``: the shooting's values and Jacobians, to check that they
    are finite.

    Below the recruitment threshold the pulse has no effect at all, so its derivative there is
    0 and a plan without FES could never leave it. Where the plan is below ``pulse_probe``
    (the start of the recruitment curve's linear part) the pulse's column of ``B`` is the
    sensitivity at the probe: a one-sided secant of the dead zone.
    """
    layout = QpLayout(horizon)
    n = horizon.samples
    x, u, theta_ref, swing, w = _cost_symbols(horizon)
    tables = ca.MX.sym("tables", len(STEP_ROWS), n * horizon.substeps)
    p = ca.MX.sym("p", len(PARAMETER_NAMES))
    x_hat = ca.MX.sym("x_hat", N_X)
    u_max = ca.MX.sym("u_max", n)
    below = u[PULSE, :] < pulse_probe
    u_probe = ca.vertcat(ca.fmax(u[PULSE, :], pulse_probe), u[PULSE + 1:, :])
    x_next, a, b, b_pulse = shooting_function(horizon)(x[:, :n], u, u_probe, tables, p)
    a_scale = ca.DM(X_SCALE[None, :] / X_SCALE[:, None])
    b_scale = ca.DM(U_SCALE[None, :] / X_SCALE[:, None])
    blocks = []
    for k in range(n):
        b_k = b[:, k * N_U:(k + 1) * N_U]
        pulse = ca.if_else(below[k], b_pulse[:, k], b_k[:, PULSE])
        b_k = ca.horzcat(pulse, b_k[:, PULSE + 1:])
        block = ca.horzcat(a[:, k * N_X:(k + 1) * N_X] * a_scale, b_k * b_scale,
                           -ca.DM.ones(N_X, 1))
        blocks.append(ca.vec(block.T))   # row by row: the triplets' order
    valves = ca.DM(np.tile(U_SCALE[[INFLATE, EXHAUST]], n))
    a_nz = ca.vertcat(*blocks, valves)[[int(i) for i in layout.a_order]]
    defect = (x_next - x[:, 1:]) / ca.repmat(ca.DM(X_SCALE), 1, n)
    valve_room = 1.0 - u[INFLATE, :] - u[EXHAUST, :]
    rows = (layout.dynamics_rows, layout.valve_rows[:, None])
    lba = _placed(layout.n_g, zip(rows, (-defect, -ca.DM.inf(1, n))))
    uba = _placed(layout.n_g, zip(rows, (-defect, valve_room)))
    fixed = (x_hat - x[:, 0]) / ca.DM(X_SCALE)
    u_scale = ca.repmat(ca.DM(U_SCALE), 1, n)
    u_high = ca.vertcat(u_max.T, ca.DM.ones(2, n))
    variables = (layout.x_index, layout.u_index)
    lbx = _placed(layout.n_w, zip(variables, (ca.horzcat(fixed, -ca.DM.inf(N_X, n)),
                                              (0.0 - u) / u_scale)))
    ubx = _placed(layout.n_w, zip(variables, (ca.horzcat(fixed, ca.DM.inf(N_X, n)),
                                              (u_high - u) / u_scale)))
    x0 = _placed(layout.n_w, zip(variables, (ca.horzcat(fixed, ca.DM.zeros(N_X, n)),
                                             ca.DM.zeros(N_U, n))))
    h, g = _cost_terms(layout, x, u, theta_ref, swing, w)
    model = ca.vertcat(ca.vec(x_next), ca.vec(a), ca.vec(b), ca.vec(b_pulse))
    return ca.Function(
        f"dropfoot_mpc_qp_data_{n}x{horizon.substeps}",
        [x, u, tables, p, x_hat, theta_ref, swing, u_max, w],
        [ca.diag(h), g, ca.MX(layout.a_sparsity, a_nz), lba, uba, lbx, ubx, x0, model],
        ["X", "U", "tables", "p", "x_hat", "theta_ref", "swing", "u_max", "w"],
        ["h", "g", "a", "lba", "uba", "lbx", "ubx", "x0", "model"])
