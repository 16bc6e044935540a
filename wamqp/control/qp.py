"""The per-tick QP: the safe joint velocity closest to the field's.

Decision ``x = (q̇ ∈ Rⁿ, s ∈ R^k, s_V)``: one slack [N] per *candidate* contact and one
Lyapunov slack [rad/s]. With ``f⁺ = f + dt F q̇`` the predicted contact forces::

    min  ½‖q̇ − u‖²_W + ½ w_f Σ (f⁺_n − f_d)² + ½ε‖q̇‖² + Σ (c_f s + ½ s²) + c_V s_V + ½ s_V²
    s.t. h⁺ ≥ (1 − β) h − s  for each force margin h of       (discrete barrier, soft)
             h ∈ {f_n − f_min,  f_max − f_n,  μ_s f_n ∓ f_t}  (window; friction cone, rolling)
         |(J_i − G_iᵀM) q̇| ≤ v_c                              (deformation rate; normal only
                                                               for sliding contacts)
         (aᵀq̇ + γV)/‖a‖ ≤ s_V                                 (convergence, soft)
         |M q̇| ≤ v_o,max                                      (object twist)
         lb ≤ q̇ ≤ ub,  s, s_V ≥ 0                             (velocity + position limits)

with ``h⁺`` the margin at the predicted forces and ``β = γ_f dt ∈ (0, 1]``: a force
approaches an edge of its window geometrically (and returns from outside it the same
way) instead of being slammed onto the edge in one tick and bounced back the next,
which is what makes a one-step prediction chatter. ``β = 1`` is the plain window.

``q̇ = 0`` is always feasible (``lb ≤ 0 ≤ ub`` by construction, slacks absorb any force
already out of the window) so the controller can always recover. The shape is fixed
— ``6k + 4`` inequality rows for ``k`` candidate contacts (row ``6i + r`` for contact
``i``: window low/high, cone ±, deformation normal/tangential; then convergence and
the three twist rows), inactive contacts padded with neutral rows.

The QP is *formed* in the tick graph (``wamqp.control.stages``, stage ``qp``) and
solved there by CasADi's ``daqp`` conic; :class:`GraspQP` holds the same arrays (views
of the tick's output) and the solver bindings that are its fallbacks and
cross-checks: ProxSuite (updated and warm-started every tick, never rebuilt), DAQP's
own binding (warm-started by active set) and any qpsolvers backend.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import daqp
import numpy as np
import proxsuite
import qpsolvers

from wamqp.exceptions import SolverError

#: What ProxSuite treats as an absent bound.
INF = 1e20
#: The solvers :meth:`GraspQP.solve` drives directly (each the other's fallback).
QP_SOLVERS = ("daqp", "proxqp")
#: ProxSuite's budget per solve: outer and inner iterations. Its defaults (10 000 and
#: 1 500) let one solve run for seconds: a blind stock-MuJoCo squeeze under a trial
#: pose estimate (not kept: docs/method.md, Robustness) whose in-graph solve kept
#: failing spent over 40 s of wall time in this fallback. The closed loop's solves take
#: ≤ 9 outer iterations at p99, so a solve that needs 200 fails over to DAQP's binding
#: (and then holds) instead of stalling the tick.
PROXQP_MAX_ITER, PROXQP_MAX_ITER_IN = 200, 100


@dataclass(frozen=True)
class QPParams:
    """Constant QP parameters (from the controller config)."""

    dt_s: float
    force_min_n: float
    force_max_n: float
    force_desired_n: float
    friction_mu_safe: float
    contact_velocity_max_m_s: float
    object_twist_max: tuple[float, float, float]
    decay_per_s: float
    #: β = γ_f dt of the force barrier rows (1: plain one-step window).
    force_barrier_gain: float
    force_regulation_weight: float
    velocity_regularization: float
    force_slack_weight: float
    lyapunov_slack_weight: float


@dataclass
class QPSolution:
    dq_rad_s: np.ndarray
    force_slack_n: np.ndarray
    lyapunov_slack: float
    status: str
    iterations: int


class GraspQP:
    """The QP arrays of fixed shape and the solver bindings that solve them.

    ``H, g, C, lo, up, lb, ub`` are preallocated here; a controller replaces them by
    views of its tick's output buffer.
    """

    def __init__(self, n_joints: int, n_candidates: int, params: QPParams,
                 primary_solver: str = "daqp", n_rows: int | None = None) -> None:
        self.n = n_joints
        self.k = n_candidates
        self.params = params
        self.n_var = n_joints + n_candidates + 1
        #: Constraint rows: ``6k + 4`` in the plane; a spatial tick says its own.
        self.n_in = 6 * n_candidates + 4 if n_rows is None else n_rows
        self.H = np.zeros((self.n_var, self.n_var))
        self.g = np.zeros(self.n_var)
        self.C = np.zeros((self.n_in, self.n_var))
        self.lo = np.full(self.n_in, -INF)
        self.up = np.full(self.n_in, INF)
        self.lb = np.zeros(self.n_var)
        self.ub = np.full(self.n_var, INF)
        n, k = n_joints, n_candidates
        # Slack columns: constant diagonal/linear terms.
        self.H[n:, n:] = np.eye(k + 1)
        self.g[n : n + k] = params.force_slack_weight
        self.g[n + k] = params.lyapunov_slack_weight
        # ProxSuite's bindings crash on None for the (absent) equality block.
        self._A_eq = np.zeros((0, self.n_var))
        self._b_eq = np.zeros(0)
        self._solver: proxsuite.proxqp.dense.QP | None = None
        self._daqp: daqp.Model | None = None
        self._daqp_bu = np.zeros(self.n_var + self.n_in)
        self._daqp_bl = np.zeros(self.n_var + self.n_in)
        self._daqp_sense = np.zeros(self.n_var + self.n_in, dtype=np.int32)
        #: Solver tried first by :meth:`solve` (see :data:`QP_SOLVERS`).
        self.primary_solver = primary_solver
        self._eye_n = np.eye(n)

    def __deepcopy__(self, memo: dict[int, object]) -> GraspQP:
        """A copy with its own arrays and cold solvers (the planner copies controllers).

        Solver workspaces are warm-start caches: a copy starts them afresh.
        """
        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            cold = key in ("_solver", "_daqp")
            setattr(new, key, None if cold else copy.deepcopy(value, memo))
        return new

    # -- solving ----------------------------------------------------------------
    def solve(self, solver: str | None = None) -> QPSolution:
        """Solve the assembled QP with ``solver`` (default :attr:`primary_solver`).

        ``daqp`` (DAQP's own binding, one persistent model warm-started from the last
        active set) or ``proxqp`` (ProxSuite dense, warm-started). Either falls back to
        the other, and the solution's ``status`` says so; q̇ = 0 is feasible by
        construction, so a failure of both is a :class:`SolverError`.
        """
        first = solver or self.primary_solver
        if first not in QP_SOLVERS:
            raise ValueError(f"solver must be one of {QP_SOLVERS}, got {first!r}")
        second = "proxqp" if first == "daqp" else "daqp"
        why = ""
        for name in (first, second):
            try:
                sol = self.solve_daqp() if name == "daqp" else self.solve_proxqp()
            except SolverError as err:
                why = f"{why}{name}: {err}; "
                continue
            if why:
                sol.status = f"{why}{name} fallback"
            return sol
        raise SolverError(why.rstrip("; "))

    def solve_proxqp(self, eps_abs: float = 1e-7, *, max_iter: int = PROXQP_MAX_ITER,
                     max_iter_in: int = PROXQP_MAX_ITER_IN) -> QPSolution:
        """ProxSuite dense, warm-started after the first tick, within ``max_iter`` outer
        and ``max_iter_in`` inner iterations (:data:`PROXQP_MAX_ITER`: over budget is a
        :class:`SolverError`, like any other failure).

        ``eps_abs`` = 1e-7 puts q̇ within ~1e-7 rad/s of the exact optimum; 1e-9 cost a
        p99 of 205 iterations against 9 on the same closed-loop QPs (1102 of them, a
        reach and a squeeze run), for no difference a servo could execute.
        """
        qp = self._solver
        if qp is None:
            qp = proxsuite.proxqp.dense.QP(self.n_var, 0, self.n_in, True)
            qp.settings.eps_abs = eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.verbose = False
            # With the default proximal step (1e-6) ProxSuite 0.8 declares some of these
            # always-feasible QPs "primal infeasible" (large exact-penalty multipliers);
            # 1e-3 solves them in the same iteration count.
            qp.settings.default_rho = 1e-3
            qp.settings.max_iter, qp.settings.max_iter_in = max_iter, max_iter_in
            qp.init(self.H, self.g, self._A_eq, self._b_eq, self.C, self.lo, self.up,
                    self.lb, self.ub)
            qp.solve()
            # Only now: ProxSuite 0.8 segfaults if this mode is set before any result.
            qp.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
            self._solver = qp
        else:
            qp.settings.max_iter, qp.settings.max_iter_in = max_iter, max_iter_in
            qp.update(self.H, self.g, self._A_eq, self._b_eq, self.C, self.lo, self.up,
                      self.lb, self.ub)
            qp.solve()
        status = qp.results.info.status
        x = qp.results.x
        if status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED or not np.all(np.isfinite(x)):
            self._solver = None  # rebuild next tick rather than warm-start from garbage
            raise SolverError(f"ProxSuite returned {status.name}")
        return self._solution(np.array(x), "solved", int(qp.results.info.iter))

    def solve_daqp(self) -> QPSolution:
        """DAQP on the same arrays: one persistent model, warm-started by active set.

        DAQP takes the box of all variables followed by the rows, as one upper and one
        lower bound vector; no allocation per tick.
        """
        nv = self.n_var
        bu, bl = self._daqp_bu, self._daqp_bl
        bu[:nv] = self.ub
        bu[nv:] = self.up
        bl[:nv] = self.lb
        bl[nv:] = self.lo
        model = self._daqp
        if model is None:
            model = daqp.Model()
            self._daqp_sense.fill(0)
            flag = model.setup(self.H, self.g, self.C, bu, bl, self._daqp_sense)
            flag = flag[0] if isinstance(flag, tuple) else flag
            if flag < 0:
                raise SolverError(f"DAQP setup returned {flag}")
            self._daqp = model
        else:
            flag = model.update(H=self.H, f=self.g, A=self.C, bupper=bu, blower=bl)
            if flag is not None and flag < 0:
                self._daqp = None
                raise SolverError(f"DAQP update returned {flag}")
        x, _, exitflag, info = model.solve()
        x = np.asarray(x)
        if exitflag != 1 or x.shape != (nv,) or not np.all(np.isfinite(x)):
            self._daqp = None
            raise SolverError(f"DAQP exit flag {exitflag}")
        return self._solution(x, "solved", int(info["iterations"]))

    def solve_qpsolvers(self, solver: str, **options: float) -> QPSolution:
        """Solve the same QP with any qpsolvers backend (cross-checks, alternatives)."""
        n_var = self.n_var
        keep_u = self.up < INF / 2
        keep_l = self.lo > -INF / 2
        G = np.vstack([self.C[keep_u], -self.C[keep_l]])
        h = np.concatenate([self.up[keep_u], -self.lo[keep_l]])
        ub = np.where(self.ub < INF / 2, self.ub, np.inf)
        x = qpsolvers.solve_qp(self.H, self.g, G, h, None, None, self.lb, ub,
                               solver=solver, **options)
        if x is None or x.shape != (n_var,) or not np.all(np.isfinite(x)):
            raise SolverError(f"{solver} found no solution")
        return self._solution(np.asarray(x), "solved", 0)

    def _solution(self, x: np.ndarray, status: str, iterations: int) -> QPSolution:
        n, k = self.n, self.k
        return QPSolution(x[:n].copy(), x[n : n + k].copy(), float(x[n + k]), status, iterations)

    def violation(self, x_dq: np.ndarray, slack: np.ndarray, s_v: float) -> float:
        """Largest constraint violation of a candidate solution (for tests)."""
        x = np.concatenate([x_dq, slack, [s_v]])
        cx = self.C @ x
        return float(max(np.max(self.lo - cx), np.max(cx - self.up),
                         np.max(self.lb - x), np.max(x - self.ub), 0.0))
