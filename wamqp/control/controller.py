"""The controller: one :meth:`Controller.step` per tick, state in → command out.

Per tick: kinematics (Pinocchio) → contact geometry with hysteresis → contact forces
(measured ▸ estimated from joint efforts ▸ compliance model) → grasp maps ``M, F``
→ Lyapunov function and the field's nominal velocity → the fixed-shape QP → a
command. Anything the controller cannot trust (non-finite or wrong-size input,
rank-deficient grasp, failed solve) yields a *hold* (zero velocity) with a reason —
never an exception, never a NaN.

The object pose comes from the bridge when it measures it, else it is integrated
from ``v_o = M q̇`` (with the measured joint motion) starting at the static
equilibrium of the configured initial grasp.
"""

from __future__ import annotations

import time

import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.qp import QP_SOLVERS, GraspQP, QPData, QPParams, QPSolution
from wamqp.control.types import Command, Diagnostics, Goal, Mode, RobotState, TickStatus
from wamqp.exceptions import ConfigError, InvalidGoalError, SolverError
from wamqp.field.fields import FIELDS, naive_field, perturbed_field
from wamqp.field.lyapunov import GoalWeights, goal_errors, lyapunov, lyapunov_gradient
from wamqp.model.contacts import capsule_disc_geometry, update_active
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium
from wamqp.model.grasp import GraspMaps, active_maps, incompatibility, squeeze_metric
from wamqp.model.robot import RobotModel, load_robot


def estimate_forces_from_efforts(maps: GraspMaps, effort_nm: np.ndarray,
                                 wrench_ext: np.ndarray) -> np.ndarray:
    """Least-squares contact forces from ``Jᵀ f = τ`` and ``G f = −w_ext`` (2k_a,)."""
    A = np.vstack([maps.J.T, maps.G])
    b = np.concatenate([effort_nm, -wrench_ext])
    return np.linalg.lstsq(A, b, rcond=None)[0]


def tangential_from_equilibrium(maps: GraspMaps, fn: np.ndarray,
                                wrench_ext: np.ndarray) -> np.ndarray:
    """Least-norm tangential forces balancing the object given the normal ones."""
    Gn, Gt = maps.G[:, 0::2], maps.G[:, 1::2]
    return np.linalg.lstsq(Gt, -wrench_ext - Gn @ fn, rcond=None)[0]


