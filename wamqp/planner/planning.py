"""``plan(cfg, goal, obstacles, budget_iterations=…, seed=…) -> Plan``: waypoints around
obstacles.

Pipeline:

1. validate the obstacles (:func:`~wamqp.planner.obstacles.parse_obstacles`), the goal
   (the controller's own checks) and the start state (clearance ≥ ``d_safe``);
   an object goal within ``d_safe`` of an obstacle fails at once;
2. grow a closed-loop RRT (:mod:`wamqp.planner.rrt`) for at most
   ``budget_iterations`` iterations on the planning model
   (controller and plant at ``rate_hz``) with the inflated margin
   ``d_safe + plan_margin`` — the margin absorbs the small differences between a
   reset-per-edge rollout and the daemon's continuous controller;
3. **shortcut** the root→goal path: from the current state, re-run the controller
   toward the waypoint of the farthest later node first; the first one reached
   replaces the waypoints in between (a bounded number of attempts, so the result
   does not depend on CPU speed);
4. the waypoints are the tracked goals of the chain (the last one is the final goal
   with its own tolerances); the daemon tracks them in turn, switching on
   ``AT_GOAL`` (``V_k ≤ ε_k`` in the tolerance sense);
5. **re-execute at the daemon's rate** (``verify``, default on): the waypoints are
   run by :func:`execute` at the planning rate and then with the controller and plant
   at the scene's own ``controller.rate_hz`` (500 Hz), against ``d_safe`` itself —
   the run the daemon will make. If either leaves ``d_safe`` or the force window,
   the tree's own (unshortcut) waypoints are tried the same way; if those fail too,
   the goal node is dropped and the search goes on within its budget. So a returned
   plan is one that executed at the daemon's rate, not only at the planning rate.

:func:`execute` runs a waypoint list the way the daemon does (one controller, not
reset between waypoints) and reports clearance and forces at every tick.

**Spatial scenes** (``dimension = 3``) take the same pipeline: obstacles are spheres,
boxes and capsules (:mod:`wamqp.planner.spatial_obstacles`, coal distances), poses
``[x, y, z, qx, qy, qz, qw]``, the plant the 3-D quasi-static one; an obstacle within
``d_safe`` of the object or the links at the start, or of the object at the goal, is
refused with a :class:`ConfigError` naming ``obstacles.<i>``.

**Budgets are counts, not seconds.** The search stops after ``budget_iterations``
RRT iterations and the shortcut phase after ``shortcut_attempts`` runs, so the same
seed gives the same plan (or the same failure) on a fast machine, a slow one, or a
loaded one. Iterations rather than rollouts or ticks: they are the unit the search's
random stream advances in (one sample per iteration), so a budget of ``N`` means "the
first ``N`` samples of this seed", and each costs a bounded amount of work (at most
three rollouts of ``edge_horizon_s``). ``wall_limit_s`` (default
:data:`DEFAULT_WALL_LIMIT_S`) is only an outer guard against a runaway search; the
wall time used is reported next to the counts, never instead of them.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.types import Goal, RobotState
from wamqp.exceptions import ConfigError, PlanningError
from wamqp.model.equilibrium import Equilibrium, StaticSolver, contact_law, initial_equilibrium
from wamqp.model.grasp import kernel_basis, sticking_maps_at
from wamqp.model.robot import RobotModel, load_robot
from wamqp.planner.obstacles import (
    DiscObstacle,
    Obstacle,
    PolygonObstacle,
    disc_obstacle_distance,
    parse_obstacle,
)
from wamqp.planner.rollout import EdgeResult, EdgeRunner, planning_config
from wamqp.planner.rrt import ClosedLoopRRT, Node, RRTOptions, Tree
from wamqp.planner.spatial_obstacles import (
    SpatialObstacle,
    check_obstacles_clear,
    parse_spatial_obstacles,
)
from wamqp.planner.validity import StateChecker
from wamqp.sim.runlog import RunLog

#: Default RRT iteration budget (docs/planner.md, "Benchmark": over 30 seeds of each
#: scene in config/scenes no plan needed more than 60; the margin is for other goals,
#: and an unplannable goal costs the whole budget before it fails).
DEFAULT_BUDGET_ITERATIONS = 200
#: Default outer wall-time guard [s]: only stops a runaway search, never sets the answer.
DEFAULT_WALL_LIMIT_S = 60.0


@dataclass(frozen=True)
class PlannerOptions:
    """Planner parameters (m, s, Hz)."""

    #: Clearance every executed state must keep [m].
    d_safe_m: float = 0.002
    #: Extra clearance required while planning [m].
    plan_margin_m: float = 0.0015
    #: Controller and plant rate of the planning rollouts [Hz].
    rate_hz: float = 12.5
    #: Step-bisection depth of the planning plant (None: the plant's own,
    #: ``QuasiStaticSim.max_depth``). A step that does not converge within it ends the
    #: edge as invalid anyway ("plant equilibrium not converged"); a shallower limit
    #: only stops the planner paying 2**depth static solves to learn that (measured on
    #: Baxter: the first step of a sideways push costs 16 s at depth 6).
    plant_bisection_depth: int | None = None
    #: Newton iteration budget of one static solve of the planning plant (None: the
    #: solver's own, 40). Same reasoning as ``plant_bisection_depth``: a step Newton
    #: has not settled by then is split or ends the edge; a converging step needs
    #: about 10 (measured on Baxter at 25 and 500 Hz, linear rate ≈ 0.12), a
    #: non-converging one cost the full 40 × 10 line-search halvings per solve.
    plant_newton_iterations: int | None = None
    #: Lyapunov slack above ``stall_slack_rad_s`` this long ends an edge [s].
    no_progress_s: float = 0.1
    #: Controller runs tried while shortcutting.
    shortcut_attempts: int = 4
    #: Horizon of one shortcut / execution segment [s].
    segment_horizon_s: float = 6.0
    #: Object-progress stop of the planning rollouts (:mod:`wamqp.planner.rollout`,
    #: step 4): a window [s] (None: off) and the fall of the tolerance-normalised
    #: error it needs.
    stall_window_s: float | None = None
    stall_progress: float = 0.1
    #: Re-execute the waypoints at the scene's controller rate before returning them
    #: (module docstring, step 5).
    verify: bool = True
    rrt: RRTOptions = field(default_factory=RRTOptions)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlannerOptions:
        """From a ``[planner]`` table: top-level keys plus an optional ``rrt`` sub-table."""
        data = dict(data)
        rrt = data.pop("rrt", {})
        return cls(**data, rrt=RRTOptions(**rrt))

    @classmethod
    def for_scene(cls, cfg: SceneConfig, data: dict[str, Any] | None = None
                  ) -> PlannerOptions:
        """The options of a scene: the dataclass defaults, for a spatial scene
        (``dimension = 3``) overridden by :data:`SPATIAL_DEFAULTS`, then by ``data`` (a
        ``[planner]`` table: top-level keys plus an optional ``rrt`` sub-table)."""
        base: dict[str, Any] = {"rrt": {}}
        if int(cfg.dimension) == 3:
            base = {**SPATIAL_DEFAULTS, "rrt": dict(SPATIAL_DEFAULTS["rrt"])}
        data = dict(data or {})
        base["rrt"].update(data.pop("rrt", {}))
        base.update(data)
        return cls.from_dict(base)


#: The planner settings of spatial scenes (docs/planner.md, "Spatial planning"): the
#: daemon's hook and every ``config/scenes/baxter_*`` scene start from these; a scene's
#: ``[planner]`` table overrides them key by key.
SPATIAL_DEFAULTS: dict[str, Any] = {
    "rate_hz": 25.0,
    "plant_bisection_depth": 2,
    "plant_newton_iterations": 15,
    "stall_window_s": 0.3,
    "rrt": {"goal_connect": True, "step_m": 0.008, "edge_horizon_s": 2.0,
            "waypoint_tolerance_pos_m": 0.004, "waypoint_tolerance_theta_rad": 0.05,
            "sample_margin_m": 0.01, "sample_theta_margin_rad": 0.05},
}


@dataclass
class Segment:
    """One waypoint edge: track ``goal`` from ``start`` for ``ticks`` ticks → ``end``."""

    start: Equilibrium
    goal: Goal
    ticks: int
    end: Equilibrium
    trace: np.ndarray  # object poses along the segment (ticks+1, 3)


@dataclass
class Plan:
    """A planned route: waypoints to track in turn, with what produced them."""

    waypoints: list[Goal]
    segments: list[Segment]
    tree: Tree
    start: Equilibrium
    obstacles: list[Obstacle] | list[SpatialObstacle]
    options: PlannerOptions
    planning_cfg: SceneConfig
    seed: int
    #: RRT iterations used (the budget's unit).
    iterations: int
    #: Wall time of the whole plan and of the search alone [s] (reported, not budgeted).
    plan_time_s: float
    search_time_s: float
    rollouts: int
    ticks: int
    #: The daemon-rate re-execution the plan passed (None when ``verify`` is off), its
    #: rate [Hz] and its ticks (all candidate waypoint lists tried).
    verification: Execution | None = None
    verify_rate_hz: float | None = None
    verify_ticks: int = 0

    @property
    def path_length_m(self) -> float:
        """Length of the object's path over the segments [m] (position only)."""
        total = 0.0
        for s in self.segments:
            total += path_length_m(s.trace)
        return total

    def signature(self) -> list[tuple[list[float], int]]:
        """Waypoint poses and tick counts: equal for equal plans (determinism tests)."""
        return [([float(v) for v in s.goal.object_pose], s.ticks)  # type: ignore[union-attr]
                for s in self.segments]


