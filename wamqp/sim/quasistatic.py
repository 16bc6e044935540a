"""Quasi-static simulated plant: the embedded-default hardware-bridge stand-in.

Each step integrates the commanded joint velocities into the servo references (with
an optional first-order actuator lag), then solves the *nonlinear* static
equilibrium of the penetration forces for the object pose and the actual joint
positions (servo deflection), with stick/slip per contact
(:class:`~wamqp.model.equilibrium.StaticSolver`). It never uses the controller's
linearised maps to move the object, so it can catch the controller's mistakes.

A spatial scene (``dimension = 3``) is the same plant on the 3-D statics under gravity
(:class:`~wamqp.model.spatial_statics.SpatialStaticSolver`): the object pose is then
position and unit quaternion ``(x, y, z, qx, qy, qz, qw)`` and the forces per candidate
link ``(f_n, f_t1, f_t2)`` [N] in the solver's contact frames.

By default the steps run Newton on a compiled residual with its exact Jacobian
(:class:`~wamqp.model.equilibrium.CompiledStaticSolver`, ≈ 7× faster: a 1 kHz bridge
keeps real time); every result is still checked against the numpy residual, and
``compiled=False`` (or a machine without a C compiler) solves with numpy only.

Interface shared with every plant (quasi-static, MuJoCo): ``reset()``,
``step(dq_cmd_rad_s, dt_s)``, ``stop_joints()``, ``measure(stamp_s) -> RobotState``,
``n_joints``, ``link_names``.
"""

from __future__ import annotations

import logging

import numpy as np
import pinocchio as pin

from wamqp.config import SceneConfig
from wamqp.control.types import RobotState
from wamqp.model.equilibrium import (
    CompiledStaticSolver,
    Equilibrium,
    StaticSolver,
    contact_law,
    initial_equilibrium,
)
from wamqp.model.robot import RobotModel, load_robot
from wamqp.model.spatial_statics import SpatialEquilibrium, SpatialStaticSolver

log = logging.getLogger("wamqp.sim")


