"""Validity of a full system state for the planner (DESIGN §6).

A plant state (an :class:`~wamqp.model.equilibrium.Equilibrium`: actual joints ``q``,
object pose ``x_o``, contact forces) is **valid** when

1. clearance ≥ ``d_safe``: every link capsule and the held disc keep ``d_safe`` [m]
   from every obstacle, and capsules on different arms keep ``d_safe`` from each other
   (:func:`~wamqp.planner.obstacles.clearance`);
2. joints inside the URDF limits: ``q_min ≤ q ≤ q_max`` [rad];
3. forces inside the window: every touching contact has ``f_n ≤ f_max`` and every
   contact of the grasp (touching in the start state) keeps ``f_n ≥ f_min`` [N];
4. the grasp holds: at least the grasp's contacts are touching, so ``G K Gᵀ`` keeps
   the rank it had (the controller additionally reports ``GRASP_RANK`` holds, which
   the rollout treats as invalid);
5. the plant's static equilibrium converged (residual ≤ 1e-3 N, finite pose) — tested
   first: the pose and forces of an unconverged state are not an equilibrium, so a
   failed test 1–4 there would only name a symptom.

A spatial scene (``dimension = 3``) takes the same tests with the clearance of
:class:`~wamqp.planner.spatial_obstacles.SpatialDistance` (coal's distances between
the link capsules, the held object at its pose and sphere/box/capsule obstacles, and
between capsules on different arms).

:class:`StateChecker` bundles what these tests need; :meth:`StateChecker.check` is a
pure function of the state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wamqp.config import SceneConfig
from wamqp.model.equilibrium import Equilibrium
from wamqp.model.primitives import primitive_from_config
from wamqp.model.robot import RobotModel
from wamqp.planner.obstacles import Clearance, Obstacle, chain_ids, clearance, self_collision_pairs
from wamqp.planner.spatial_obstacles import SpatialDistance, SpatialObstacle


@dataclass(frozen=True)
class Verdict:
    """Outcome of one validity check: ``ok``, a reason when not, and the clearance [m]."""

    ok: bool
    reason: str
    clearance: Clearance
    max_force_n: float


class StateChecker:
    """Validity of plant states for one scene, obstacle set and safety margin."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel,
                 obstacles: Sequence[Obstacle] | Sequence[SpatialObstacle],
                 d_safe_m: float, grasp_contacts: np.ndarray) -> None:
        self.cfg = cfg
        self.robot = robot
        self.obstacles = list(obstacles)
        self.d_safe_m = float(d_safe_m)
        self.grasp_contacts = np.asarray(grasp_contacts, dtype=bool)
        joint_ids = [c.joint_id for c in robot.capsules]
        self.pairs = self_collision_pairs(chain_ids(list(robot.model.parents), joint_ids))
        self.force_min_n = cfg.grasp.force_min_n
        self.force_max_n = cfg.grasp.force_max_n
        self.spatial: SpatialDistance | None = None
        if int(cfg.dimension) == 3:
            lengths = np.array([np.linalg.norm(c.p1_local_m - c.p0_local_m)
                                for c in robot.capsules])
            self.spatial = SpatialDistance(self.obstacles, robot.radius_m, lengths,
                                           primitive_from_config(cfg.object))

    def clearance_of(self, state: Equilibrium) -> Clearance:
        """Clearance [m] of a plant state."""
        kin = state.kinematics
        if self.spatial is not None:
            return self.spatial.clearance(kin.seg_a_m, kin.seg_b_m, state.object_pose,
                                          self.pairs)
        return clearance(kin.seg_a_m, kin.seg_b_m, self.robot.radius_m,
                         state.object_pose[:2], self.cfg.object.radius_m,
                         self.obstacles, self.pairs)

    def check(self, state: Equilibrium) -> Verdict:
        """Apply tests 1–5 of the module docstring to ``state`` (5 first)."""
        cl = self.clearance_of(state)
        fn = state.forces_n[:, 0]
        fmax = float(fn.max()) if fn.size else 0.0
        if not np.isfinite(state.object_pose).all() or not np.isfinite(state.residual) \
                or state.residual > 1e-3:
            # first: an unconverged state's pose and forces are no equilibrium, so the
            # tests below would name a symptom (measured on baxter_post at 25 Hz: a
            # 40-iteration solve left the box 3 cm off with two contacts at 0 N, and
            # the verdict read "grasp lost")
            return Verdict(False, f"plant equilibrium not converged (residual "
                           f"{float(state.residual):.3g} N)", cl, fmax)
        if cl.min_m < self.d_safe_m:
            return Verdict(False, f"clearance {cl.min_m * 1e3:.1f} mm < d_safe "
                           f"{self.d_safe_m * 1e3:.1f} mm ({cl.what})", cl, fmax)
        q = state.q_rad
        if np.any(q < self.robot.q_min_rad) or np.any(q > self.robot.q_max_rad):
            return Verdict(False, "joint limit", cl, fmax)
        if fmax > self.force_max_n:
            return Verdict(False, f"normal force {fmax:.2f} N > {self.force_max_n} N", cl, fmax)
        g = fn[self.grasp_contacts]
        if g.size and float(g.min()) < self.force_min_n:
            return Verdict(False, f"grasp contact force {float(g.min()):.2f} N < "
                           f"{self.force_min_n} N (grasp lost)", cl, fmax)
        return Verdict(True, "", cl, fmax)
