"""Named goals on a scene, used by tests, the demo and the experiments.

- :func:`squeeze_goal`: the arms close on the object (joint goal) along the grasp's
  **squeeze direction** (:func:`squeeze_direction`): a joint motion that does not
  move the object (``u ∈ ker M``) and raises every touching contact's normal force
  (``(F u)_n > 0``, so ``u`` lies in the range of ``F``'s normal rows). Reaching it
  needs pure squeeze: the naive field crushes the object, the QP controller must stop
  with "no jamming-free progress". Any enclosure has one — any number of arms, any
  layout — as long as the contacts surround the disc.
- :func:`free_direction` / :func:`reachable_object_goal`: the object moved along its
  squeeze-free direction ``M ker F`` — the one rigid motion a hyperstatic enclosure
  allows at the initial grasp.

Everything is evaluated at the settled initial grasp with every touching contact
sticking (:func:`~wamqp.model.grasp.sticking_maps_at`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from wamqp.config import SceneConfig
from wamqp.control.types import Goal
from wamqp.exceptions import InvalidGoalError, ModelError
from wamqp.model.equilibrium import Equilibrium, StaticSolver, contact_law, initial_equilibrium
from wamqp.model.grasp import GraspMaps, kernel_basis, sticking_maps_at
from wamqp.model.robot import RobotModel, load_robot


def _settled(cfg: SceneConfig, robot: RobotModel) -> tuple[Equilibrium, GraspMaps]:
    """The initial grasp in static equilibrium and its sticking maps."""
    eq = initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                             np.asarray(cfg.grasp.q_init_rad), np.asarray(cfg.object.pose_init))
    maps = sticking_maps_at(robot, eq.q_rad, eq.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)
    return eq, maps


def squeeze_direction(cfg: SceneConfig, robot: RobotModel | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Unit joint direction ``û`` that squeezes, and its normal-force rates [N/rad].

    With ``N`` an orthonormal basis of ``ker M`` and ``F_n`` the normal rows of ``F``
    (touching contacts), the direction is the max–min squeeze, a small LP::

        max t   s.t.   F_n N c ≥ t 𝟙,   −1 ≤ c ≤ 1;       û = N c / ‖N c‖

    i.e. the object-fixed joint motion whose *weakest* normal-force increase is
    largest. Raises :class:`ModelError` when ``t ≤ 0``: the contacts do not enclose
    the disc, so no motion can squeeze them all without moving it.
    """
    robot = robot or load_robot(cfg)
    _, maps = _settled(cfg, robot)
    return max_min_squeeze(maps.M, maps.F[0::2])