def path_length_m(poses: np.ndarray) -> float:
    """Length of an object path [m]: the position part of a pose sequence (n, 3 or 7)."""
    p = np.asarray(poses, dtype=float)
    dims = 3 if p.shape[1] == 7 else 2
    return float(np.linalg.norm(np.diff(p[:, :dims], axis=0), axis=1).sum())


def start_from_robot_state(cfg: SceneConfig, robot: RobotModel,
                           state: RobotState | None) -> Equilibrium:
    """A plant state for planning from a bridge measurement (or the initial grasp).

    Servo references from :func:`servo_reference`; the object settles in static
    equilibrium from the measured pose (tangential springs start relaxed — the
    measurement does not carry them). A spatial scene solves the 3-D statics (the
    quasi-static plant's solver) the same way.
    """
    if int(cfg.dimension) == 3:
        return _spatial_start(cfg, robot, state)
    solver = StaticSolver(robot, contact_law(cfg))
    if state is None:
        return initial_equilibrium(solver, np.asarray(cfg.grasp.q_init_rad),
                                   np.asarray(cfg.object.pose_init))
    q = np.asarray(state.q_rad, dtype=float)
    q_ref = servo_reference(cfg, robot, state)
    pose = np.asarray(state.object_pose if state.object_pose is not None
                      else cfg.object.pose_init, dtype=float)
    return solver.solve(q_ref, None, q0=q, pose0=pose)