class QuasiStaticSim:
    """Plant on the nonlinear quasi-static model (see module docstring)."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel | None = None,
                 stiffness_scale: float | None = None, *, compiled: bool = True) -> None:
        self.cfg = cfg
        self.spatial = int(cfg.dimension) == 3
        self.robot = robot if robot is not None else load_robot(cfg, spatial=self.spatial)
        scale = cfg.sim.stiffness_scale if stiffness_scale is None else stiffness_scale
        self.solver: StaticSolver | SpatialStaticSolver
        if self.spatial:
            from wamqp.model.spatial_grasp import object_geometry
            from wamqp.model.spatial_statics import LineContactGeometry, spatial_contact_law

            # line contacts at their centre of pressure: a forearm turning flat on a face
            # keeps a continuous contact (spatial_statics, "Line contacts")
            self.solver = SpatialStaticSolver(
                self.robot, LineContactGeometry(object_geometry(cfg, self.robot)),
                spatial_contact_law(cfg, scale))
        else:
            law = contact_law(cfg, scale)
            self.solver = (CompiledStaticSolver(self.robot, law) if compiled
                           else StaticSolver(self.robot, law))
        if self.spatial:
            # a spatial step that does not converge in 4 substeps rarely does in 64, each
            # a full Newton budget on 14 joints (≈ 1 s a tick): keep its residual
            # (≈ 1e-4 N on Baxter, counted in unconverged_steps) and go on
            self.max_depth = 2
        self.link_names = list(self.robot.link_names)
        self._rng = np.random.default_rng(cfg.sim.seed)
        self.reset()

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    def reset(self) -> None:
        """Back to the configured initial grasp, object settled in equilibrium."""
        q_init = np.asarray(self.cfg.grasp.q_init_rad, dtype=float)
        self.state: Equilibrium | SpatialEquilibrium
        if self.spatial:
            from wamqp.model.spatial_grasp import nominal_pose
            from wamqp.model.spatial_statics import initial_equilibrium as spatial_initial

            self.state = spatial_initial(self.solver, q_init, *nominal_pose(self.cfg))
        else:
            self.state = initial_equilibrium(self.solver, q_init,
                                             np.asarray(self.cfg.object.pose_init))
        self.time_s = 0.0
        #: Steps whose equilibrium residual stayed above ``accept_residual``.
        self.unconverged_steps = 0
        self._dq_applied = np.zeros(self.n_joints)
        self._dq_measured = np.zeros(self.n_joints)
        self._ddq_measured = np.zeros(self.n_joints)

    def step(self, dq_cmd_rad_s: np.ndarray, dt_s: float) -> Equilibrium | SpatialEquilibrium:
        """Advance by ``dt_s`` with commanded joint velocities [rad/s]."""
        dq_cmd = np.asarray(dq_cmd_rad_s, dtype=float)
        if dq_cmd.shape != (self.n_joints,) or not np.all(np.isfinite(dq_cmd)):
            dq_cmd = np.zeros(self.n_joints)  # a plant never integrates garbage
        lag = self.cfg.sim.actuator_lag_s
        if lag > 0.0:
            self._dq_applied += (dq_cmd - self._dq_applied) * (dt_s / (lag + dt_s))
        else:
            self._dq_applied = dq_cmd
        prev = self.state
        q_ref = np.clip(prev.q_ref_rad + dt_s * self._dq_applied,
                        self.robot.q_min_rad, self.robot.q_max_rad)
        self.state = self._solve_bisecting(prev, q_ref, depth=0)
        dq = (self.state.q_rad - prev.q_rad) / dt_s
        self._ddq_measured = (dq - self._dq_measured) / dt_s
        self._dq_measured = dq
        self.time_s += dt_s
        return self.state

    #: Largest equilibrium residual accepted without bisecting the step [N, N·m].
    accept_residual = 1e-7
    #: Bisection depth limit (a step is split into at most 2**depth substeps).
    max_depth = 6

    def _solve_bisecting(self, prev, q_ref: np.ndarray, depth: int):
        """Solve; if Newton stalls (stick/slip switching in a large step), halve the step.

        The incremental friction model is path-dependent, so a failed step is redone as
        two half steps rather than accepted with a residual force imbalance.
        """
        eq = (self.solver.step(q_ref, prev, check=False) if self.spatial
              else self.solver.solve(q_ref, prev, check=False))
        if eq.residual <= self.accept_residual or depth >= self.max_depth:
            if eq.residual > self.accept_residual:
                if self.unconverged_steps == 0:
                    log.warning("equilibrium not converged after %d bisections: residual "
                                "%.3g N kept (counted in unconverged_steps)", depth,
                                eq.residual)
                self.unconverged_steps += 1
            return eq
        mid = 0.5 * (prev.q_ref_rad + q_ref)
        half = self._solve_bisecting(prev, mid, depth + 1)
        return self._solve_bisecting(half, q_ref, depth + 1)

    def stop_joints(self) -> None:
        """Watchdog action: servo references stop where they are."""
        self._dq_applied = np.zeros(self.n_joints)

    @property
    def effort_nm(self) -> np.ndarray:
        """Joint torques [N·m] as a torque sensor on a real arm reads them: the servo's
        spring ``K_θ (q_ref − q)``, which balances the contacts (``Jᵀ f``), plus the
        arms' own rigid-body torque ``M(q) q̈ + c(q, q̇) + g(q)`` at the measured
        ``q̇, q̈`` (Pinocchio's RNEA; zero gravity torque for a planar rig in the
        horizontal plane). The statics move nothing by it; a controller estimating
        forces from efforts must take it back off (``controller.effort_inertia``)."""
        kth = self.solver.law.joint_stiffness_nm_per_rad
        q = self.state.q_rad
        arm = pin.rnea(self.robot.model, self.robot.data, q, self._dq_measured,
                       self._ddq_measured)
        return kth * (self.state.q_ref_rad - q) + arm

    def true_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q, object_pose, forces)`` of the plant, without noise (for logs); a spatial
        pose is ``(x, y, z, qx, qy, qz, qw)``, spatial forces ``(f_n, f_t1, f_t2)``."""
        st = self.state
        return st.q_rad.copy(), st.object_pose.copy(), st.forces_n.copy()

    def measure(self, stamp_s: float, seq: int = 0) -> RobotState:
        """What the bridge publishes: noisy q, dq, effort; pose and forces if enabled."""
        sim = self.cfg.sim
        noise = sim.joint_noise_rad * self._rng.standard_normal(self.n_joints) \
            if sim.joint_noise_rad > 0 else 0.0
        return RobotState(
            stamp_s=stamp_s,
            q_rad=self.state.q_rad + noise,
            dq_rad_s=self._dq_measured.copy(),
            effort_nm=self.effort_nm,
            object_pose=self.state.object_pose.copy() if sim.publish_object else None,
            contact_forces_n=self.state.forces_n.copy() if sim.publish_forces else None,
            seq=seq,
        )


def numpy_plant(cfg: SceneConfig) -> QuasiStaticSim:
    """The plant on the numpy Newton only (``wamqp sim --plant-factory
    wamqp.sim.quasistatic:numpy_plant``): the reference, ≈ 7× slower a step."""
    return QuasiStaticSim(cfg, compiled=False)