class Controller:
    """Field + QP controller for one robot/object scene (see module docstring)."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel | None = None,
                 field: str | None = None, qp_solver: str | None = None) -> None:
        self.cfg = cfg
        self.field = field or cfg.controller.field
        if self.field not in FIELDS:
            raise ConfigError(f"must be one of {FIELDS}, got {self.field!r}",
                              field="controller.field")
        qp_solver = qp_solver or cfg.controller.qp_solver
        if qp_solver not in QP_SOLVERS:
            raise ConfigError(f"must be one of {QP_SOLVERS}, got {qp_solver!r}",
                              field="controller.qp_solver")
        self.robot = robot if robot is not None else load_robot(cfg)
        self.n_joints = self.robot.n_joints
        self.link_names = list(self.robot.link_names)
        self.k = self.robot.n_capsules
        c, g = cfg.controller, cfg.grasp
        self.dt_s = 1.0 / c.rate_hz
        self.params = QPParams(
            dt_s=self.dt_s,
            force_min_n=g.force_min_n + c.force_window_margin_n,
            force_max_n=g.force_max_n - c.force_window_margin_n,
            force_desired_n=g.force_desired_n,
            friction_mu_safe=(1.0 - c.friction_margin) * cfg.contacts.friction_mu,
            contact_velocity_max_m_s=c.contact_velocity_max_m_s,
            object_twist_max=tuple(c.object_twist_max),
            decay_per_s=c.decay_per_s,
            force_barrier_gain=min(1.0, c.force_barrier_rate_per_s / c.rate_hz),
            force_regulation_weight=c.force_regulation_weight,
            velocity_regularization=c.velocity_regularization,
            force_slack_weight=c.force_slack_weight,
            lyapunov_slack_weight=c.lyapunov_slack_weight,
        )
        self.qp = GraspQP(self.n_joints, self.k, self.params, primary_solver=qp_solver)
        vmax = np.minimum(cfg.robot.velocity_max_rad_s, self.robot.velocity_max_rad_s)
        self.velocity_max_rad_s = vmax
        margin = cfg.robot.position_margin_rad
        self.q_min_rad = self.robot.q_min_rad + margin
        self.q_max_rad = self.robot.q_max_rad - margin
        self.wrench_ext = np.asarray(cfg.object.wrench_ext, dtype=float)
        self.goal: Goal | None = None
        self._weights: GoalWeights | None = None
        #: ``None``: :meth:`GraspQP.solve` (DAQP / ProxSuite, each the other's fallback);
        #: a qpsolvers name sends every tick's QP to that backend instead (cross-checks).
        self.qp_backend: str | None = None
        #: The field's nominal velocity of the last tick (zeros on a hold).
        self.last_field_u = np.zeros(self.n_joints)
        #: Stage durations [s] of the last tick that reached the QP (read and cleared
        #: by ``wamqp bench tick``); a few clock reads, so always on.
        self.last_stage_times: dict[str, float] = {}
        self.reset()

    @property
    def qp_solver(self) -> str:
        """The QP solver tried first (``controller.qp_solver``; the other is its fallback)."""
        return self.qp.primary_solver

    # -- life cycle -------------------------------------------------------------
    def reset(self, state: RobotState | None = None) -> None:
        """Forget estimates; the object pose restarts from ``state`` or the initial grasp."""
        self._active: np.ndarray | None = None
        self._stalled_s = 0.0
        self._rank_lost_s = 0.0
        self._last_stamp: float | None = None
        self._last_q: np.ndarray | None = None
        self._last_M: np.ndarray | None = None
        if state is not None and state.object_pose is not None:
            self._pose = np.array(state.object_pose, dtype=float)
        else:
            eq = initial_equilibrium(StaticSolver(self.robot, contact_law(self.cfg)),
                                     np.asarray(self.cfg.grasp.q_init_rad),
                                     np.asarray(self.cfg.object.pose_init))
            self._pose = eq.object_pose.copy()

    def set_goal(self, goal: Goal) -> None:
        """Validate and adopt a goal; raises :class:`InvalidGoalError` naming the field."""
        self.validate_goal(goal)
        self.goal = goal
        self._weights = GoalWeights.for_goal(
            self.n_joints, goal.q_rad is not None, goal.object_pose is not None,
            self.cfg.controller.object_weight, self.cfg.object.radius_m)
        self._stalled_s = 0.0

    def validate_goal(self, goal: Goal) -> None:
        """Raise :class:`InvalidGoalError` naming the field; changes nothing."""
        n = self.n_joints
        if goal.q_rad is None and goal.object_pose is None:
            raise InvalidGoalError("a goal needs q and/or object", field="goal")
        if goal.q_rad is not None:
            q = np.asarray(goal.q_rad, dtype=float)
            if q.shape != (n,):
                raise InvalidGoalError(f"expected {n} joint positions, got {q.size}", field="q")
            if not np.all(np.isfinite(q)):
                raise InvalidGoalError("must be finite", field="q")
            bad = np.nonzero((q < self.q_min_rad) | (q > self.q_max_rad))[0]
            if bad.size:
                j = int(bad[0])
                raise InvalidGoalError(
                    f"joint {self.robot.joint_names[j]} = {q[j]:.3f} rad is outside "
                    f"[{self.q_min_rad[j]:.3f}, {self.q_max_rad[j]:.3f}]", field=f"q.{j}")
        if goal.object_pose is not None:
            x = np.asarray(goal.object_pose, dtype=float)
            if x.shape != (3,):
                raise InvalidGoalError(f"expected [x, y, theta], got {x.size} values",
                                       field="object")
            if not np.all(np.isfinite(x)):
                raise InvalidGoalError("must be finite", field="object")
            home = np.asarray(self.cfg.object.pose_init[:2])
            dist = float(np.linalg.norm(x[:2] - home))
            if dist > self.cfg.controller.object_goal_radius_m:
                raise InvalidGoalError(
                    f"{dist:.3f} m from the grasp centre, outside the object workspace "
                    f"(radius {self.cfg.controller.object_goal_radius_m} m)", field="object")
        for name in ("tolerance_q_rad", "tolerance_pos_m", "tolerance_theta_rad"):
            v = getattr(goal, name)
            if not (np.isfinite(v) and v > 0):
                raise InvalidGoalError("must be a positive number", field=name)

    def clear_goal(self) -> None:
        self.goal = None
        self._weights = None
        self._stalled_s = 0.0

    # -- the tick ----------------------------------------------------------------
    def step(self, state: RobotState) -> Command:
        """One control tick. Never raises on bad numbers; never returns NaN."""
        t0 = time.perf_counter()
        diag = Diagnostics()
        problem = self._check_state(state)
        if problem:
            return self._hold(diag, TickStatus.BAD_INPUT, problem, state, t0)
        try:
            return self._tick(state, diag, t0)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as err:
            return self._hold(diag, TickStatus.SOLVER_FAILURE, f"numerical failure: {err}",
                              state, t0)

    def _check_state(self, s: RobotState) -> str:
        n, k = self.n_joints, self.k
        checks = [("q", s.q_rad, (n,), True), ("dq", s.dq_rad_s, (n,), False),
                  ("effort", s.effort_nm, (n,), False), ("object", s.object_pose, (3,), False),
                  ("forces", s.contact_forces_n, (k, 2), False)]
        for name, value, shape, required in checks:
            if value is None:
                if required:
                    return f"{name}: missing"
                continue
            arr = np.asarray(value)
            if arr.shape != shape:
                return f"{name}: expected shape {shape}, got {arr.shape}"
            if not np.all(np.isfinite(arr)):
                return f"{name}: non-finite values"
        if not np.isfinite(s.stamp_s):
            return "stamp_s: non-finite"
        return ""

    # Pieces of the tick shared with the compiled tick (wamqp.control.fast_tick).
    def _measured_dt(self, state: RobotState) -> float:
        """Time since the last state [s], the nominal tick when unknown, at most 0.1 s."""
        if self._last_stamp is not None and state.stamp_s > self._last_stamp:
            return min(state.stamp_s - self._last_stamp, 0.1)
        return self.dt_s

    def _estimate_pose(self, q: np.ndarray, state: RobotState) -> np.ndarray:
        """Object pose: measured, else integrated with the last tick's ``M``."""
        if state.object_pose is not None:
            return np.array(state.object_pose, dtype=float)
        if self._last_M is not None and self._last_q is not None:
            return self._pose + self._last_M @ (q - self._last_q)
        return self._pose

    def _remember(self, q: np.ndarray, state: RobotState, pose: np.ndarray,
                  active: np.ndarray, forces: np.ndarray, M: np.ndarray | None,
                  diag: Diagnostics) -> None:
        """Keep what the next tick needs and report the contact state."""
        self._pose = pose
        self._active = active
        self._last_q = q.copy()
        self._last_stamp = state.stamp_s
        self._last_M = M
        if M is not None:
            self._rank_lost_s = 0.0
        diag.active = active.copy()
        diag.object_pose = pose.copy()
        diag.forces_n = forces

    def _solve(self) -> QPSolution:
        """The assembled QP with the configured solver(s); raises :class:`SolverError`."""
        if self.qp_backend is not None:
            return self.qp.solve_qpsolvers(self.qp_backend)
        return self.qp.solve()

    def _finish(self, sol: QPSolution, dq: np.ndarray, dt_meas: float, diag: Diagnostics,
                state: RobotState, t0: float) -> Command:
        """Stall accounting and the command, once the QP is solved."""
        c = self.cfg.controller
        diag.solve_status = sol.status
        diag.solve_iterations = sol.iterations
        diag.lyapunov_slack = sol.lyapunov_slack
        diag.force_slack_max_n = float(sol.force_slack_n.max()) if self.k else 0.0
        if sol.lyapunov_slack > c.stall_slack_rad_s:
            self._stalled_s += dt_meas
        else:
            self._stalled_s = 0.0
        diag.stalled_for_s = self._stalled_s
        if self._stalled_s >= c.stall_time_s:
            return self._hold(diag, TickStatus.STALLED,
                              f"no jamming-free progress for {self._stalled_s:.2f} s "
                              f"(Lyapunov slack {sol.lyapunov_slack:.3f} rad/s)", state, t0)
        diag.status = TickStatus.OK
        diag.tick_time_s = time.perf_counter() - t0
        return Command(dq, Mode.MOVE, diag, state.seq)

    def _tick(self, state: RobotState, diag: Diagnostics, t0: float) -> Command:
        cfg = self.cfg
        q = np.asarray(state.q_rad, dtype=float)
        dt_meas = self._measured_dt(state)
        pose = self._estimate_pose(q, state)
        pc = time.perf_counter
        kin = self.robot.kinematics(q)
        t_kin = pc()
        geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, self.robot.radius_m, pose[:2],
                                    cfg.object.radius_m)
        active = update_active(self._active, geo.penetration_m, cfg.contacts.hysteresis_m)
        idx = np.nonzero(active)[0]
        t_geo = pc()
        kn = cfg.contacts.normal_stiffness_n_per_m
        mu = cfg.contacts.friction_mu

        forces = np.zeros((self.k, 2))
        measured = state.contact_forces_n is not None
        if measured:
            forces = np.array(state.contact_forces_n, dtype=float)
        else:
            forces[idx, 0] = kn * np.maximum(geo.penetration_m[idx], 0.0)
        fa = forces[idx]
        sliding = (fa[:, 0] > 0.0) & (np.abs(fa[:, 1]) >= 0.999 * mu * fa[:, 0])
        sliding_mu = np.zeros(self.k)
        sliding_mu[idx] = mu * np.sign(fa[:, 1])
        sl = np.zeros(self.k, bool)
        sl[idx] = sliding
        maps = active_maps(kin, geo, active, sl, sliding_mu, kn,
                           cfg.contacts.tangential_stiffness_n_per_m,
                           cfg.robot.joint_stiffness_nm_per_rad)
        if not measured and idx.size:
            if state.effort_nm is not None:
                f = estimate_forces_from_efforts(maps, np.asarray(state.effort_nm), self.wrench_ext)
                forces[idx] = f.reshape(-1, 2)
            elif maps.full_rank:
                forces[idx, 1] = tangential_from_equilibrium(maps, forces[idx, 0], self.wrench_ext)
        t_maps = pc()
        self._remember(q, state, pose, active, forces, maps.M if maps.full_rank else None, diag)
        if not maps.full_rank:
            self._rank_lost_s += dt_meas
            lost = self._rank_lost_s >= cfg.controller.grasp_lost_time_s
            return self._hold(
                diag, TickStatus.GRASP_RANK if lost else TickStatus.GRASP_UNSETTLED,
                f"G K Gᵀ is rank-deficient for {self._rank_lost_s:.3f} s (cond "
                f"{maps.h_condition:.2e}, {idx.size} active, {int(sliding.sum())} sliding): "
                "object motion indeterminate", state, t0)
        if self.goal is None or self._weights is None:
            return self._hold(diag, TickStatus.NO_GOAL, "no goal", state, t0)

        goal, w = self.goal, self._weights
        e_q, e_o = goal_errors(q, pose, goal.q_rad, goal.object_pose)
        V = lyapunov(e_q, e_o, w)
        diag.lyapunov = V
        diag.distance_to_goal = float(np.sqrt(e_q @ e_q + e_o[:2] @ e_o[:2]
                                              + (cfg.object.radius_m * e_o[2]) ** 2))
        if self._at_goal(e_q, e_o):
            self._stalled_s = 0.0
            return self._hold(diag, TickStatus.AT_GOAL, "goal reached", state, t0)

        a = lyapunov_gradient(e_q, e_o, maps.M, w)
        W = squeeze_metric(maps.F, maps.K, cfg.controller.squeeze_metric_weight)
        c = cfg.controller
        if self.field == "naive":
            fo = naive_field(a, c.gain_per_s)
        else:
            fo = perturbed_field(a, V, maps.M, W, c.gain_per_s, c.decay_per_s, c.rho_low,
                                 c.rho_high, c.pinv_damping)
        diag.rho = fo.rho
        self.last_field_u = fo.u_rad_s
        t_field = pc()
        lower = np.maximum(-self.velocity_max_rad_s, (self.q_min_rad - q) / self.dt_s)
        upper = np.minimum(self.velocity_max_rad_s, (self.q_max_rad - q) / self.dt_s)
        lower = np.minimum(lower, 0.0)
        upper = np.maximum(upper, 0.0)
        data = QPData(
            u_rad_s=fo.u_rad_s, W=W, active_index=idx, sliding=sliding,
            forces_n=forces[idx], F=maps.F, D=maps.D, M=maps.M, a=a, V=V,
            dq_lower_rad_s=lower, dq_upper_rad_s=upper,
        )
        self.qp.assemble(data)
        t_asm = pc()
        try:
            sol = self._solve()
        except SolverError as err:
            return self._hold(diag, TickStatus.SOLVER_FAILURE, str(err), state, t0)
        t_solve = pc()
        dq = np.clip(sol.dq_rad_s, lower, upper)
        diag.lyapunov_rate = float(a @ dq)
        diag.chi = incompatibility(dq, maps.J, maps.K, maps.F)
        pred = forces.copy()
        pred[idx] += (self.dt_s * (maps.F @ dq)).reshape(-1, 2)
        diag.predicted_forces_n = pred
        command = self._finish(sol, dq, dt_meas, diag, state, t0)
        self.last_stage_times = {
            "kinematics": t_kin - t0, "geometry": t_geo - t_kin, "maps": t_maps - t_geo,
            "field": t_field - t_maps, "qp_assembly": t_asm - t_field,
            "solve": t_solve - t_asm, "post": pc() - t_solve}
        return command

    def _at_goal(self, e_q: np.ndarray, e_o: np.ndarray) -> bool:
        g = self.goal
        assert g is not None
        ok = True
        if g.q_rad is not None:
            ok &= bool(np.max(np.abs(e_q)) <= g.tolerance_q_rad)
        if g.object_pose is not None:
            ok &= bool(np.linalg.norm(e_o[:2]) <= g.tolerance_pos_m)
            ok &= bool(abs(e_o[2]) <= g.tolerance_theta_rad)
        return ok

    def _hold(self, diag: Diagnostics, status: TickStatus, reason: str, state: RobotState,
              t0: float) -> Command:
        if status != TickStatus.STALLED:
            self.last_field_u = np.zeros(self.n_joints)
        diag.status = status
        diag.reason = reason
        diag.tick_time_s = time.perf_counter() - t0
        return Command(np.zeros(self.n_joints), Mode.HOLD, diag, state.seq)