def servo_reference(cfg: SceneConfig, robot: RobotModel, state: RobotState) -> np.ndarray:
    """The servo references [rad] behind a measurement: ``q_ref = q + (τ − τ_arm) / K_θ``.

    A measured effort ``τ`` [N·m] is the whole servo torque (docs/protocol.md; the
    quasi-static plant's ``effort_nm``): the spring ``K_θ (q_ref − q)`` plus the arms'
    own rigid-body torque ``τ_arm = c(q, q̇) + g(q)`` (Pinocchio's RNEA at ``q̈ = 0``:
    one measurement carries no acceleration). Only the spring part says where the
    references are: read with the arms' weight in it, a Baxter shoulder's 56 N·m put
    its reference 70 mrad low and the planning start 3.5 mm below the measured box
    (``g`` is zero on a planar scene, whose joints move in the horizontal plane).
    Without efforts, ``q_ref = q``.
    """
    import pinocchio as pin

    q = np.asarray(state.q_rad, dtype=float)
    if state.effort_nm is None:
        return q
    dq = np.zeros_like(q) if state.dq_rad_s is None else np.asarray(state.dq_rad_s, float)
    arm = pin.rnea(robot.model, robot.data, q, dq, np.zeros_like(q))
    return q + (np.asarray(state.effort_nm, dtype=float) - arm) \
        / cfg.robot.joint_stiffness_nm_per_rad


