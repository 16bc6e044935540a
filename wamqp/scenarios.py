"""Named goals on a scene, used by tests, the demo and the experiments.

- :func:`squeeze_goal`: the arms close on the object (joint goal). Reaching it would
  need pure squeeze: the naive field crushes the object, the QP controller must stop
  with "no jamming-free progress".
- :func:`free_direction` / :func:`reachable_object_goal`: the object moved along its
  squeeze-free direction ``M ker F`` — the one rigid motion a hyperstatic enclosure
  allows at the initial grasp.
"""

from __future__ import annotations

import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.types import Goal
from wamqp.exceptions import InvalidGoalError
from wamqp.model.equilibrium import Equilibrium, StaticSolver, contact_law, initial_equilibrium
from wamqp.model.grasp import kernel_basis, sticking_maps_at
from wamqp.model.robot import RobotModel, load_robot


def squeeze_goal(cfg: SceneConfig, robot: RobotModel | None = None,
                 closing_rad: tuple[float, float, float] = (0.10, -0.10, -0.30)) -> Goal:
    """Each arm closes by ``closing_rad`` (mirrored for mirrored arms): a joint goal.

    Arms are the URDF's kinematic chains; the closing offset alternates sign per
    chain, which is the mirror for the default two-arm system.
    """
    robot = robot or load_robot(cfg)
    q0 = np.asarray(cfg.grasp.q_init_rad, dtype=float)
    offset = np.zeros(robot.n_joints)
    model = robot.model
    chain, pos, sign = -1, 0, 1.0
    for jid in range(1, model.njoints):
        if model.parents[jid] == 0:  # a new chain starts at the root
            chain += 1
            pos = 0
            sign = 1.0 if chain % 2 == 0 else -1.0
        if pos < len(closing_rad):
            offset[model.joints[jid].idx_q] = sign * closing_rad[pos]
        pos += 1
    return Goal(q_rad=q0 + offset)


def _settled_grasp(cfg: SceneConfig, robot: RobotModel) -> Equilibrium:
    """The static equilibrium the scene's initial grasp settles into."""
    return initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                               np.asarray(cfg.grasp.q_init_rad),
                               np.asarray(cfg.object.pose_init))


def _free_direction_at(cfg: SceneConfig, robot: RobotModel, eq: Equilibrium) -> np.ndarray:
    maps = sticking_maps_at(robot, eq.q_rad, eq.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)
    basis = kernel_basis(maps.F, tol=1e-6)
    if basis.shape[1] == 0:
        raise InvalidGoalError("the grasp has no squeeze-free motion", field="distance_m")
    twist = maps.M @ basis[:, 0]
    scale = np.array([1.0, 1.0, cfg.object.radius_m])
    twist = twist / np.linalg.norm(twist * scale)
    return twist if twist[np.argmax(np.abs(twist[:2]))] > 0 else -twist


def free_direction(cfg: SceneConfig, robot: RobotModel | None = None) -> np.ndarray:
    """Unit object twist direction ``t`` (vx, vy, ω) the settled grasp allows without squeeze.

    With ``M`` (joint velocity → object twist) and ``F`` (joint velocity → contact
    force rate) at the settled grasp, the joint motions that change no contact force
    are ``ker F``; the object moves along ``t ∝ M v`` for ``v ∈ ker F`` (the first
    basis vector when the kernel has several). ``t`` is scaled so that
    ``‖(t_x, t_y, R t_θ)‖ = 1`` (R the object radius: a unit of arc length at the rim
    weighs as a metre) and signed so its larger translation component is positive.
    Raises :class:`~wamqp.exceptions.InvalidGoalError` when ``ker F`` is empty.
    """
    robot = robot or load_robot(cfg)
    return _free_direction_at(cfg, robot, _settled_grasp(cfg, robot))


def reachable_object_goal(cfg: SceneConfig, distance_m: float = 0.025,
                          robot: RobotModel | None = None) -> Goal:
    """Object goal ``x₀ + d·t``: ``d = distance_m`` [m] along the squeeze-free direction.

    ``x₀`` is the object pose of the settled grasp and ``t`` is :func:`free_direction`
    (unit in ``(x, y, R θ)``, so ``d`` is the arc length of the pose change, in metres).
    The sign of ``d`` picks the direction. The goal is the tangent step, exact to first
    order. For the default scene, 1–3 cm succeed with every force inside the window
    (docs/results.md). ``d`` must be finite, and the goal's position must stay within
    ``controller.object_goal_radius_m`` of ``object.pose_init``, the workspace the
    controller accepts. Otherwise this raises
    :class:`~wamqp.exceptions.InvalidGoalError` naming ``distance_m``.
    """
    if not np.isfinite(distance_m):
        raise InvalidGoalError("must be a finite number of metres", field="distance_m")
    robot = robot or load_robot(cfg)
    eq = _settled_grasp(cfg, robot)
    pose = eq.object_pose + float(distance_m) * _free_direction_at(cfg, robot, eq)
    offset_m = float(np.linalg.norm(pose[:2] - np.asarray(cfg.object.pose_init[:2])))
    limit_m = cfg.controller.object_goal_radius_m
    if offset_m > limit_m:
        raise InvalidGoalError(
            f"{distance_m} m along the free direction puts the object {offset_m:.3f} m from "
            f"object.pose_init, outside controller.object_goal_radius_m = {limit_m} m",
            field="distance_m")
    return Goal(object_pose=pose)