def max_min_squeeze(M: np.ndarray, F_n: np.ndarray, *, object_fixed: bool = True
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The LP of :func:`squeeze_direction` on given maps (any dimension): ``M`` joint
    velocity → object twist, ``F_n`` the normal-force rows of ``F`` [N/rad]; returns
    ``(û, F_n û)``. ``object_fixed=False`` drops the restriction to ``ker M`` (``N`` the
    joints that move a contact): the object may then move as it settles, ``F`` already
    counts that. The Baxter box needs it: no object-fixed motion of its four links
    raises any normal force without lowering another.
    Raises :class:`ModelError` when no (object-fixed) motion squeezes."""
    if object_fixed:
        N = kernel_basis(M, tol=1e-9)
    else:
        moves = np.abs(F_n).max(axis=0) > 1e-9 * max(1.0, float(np.abs(F_n).max()))
        N = np.eye(F_n.shape[1])[:, moves]
    A = F_n @ N
    if N.shape[1] == 0 or A.shape[0] == 0:
        raise ModelError("the grasp has no object-fixed joint motion to squeeze with",
                         field="grasp.q_init_rad")
    d, k = N.shape[1], A.shape[0]
    res = linprog(np.r_[np.zeros(d), -1.0], A_ub=np.c_[-A, np.ones(k)], b_ub=np.zeros(k),
                  bounds=[(-1.0, 1.0)] * d + [(None, None)], method="highs")
    if not res.success or res.x[-1] <= 1e-9 * max(1.0, float(np.abs(A).max())):
        raise ModelError("no object-fixed joint motion raises every contact force: the "
                         "contacts do not enclose the object", field="grasp.q_init_rad")
    u = N @ res.x[:d]
    u /= np.linalg.norm(u)
    return u, F_n @ u


def squeeze_goal(cfg: SceneConfig, robot: RobotModel | None = None, *,
                 overshoot: float = 2.5, min_tolerances: float = 3.0) -> Goal:
    """Joint goal ``q_init + s û`` along :func:`squeeze_direction`.

    ``s`` [rad] is where the linear prediction ``f_n + s (F_n û)`` puts the *weakest*
    contact at ``overshoot × force_max_n``: every contact far outside the window, so
    the goal is reachable only by crushing. The prediction ignores the geometric
    stiffness of the preload, which stiffens the enclosure: on the default scene
    (``s = 0.12`` rad) 62 and 135 N are predicted, the naive field reaches 100 and
    166 N in 5 s while the disc moves 3.5 mm. A stiff enclosure would put such a goal
    within a joint tolerance of the start, so ``s`` is at least what moves the
    largest joint by ``min_tolerances × service.goal_tolerance_q_rad``.
    Clipped into the joint limits less ``robot.position_margin_rad``.
    """
    robot = robot or load_robot(cfg)
    eq, _ = _settled(cfg, robot)
    u, rates = squeeze_direction(cfg, robot)
    return squeeze_goal_along(cfg, robot, u, rates, eq.forces_n, overshoot=overshoot,
                              min_tolerances=min_tolerances)


def squeeze_goal_along(cfg: SceneConfig, robot: RobotModel, u: np.ndarray, rates: np.ndarray,
                       forces_n: np.ndarray, *, overshoot: float = 2.5,
                       min_tolerances: float = 3.0) -> Goal:
    """The joint goal of :func:`squeeze_goal` along a given squeeze direction ``u`` with
    normal-force rates ``rates`` [N/rad] of the touching contacts, from the settled
    forces ``forces_n`` (k, 2 or 3) [N] (planar and spatial scenes alike)."""
    fn = forces_n[forces_n[:, 0] > 0.0, 0]
    s = float(np.max((overshoot * cfg.grasp.force_max_n - fn) / rates))
    s = max(s, min_tolerances * cfg.service.goal_tolerance_q_rad / float(np.abs(u).max()))
    margin = cfg.robot.position_margin_rad
    q = np.clip(np.asarray(cfg.grasp.q_init_rad, dtype=float) + s * u,
                robot.q_min_rad + margin, robot.q_max_rad - margin)
    return Goal(q_rad=q)


def free_direction(cfg: SceneConfig, robot: RobotModel | None = None) -> np.ndarray:
    """Unit object twist direction ``t`` (vx, vy, ω) the settled grasp allows without squeeze.

    With ``M`` (joint velocity → object twist) and ``F`` (joint velocity → contact
    force rate) at the settled grasp, the joint motions that change no contact force
    are ``ker F``; the object moves along ``t ∝ M v`` for ``v ∈ ker F`` (the first
    basis vector when the kernel has several). ``t`` is scaled so that
    ``‖(t_x, t_y, R t_θ)‖ = 1`` (R the object radius: a unit of arc length at the rim
    weighs as a metre) and signed so its larger translation component is positive.
    Raises :class:`~wamqp.exceptions.ModelError` naming ``grasp.q_init_rad`` when
    ``ker F`` is empty.
    """
    robot = robot or load_robot(cfg)
    _, maps = _settled(cfg, robot)
    return _free_twist(maps, cfg.object.radius_m)


def _free_twist(maps: GraspMaps, radius_m: float) -> np.ndarray:
    basis = kernel_basis(maps.F, tol=1e-6)
    if basis.shape[1] == 0:
        raise ModelError(f"the grasp has no squeeze-free motion (dim ker F = 0 with "
                         f"{maps.F.shape[0] // 2} sticking contacts on {maps.F.shape[1]} "
                         "joints): it can only roll or slide; `wamqp grasp --links` with "
                         "fewer links gives one", field="grasp.q_init_rad")
    twist = maps.M @ basis[:, 0]
    scale = np.array([1.0, 1.0, radius_m])
    twist = twist / np.linalg.norm(twist * scale)
    return twist if twist[np.argmax(np.abs(twist[:2]))] > 0 else -twist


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
    eq, maps = _settled(cfg, robot)
    pose = eq.object_pose + float(distance_m) * _free_twist(maps, cfg.object.radius_m)
    offset_m = float(np.linalg.norm(pose[:2] - np.asarray(cfg.object.pose_init[:2])))
    limit_m = cfg.controller.object_goal_radius_m
    if offset_m > limit_m:
        raise InvalidGoalError(
            f"{distance_m} m along the free direction puts the object {offset_m:.3f} m from "
            f"object.pose_init, outside controller.object_goal_radius_m = {limit_m} m",
            field="distance_m")
    return Goal(object_pose=pose)