#: Fixed-point corrections of the pose a spatial planning start closes its grasp at
#: (:func:`_spatial_start`): on the upper-arm grasp two put the rebuilt start on the
#: measured pose to < 1e-5 m; on the forearm + wrist grasp, whose hyperstatic state
#: depends more on its path, they leave 0.3 mm and 1.5 N (eight: 0.05 mm, 0.5 N), against
#: 3.2 mm without them (tests/test_service_planned_e2e.py).
START_POSE_CORRECTIONS = 2


def _spatial_start(cfg: SceneConfig, robot: RobotModel, state: RobotState | None):
    """The spatial plant's state at a measurement: the grasp taken at the servo
    references, then released with the box at the measured pose
    (:func:`wamqp.model.spatial_statics.initial_equilibrium`, the plant's own reset —
    the box hangs on friction, so relaxed springs alone would drop it).

    Released, the box sags from where the grasp closed on it until the tangential
    springs carry its weight (3.2 mm on baxter_table_edge). The measured box has sagged
    already, so closing at its pose would sag it twice: the grasp closes instead at the
    pose the release brings to the measured one, found by :data:`START_POSE_CORRECTIONS`
    fixed-point steps (close higher by the sag, turned back by its rotation)."""
    from wamqp.model.spatial_statics import initial_equilibrium as spatial_initial
    from wamqp.planner.spatial_poses import rotation_of
    from wamqp.sim.quasistatic import QuasiStaticSim

    sim = QuasiStaticSim(cfg, robot=robot)  # reset: the configured grasp
    if state is None:
        return sim.state
    q_ref = servo_reference(cfg, robot, state)
    pose = np.asarray(state.object_pose if state.object_pose is not None
                      else sim.state.object_pose, dtype=float)
    want_p, want_r = pose[:3], rotation_of(pose)
    close_p, close_r = want_p, want_r
    eq = spatial_initial(sim.solver, q_ref, close_p, close_r)
    for _ in range(START_POSE_CORRECTIONS):
        close_p = close_p + (want_p - eq.position_m)
        close_r = want_r @ eq.rotation.T @ close_r
        eq = spatial_initial(sim.solver, q_ref, close_p, close_r)
    return eq


def squeeze_free_motion(cfg: SceneConfig, robot: RobotModel, state: Equilibrium
                        ) -> tuple[int, float]:
    """``(dim ker F, ω/v_x)`` at a plant state: how many joint directions move the
    object without squeezing, and the rolling slope of the first one [rad/m].

    A hyperstatic cradle (4 sticking contacts on 6 joints) has ``dim ker F = 1``: the
    object turns with its translation, ``θ`` follows ``x``; a 3-contact grasp has 3.
    """
    maps = sticking_maps_at(robot, state.q_rad, state.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)
    basis = kernel_basis(maps.F, tol=1e-6)
    if basis.shape[1] == 0:
        return 0, 0.0
    twist = maps.M @ basis[:, 0]
    return int(basis.shape[1]), float(twist[2] / twist[0]) if abs(twist[0]) > 1e-12 else 0.0


def _failure(why: str) -> PlanningError:
    return PlanningError(f"no jamming-free collision-free path found in 0 iterations: {why}")


