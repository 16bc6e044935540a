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
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium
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


def free_direction(cfg: SceneConfig, robot: RobotModel | None = None) -> np.ndarray:
    """Unit object twist direction (vx, vy, ω·R normalised) moved without squeeze."""
    robot = robot or load_robot(cfg)
    eq = initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                             np.asarray(cfg.grasp.q_init_rad), np.asarray(cfg.object.pose_init))
    maps = sticking_maps_at(robot, eq.q_rad, eq.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)
    basis = kernel_basis(maps.F, tol=1e-6)
    if basis.shape[1] == 0:
        raise ValueError("the grasp has no squeeze-free motion")
    twist = maps.M @ basis[:, 0]
    scale = np.array([1.0, 1.0, cfg.object.radius_m])
    twist = twist / np.linalg.norm(twist * scale)
    return twist if twist[np.argmax(np.abs(twist[:2]))] > 0 else -twist


def reachable_object_goal(cfg: SceneConfig, distance_m: float = 0.025,
                          robot: RobotModel | None = None) -> Goal:
    """Object goal ``distance_m`` along the free direction from the settled grasp."""
    robot = robot or load_robot(cfg)
    eq = initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                             np.asarray(cfg.grasp.q_init_rad), np.asarray(cfg.object.pose_init))
    d = free_direction(cfg, robot)
    return Goal(object_pose=eq.object_pose + distance_m * d)