def check_budget_iterations(value: object, field: str = "budget_iterations") -> int:
    """``value`` if it is a positive integer (RRT iterations), else ``ConfigError(field)``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"must be a positive integer (RRT iterations), got {value!r}",
                          field=field)
    return value


def check_wall_limit(value: object, field: str = "wall_limit_s") -> float:
    """``value`` if it is a positive finite number of seconds, else ``ConfigError(field)``."""
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not 0 < value < float("inf"):
        raise ConfigError(f"must be a positive number of seconds, got {value!r}", field=field)
    return float(value)


def plan(cfg: SceneConfig, goal: Goal, obstacles: Sequence[dict[str, Any] | Obstacle], *,
         budget_iterations: int = DEFAULT_BUDGET_ITERATIONS, seed: int = 0,
         start: Equilibrium | None = None, options: PlannerOptions | None = None,
         wall_limit_s: float = DEFAULT_WALL_LIMIT_S) -> Plan:
    """Plan waypoints from ``start`` (default: the initial grasp) to ``goal``.

    Raises :class:`PlanningError` ("no jamming-free collision-free path found in N
    iterations: …", with the rollouts and wall seconds used) when the iteration budget
    (or the outer ``wall_limit_s`` guard) runs out or the goal is blocked, and
    :class:`~wamqp.exceptions.InvalidGoalError` / ``ConfigError`` for bad input.
    """
    check_budget_iterations(budget_iterations)
    check_wall_limit(wall_limit_s)
    t0 = time.perf_counter()
    opt = options or PlannerOptions.for_scene(cfg)
    spatial = int(cfg.dimension) == 3
    obs_list = _parse_obstacles(obstacles, spatial)
    pcfg = planning_config(cfg, opt.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    prototype = Controller(pcfg, robot=robot)  # never stepped: the runners copy it
    # the controller's own goal checks, on a copy (sharing the robot and the config)
    copy.deepcopy(prototype, memo={id(robot): robot, id(pcfg): pcfg}).set_goal(goal)
    if goal.object_pose is None:
        raise PlanningError("the planner needs an object goal (object pose)", field="object")
    goal_pose = np.asarray(goal.object_pose, dtype=float)
    if not spatial:
        for i, ob in enumerate(obs_list):
            d = disc_obstacle_distance(goal_pose[:2], cfg.object.radius_m, ob)
            if d < opt.d_safe_m:
                raise _failure(f"the goal object pose is {d * 1e3:.1f} mm from obstacle {i} "
                               f"(d_safe {opt.d_safe_m * 1e3:.1f} mm)")
    if start is None:
        start = start_from_robot_state(pcfg, robot, None)
    grasp = start.forces_n[:, 0] >= pcfg.grasp.force_min_n
    exec_checker = StateChecker(pcfg, robot, obs_list, opt.d_safe_m, grasp)
    if exec_checker.spatial is not None:
        kin = start.kinematics
        check_obstacles_clear(exec_checker.spatial, kin.seg_a_m, kin.seg_b_m,
                              start.object_pose, opt.d_safe_m, what="start")
        none = np.zeros((0, 3))
        check_obstacles_clear(exec_checker.spatial, none, none, goal_pose, opt.d_safe_m,
                              what="goal pose")
    v = exec_checker.check(start)
    if not v.ok:
        raise _failure(f"the start state is invalid ({v.reason})")
    checker = StateChecker(pcfg, robot, obs_list, opt.d_safe_m + opt.plan_margin_m, grasp)
    runner = EdgeRunner(pcfg, robot, checker, opt.no_progress_s,
                        bisection_depth=opt.plant_bisection_depth,
                        stall_window_s=opt.stall_window_s, stall_progress=opt.stall_progress,
                        prototype=prototype, newton_iterations=opt.plant_newton_iterations)
    dim, slope = (6, 0.0) if spatial else squeeze_free_motion(pcfg, robot, start)
    rrt_opt = opt.rrt
    if rrt_opt.theta_mode == "auto":
        rrt_opt = dataclasses.replace(rrt_opt, theta_mode="rolling" if dim <= 1 else "box")
    rrt = ClosedLoopRRT(runner, rrt_opt, slope)
    chosen: list[tuple[list[Segment], Execution | None]] = []
    verifier = _Verifier(cfg, runner, obs_list, opt.d_safe_m, start) if opt.verify else None

    def accept(tree: Tree, node: Node) -> bool:
        """Shortcut the path to ``node``; with ``verify``, keep the first waypoint list
        (shortcut, then the tree's own) that executes at the daemon's rate."""
        path = tree.path(node.index)
        shortcut = _shortcut(runner, path, opt)
        if verifier is None:
            chosen.append((shortcut, None))
            return True
        candidates = [shortcut]
        fallback = _tree_segments(path)
        if [s.goal for s in fallback] != [s.goal for s in shortcut]:
            candidates.append(fallback)
        reasons = []
        for segments in candidates:
            ex = verifier.run([s.goal for s in segments], opt.segment_horizon_s)
            if ex.succeeded:
                chosen.append((segments, ex))
                return True
            reasons.append(ex.reason)
        tree.rejected_reason = "; ".join(reasons)
        return False

    tree = rrt.search(start, goal, budget_iterations=budget_iterations, seed=seed,
                      wall_limit_s=wall_limit_s, t_start=t0, accept=accept)
    t_search = time.perf_counter() - t0
    assert tree.goal_index is not None and chosen
    segments, verification = chosen[-1]
    return Plan(
        waypoints=[s.goal for s in segments], segments=segments, tree=tree, start=start,
        obstacles=obs_list, options=opt, planning_cfg=pcfg, seed=seed,
        iterations=tree.iterations, plan_time_s=time.perf_counter() - t0, search_time_s=t_search,
        rollouts=runner.rollouts, ticks=runner.ticks, verification=verification,
        verify_rate_hz=None if verifier is None else verifier.rate_hz,
        verify_ticks=0 if verifier is None else verifier.ticks,
    )


class _Verifier:
    """The re-execution of :func:`plan` (step 5): :func:`execute` at the planning rate
    (what ``execute(plan, plan.waypoints)`` judges) and then at the scene's own
    ``controller.rate_hz`` (the daemon's; no lag or noise, the plant's own bisection
    depth, ``d_safe`` without the planning margin). The models are built once and
    reused for every candidate waypoint list."""

    def __init__(self, cfg: SceneConfig, search: EdgeRunner,
                 obstacles: Sequence[Obstacle] | Sequence[SpatialObstacle], d_safe_m: float,
                 start: Equilibrium) -> None:
        self.rate_hz = float(cfg.controller.rate_hz)
        self.models: list[tuple[EdgeRunner, StateChecker]] = []
        robot = search.robot
        for c, proto in ((search.cfg, search.fresh_controller()),
                         (planning_config(cfg, self.rate_hz), None)):
            grasp = start.forces_n[:, 0] >= c.grasp.force_min_n
            checker = StateChecker(c, robot, list(obstacles), d_safe_m, grasp)
            self.models.append((EdgeRunner(c, robot, checker, no_progress_s=1e9,
                                           prototype=proto), checker))
        self.start = start

    @property
    def ticks(self) -> int:
        return sum(r.ticks for r, _ in self.models)

    def run(self, waypoints: Sequence[Goal], horizon_s: float) -> Execution:
        """The daemon-rate execution when both pass, else the first failed one (its
        reason prefixed with the rate)."""
        ex = None
        for runner, checker in self.models:
            ex = _execute_on(runner, checker, self.start, waypoints, horizon_s)
            if not ex.succeeded:
                ex.reason = f"at {runner.cfg.controller.rate_hz:g} Hz, {ex.reason}"
                return ex
        assert ex is not None
        return ex


def _parse_obstacles(obstacles: Sequence[Any], spatial: bool
                     ) -> list[Obstacle] | list[SpatialObstacle]:
    """Obstacle geometry from tables or geometry objects (errors name ``obstacles.<i>``)."""
    if spatial:
        return [o if isinstance(o, SpatialObstacle) else _one_spatial(o, i)
                for i, o in enumerate(obstacles)]
    return [o if isinstance(o, DiscObstacle | PolygonObstacle)
            else parse_obstacle(o, f"obstacles.{i}") for i, o in enumerate(obstacles)]


def _one_spatial(table: Any, index: int) -> SpatialObstacle:
    try:
        return parse_spatial_obstacles([table])[0]
    except ConfigError as err:  # name the obstacle's own index
        field = f"obstacles.{index}" + (err.field or "").removeprefix("obstacles.0")
        raise ConfigError(err.message, field=field) from None


def _tree_segments(path: list[Node]) -> list[Segment]:
    out = []
    for a, b in itertools.pairwise(path):
        assert b.goal is not None
        out.append(Segment(a.state, b.goal, b.ticks, b.state, b.trace))
    return out


def _segment(start: Equilibrium, goal: Goal, res: EdgeResult) -> Segment:
    return Segment(start, goal, res.ticks, res.end,
                   np.array([s.object_pose for s in res.states]))


def _shortcut(runner: EdgeRunner, path: list[Node], opt: PlannerOptions) -> list[Segment]:
    """Greedy shortcutting (module docstring, step 3); falls back to the tree's edges."""
    fallback = _tree_segments(path)
    m = len(path) - 1
    horizon = max(1, round(opt.segment_horizon_s / runner.dt_s))
    attempts = 0
    out: list[Segment] = []
    cur = path[0].state
    i = 0
    diverged = False
    while i < m:
        jumped = False
        for j in range(m, i + 1, -1):
            if attempts >= opt.shortcut_attempts:
                break
            attempts += 1
            g = path[j].goal
            assert g is not None
            res = runner.run(cur, g, horizon)
            if res.reached:
                out.append(_segment(cur, g, res))
                cur, i, diverged, jumped = res.end, j, True, True
                break
        if jumped:
            continue
        if not diverged:
            out.append(fallback[i])
            cur = path[i + 1].state
        else:
            g = path[i + 1].goal
            assert g is not None
            res = runner.run(cur, g, horizon)
            if not res.reached:
                return fallback
            out.append(_segment(cur, g, res))
            cur = res.end
        i += 1
    return out


# ---------------------------------------------------------------------------
# execution the way the daemon does it

@dataclass
class Execution:
    """A daemon-style run of a waypoint list on the planning model."""

    succeeded: bool
    reason: str
    log: RunLog
    clearance_m: np.ndarray  # per tick
    waypoints_reached: int
    final_state: Equilibrium | None = None

    @property
    def min_clearance_m(self) -> float:
        return float(self.clearance_m.min()) if self.clearance_m.size else float("inf")


def execute(plan_or_cfg: Plan | SceneConfig, waypoints: Sequence[Goal],
            obstacles: Sequence[Obstacle] | None = None, start: Equilibrium | None = None,
            d_safe_m: float | None = None, horizon_s: float = 10.0,
            rate_hz: float | None = None,
            on_tick: Callable[[Equilibrium], None] | None = None) -> Execution:
    """Track ``waypoints`` in turn with one controller (not reset between them).

    A waypoint ends at ``AT_GOAL``; the run fails at the first invalid state
    (clearance < ``d_safe`` or forces outside the window: the state is *not*
    truncated silently — it is logged and reported), a controller hold
    (``STALLED``, ``GRASP_RANK``) or after ``horizon_s`` per waypoint.
    """
    if isinstance(plan_or_cfg, Plan):
        p = plan_or_cfg
        cfg = p.planning_cfg if rate_hz is None else planning_config(p.planning_cfg, rate_hz)
        obstacles = p.obstacles if obstacles is None else obstacles
        start = p.start if start is None else start
        d_safe_m = p.options.d_safe_m if d_safe_m is None else d_safe_m
    else:
        cfg = plan_or_cfg if rate_hz is None else planning_config(plan_or_cfg, rate_hz)
        assert obstacles is not None and d_safe_m is not None
    robot = load_robot(cfg, spatial=True)
    if start is None:
        start = start_from_robot_state(cfg, robot, None)
    grasp = start.forces_n[:, 0] >= cfg.grasp.force_min_n
    checker = StateChecker(cfg, robot, list(obstacles), d_safe_m, grasp)
    runner = EdgeRunner(cfg, robot, checker, no_progress_s=1e9)
    return _execute_on(runner, checker, start, waypoints, horizon_s, on_tick)


def _execute_on(runner: EdgeRunner, checker: StateChecker, start: Equilibrium,
                waypoints: Sequence[Goal], horizon_s: float,
                on_tick: Callable[[Equilibrium], None] | None = None) -> Execution:
    """:func:`execute` on a built model: one fresh controller, the waypoints in turn."""
    cfg, robot = runner.cfg, runner.robot
    ctrl = runner.fresh_controller()
    runner.sim.state = start
    ctrl.reset(runner.sim.measure(0.0))
    log = RunLog(list(robot.link_names), cfg.grasp.force_min_n, cfg.grasp.force_max_n)
    clear: list[float] = []
    t = 0.0
    horizon = max(1, round(horizon_s / cfg.dt_s))
    cur = start
    zero = np.zeros(robot.n_joints)

    def record(states: list[Equilibrium], clearances: list[float]) -> None:
        nonlocal t
        for s, c in zip(states, clearances, strict=True):
            log.append(t, s.q_rad, s.object_pose, s.forces_n, zero)
            clear.append(c)
            if on_tick is not None:
                on_tick(s)
            t += cfg.dt_s

    record([start], [checker.clearance_of(start).min_m])
    for k, wp in enumerate(waypoints):
        res = runner.run(cur, wp, horizon, controller=ctrl)
        record(res.states[1:], res.clearances[1:])
        if not res.reached:
            if res.reason.startswith(("clearance", "normal force", "grasp contact", "joint")):
                # log the offending state too: the run did collide / leave the window
                bad = runner.sim.state
                record([bad], [checker.clearance_of(bad).min_m])
            log.outcome = f"failed at waypoint {k}: {res.reason}"
            return Execution(False, f"waypoint {k}: {res.reason}", log, np.asarray(clear), k,
                             res.end)
        cur = res.end
    log.outcome = "succeeded"
    return Execution(True, "", log, np.asarray(clear), len(waypoints), cur)


def make_daemon_planner(cfg: SceneConfig, *,
                        budget_iterations: int = DEFAULT_BUDGET_ITERATIONS, seed: int = 0,
                        options: PlannerOptions | None = None,
                        wall_limit_s: float | None = None
                        ) -> Callable[[RobotState | None, Goal, list[dict[str, Any]]], list[Goal]]:
    """The daemon's planner hook (:data:`wamqp.service.daemon.Planner`).

    ``planner(start_state, final_goal, obstacles) -> waypoints``: plans from the last
    measured state (or the initial grasp) and returns the waypoint goals. The budget
    is in RRT iterations, so a goal gets the same answer on a loaded daemon host as on
    an idle one; ``wall_limit_s`` (default ``service.plan_wall_limit_s``) only guards
    against a runaway search (keep it below
    the daemon's worker timeout). Without ``options`` the scene's options are used
    (:meth:`PlannerOptions.for_scene`), with ``service.plan_margin_m`` when set.
    """
    check_budget_iterations(budget_iterations)
    if wall_limit_s is None:
        wall_limit_s = cfg.service.plan_wall_limit_s
    check_wall_limit(wall_limit_s)

    def planner(start_state: RobotState | None, goal: Goal,
                obstacles: list[dict[str, Any]]) -> list[Goal]:
        margin = cfg.service.plan_margin_m
        opt = options or PlannerOptions.for_scene(
            cfg, None if margin is None else {"plan_margin_m": margin})
        pcfg = planning_config(cfg, opt.rate_hz)
        start = start_from_robot_state(pcfg, load_robot(pcfg, spatial=True), start_state)
        return plan(cfg, goal, obstacles, budget_iterations=budget_iterations, seed=seed,
                    start=start, options=opt, wall_limit_s=wall_limit_s).waypoints

    return planner
