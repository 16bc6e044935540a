"""The closed-loop RRT in spatial scenes (issue 12, planner part).

Geometry (coal's distances against closed forms), the spatial obstacle schema and
its errors, SE(3) sampling, the iteration budget, determinism and the spatial scenes.
No verdict depends on the machine's speed: budgets are iterations, no timing asserts.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wamqp.control.types import Goal
from wamqp.exceptions import ConfigError, PlanningError
from wamqp.model.primitives import Primitive, segment_distance, signed_distance
from wamqp.planner.planning import plan, start_from_robot_state
from wamqp.planner.rollout import EdgeResult, EdgeRunner, planning_config
from wamqp.planner.rrt import ClosedLoopRRT, RRTOptions
from wamqp.planner.scenes import load_scene, scene_paths
from wamqp.planner.spatial_obstacles import (
    SpatialDistance,
    SpatialObstacle,
    parse_spatial_obstacles,
)
from wamqp.planner.spatial_poses import (
    interpolate,
    pose_of,
    rotation_angle,
    rotation_of,
    sample_pose,
    spatial_pose_distance,
)
from wamqp.planner.validity import StateChecker

SPATIAL = scene_paths(dimension=3)
#: The tests' verdicts are the iteration budget's: the wall guard must never decide.
NO_WALL_GUARD_S = 1e6
RNG = np.random.default_rng(12)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.exp3(rng.normal(size=3))


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = float(np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
    return float(np.linalg.norm(a + t * (b - a) - p))


def _capsule_tf_points(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    a = rng.uniform(-0.2, 0.2, size=(n, 3))
    return a, a + rng.uniform(-0.15, 0.15, size=(n, 3))


# ---------------------------------------------------------------------------
# distances: coal against the closed forms


def test_capsule_sphere_and_capsule_capsule_match_closed_forms() -> None:
    rng = np.random.default_rng(0)
    a, b = _capsule_tf_points(rng, 40)
    r = rng.uniform(0.01, 0.05, size=40)
    checked = 0
    for i in range(40):
        c, rho = rng.uniform(-0.4, 0.4, size=3), float(rng.uniform(0.01, 0.05))
        sd = SpatialDistance([SpatialObstacle.sphere(c, rho)], r[i:i + 1],
                             np.array([np.linalg.norm(b[i] - a[i])]), None)
        closed = _point_segment(c, a[i], b[i]) - r[i] - rho
        got = float(sd.capsules_to_obstacle(a[i:i + 1], b[i:i + 1], 0)[0])
        if closed > 1e-4:
            assert got == pytest.approx(closed, abs=1e-7)
            checked += 1
        elif closed < -1e-4:
            assert got < 0.0  # overlap: coal reports a penetration (negative)
    assert checked > 10
    # capsule obstacle vs link capsule
    for i in range(20):
        R = _random_rotation(rng)
        pos = rng.uniform(-0.3, 0.3, size=3)
        length, rho = float(rng.uniform(0.05, 0.3)), float(rng.uniform(0.005, 0.03))
        ob = SpatialObstacle.capsule(pose_of(pos, R), length, rho)
        oa, ob_ = ob.segment_m()
        sd = SpatialDistance([ob], r[i:i + 1], np.array([np.linalg.norm(b[i] - a[i])]), None)
        closed = float(segment_distance(a[i:i + 1], b[i:i + 1], oa[None], ob_[None])[0]) \
            - r[i] - rho
        got = float(sd.capsules_to_obstacle(a[i:i + 1], b[i:i + 1], 0)[0])
        if closed > 1e-4:
            assert got == pytest.approx(closed, abs=1e-7)
        elif closed < -1e-4:
            assert got < 0.0


def test_capsule_box_and_object_box_match_the_box_signed_distance() -> None:
    """Capsule–box: min over the segment of the box's signed distance minus r (dense
    sampling of the segment: a reference from above, within the sampling step)."""
    rng = np.random.default_rng(1)
    half = np.array([0.05, 0.08, 0.03])
    prim = Primitive("box", half_extents_m=tuple(half))
    checked = 0
    for _ in range(30):
        R, pos = _random_rotation(rng), rng.uniform(-0.05, 0.05, size=3)
        ob = SpatialObstacle.box(pose_of(pos, R), 2 * half)
        a = rng.uniform(-0.3, 0.3, size=3)
        b = a + rng.uniform(-0.2, 0.2, size=3)
        r = float(rng.uniform(0.01, 0.04))
        sd = SpatialDistance([ob], np.array([r]), np.array([np.linalg.norm(b - a)]), prim)
        pts = a + np.linspace(0, 1, 4001)[:, None] * (b - a)
        local = (pts - pos) @ R  # world → box frame
        ref = float(signed_distance(prim, local)[0].min()) - r
        got = float(sd.capsules_to_obstacle(a[None], b[None], 0)[0])
        if ref > 1e-3:
            assert ref - 2e-4 <= got <= ref + 1e-9  # the sampled min is ≥ the true one
            checked += 1
        elif ref < -1e-3:
            assert got < 0.0
        # the held box (same primitive, at a pose) against a sphere obstacle
        c, rho = rng.uniform(-0.3, 0.3, size=3), 0.02
        obj_pose = pose_of(pos, R)
        sph = SpatialDistance([SpatialObstacle.sphere(c, rho)], np.zeros(0), np.zeros(0), prim)
        closed = float(signed_distance(prim, ((c - pos) @ R)[None])[0][0]) - rho
        if closed > 1e-4:
            assert sph.object_to_obstacle(obj_pose, 0) == pytest.approx(closed, abs=1e-7)
    assert checked > 5


def test_self_collision_is_between_the_arms_only_and_matches_segment_distance() -> None:
    sc = load_scene(SPATIAL[0])
    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    from wamqp.model.robot import load_robot

    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    chk = StateChecker(pcfg, robot, [], 0.002, start.forces_n[:, 0] >= 2.0)
    names = [c.link for c in robot.capsules]
    for i, j in chk.pairs:  # every pair joins a left and a right link
        assert names[i][0] != names[j][0] and {names[i][0], names[j][0]} == {"l", "r"}
    kin = start.kinematics
    cl = chk.clearance_of(start)
    i, j = chk.pairs[:, 0], chk.pairs[:, 1]
    closed = segment_distance(kin.seg_a_m[i], kin.seg_b_m[i], kin.seg_a_m[j], kin.seg_b_m[j]) \
        - robot.radius_m[i] - robot.radius_m[j]
    assert cl.self_m == pytest.approx(float(closed.min()), abs=1e-7)
    assert np.isinf(cl.links_m) and np.isinf(cl.object_m)  # no obstacles


def test_the_broad_phase_clearance_is_every_pairs_exact_minimum() -> None:
    """``SpatialDistance.clearance`` asks coal only about the pairs whose bounding
    spheres could beat the least distance so far; each part must still be the
    minimum over all pairs (asked one by one), overlaps included."""
    rng = np.random.default_rng(5)
    prim = Primitive("box", half_extents_m=np.array([0.05, 0.07, 0.04]))
    pairs = np.array([[0, 3], [0, 4], [1, 3], [1, 4], [2, 3], [2, 4], [2, 5]])
    overlaps = 0
    for _ in range(40):
        obstacles = [
            SpatialObstacle.sphere(rng.uniform(-0.2, 0.2, 3), float(rng.uniform(0.01, 0.05))),
            SpatialObstacle.box(np.concatenate([rng.uniform(-0.2, 0.2, 3),
                                                pin.Quaternion(_random_rotation(rng)).coeffs()]),
                                rng.uniform(0.02, 0.1, 3)),
            SpatialObstacle.capsule(np.concatenate([rng.uniform(-0.2, 0.2, 3),
                                                    pin.Quaternion(_random_rotation(rng)).coeffs()]),
                                    float(rng.uniform(0.05, 0.3)), float(rng.uniform(0.005, 0.03)))]
        a, b = _capsule_tf_points(rng, 6)
        r = rng.uniform(0.01, 0.05, 6)
        sd = SpatialDistance(obstacles, r, np.linalg.norm(b - a, axis=1), prim)
        pose = np.concatenate([rng.uniform(-0.1, 0.1, 3),
                               pin.Quaternion(_random_rotation(rng)).coeffs()])
        cl = sd.clearance(a, b, pose, pairs)
        links = min(float(sd.capsules_to_obstacle(a, b, i).min()) for i in range(3))
        obj = min(sd.object_to_obstacle(pose, i) for i in range(3))
        selfd = min(sd.capsule_pair(a, b, i, j) for i, j in pairs)
        assert cl.links_m == pytest.approx(links, abs=1e-12)
        assert cl.object_m == pytest.approx(obj, abs=1e-12)
        assert cl.self_m == pytest.approx(selfd, abs=1e-12)
        assert cl.min_m == min(cl.links_m, cl.object_m, cl.self_m)
        overlaps += links < 0 or selfd < 0
    assert overlaps > 0  # some draws overlap: negative distances are covered


# ---------------------------------------------------------------------------
# the schema and its errors


@pytest.mark.parametrize(("table", "field"), [
    ({"shape": "sphere", "center_m": [0, 0, 0], "radius_m": float("nan")}, "obstacles.0.radius_m"),
    ({"shape": "sphere", "center_m": [0, 0], "radius_m": 0.1}, "obstacles.0.center_m"),
    ({"shape": "sphere", "center_m": [0, 0, float("inf")], "radius_m": 0.1},
     "obstacles.0.center_m.2"),
    ({"shape": "box", "pose": [0, 0, 0, 0, 0, 0, 2.0], "size_m": [1, 1, 1]}, "obstacles.0.pose"),
    ({"shape": "box", "pose": [0, 0, 0, 0, 0, 0, 1.0], "size_m": [1, -1, 1]},
     "obstacles.0.size_m.1"),
    ({"shape": "capsule", "pose": [0, 0, 0, 0, 0, 0, 1.0], "length_m": 0.1, "radius_m": 0.0},
     "obstacles.0.radius_m"),
    ({"shape": "capsule", "pose": [0, 0, 0, 0, 0, 0, 1.0], "length_m": 0.1, "radius_m": 0.1,
      "colour": "red"}, "obstacles.0.colour"),
    ({"shape": "cone", "center_m": [0, 0, 0]}, "obstacles.0"),
])
def test_bad_spatial_obstacles_are_refused_naming_the_field(table: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_spatial_obstacles([table])
    assert info.value.field == field


def test_quaternion_inside_the_tolerance_is_normalised() -> None:
    ob = parse_spatial_obstacles([{"shape": "box", "pose": [0, 0, 0, 0, 0, 0, 1 + 5e-7],
                                   "size_m": [1, 1, 1]}])[0]
    assert np.linalg.norm(ob.pose[3:]) == pytest.approx(1.0, abs=1e-15)


@pytest.fixture(scope="module")
def scene():
    return load_scene(SPATIAL[0])


def test_an_obstacle_overlapping_the_object_or_the_start_is_refused(scene) -> None:
    centre = scene.cfg.object.pose_init[:3]
    inside = {"shape": "sphere", "center_m": list(centre), "radius_m": 0.05}
    far = {"shape": "sphere", "center_m": [2.0, 2.0, 2.0], "radius_m": 0.05}
    with pytest.raises(ConfigError) as info:
        plan(scene.cfg, scene.goal, [far, inside], budget_iterations=1, options=scene.options)
    assert info.value.field == "obstacles.1" and "object at the start" in info.value.message
    # one on the left wrist (a link, not the object)
    from wamqp.model.robot import load_robot

    pcfg = planning_config(scene.cfg, scene.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    kin = start_from_robot_state(pcfg, robot, None).kinematics
    tip = kin.seg_b_m[[c.link for c in robot.capsules].index("left_wrist")]
    on_link = {"shape": "sphere", "center_m": [float(v) for v in tip], "radius_m": 0.01}
    with pytest.raises(ConfigError) as info:
        plan(scene.cfg, scene.goal, [on_link], budget_iterations=1, options=scene.options)
    assert info.value.field == "obstacles.0" and "arm links" in info.value.message
    # bad tables reach the planner's caller with the obstacle's index
    with pytest.raises(ConfigError) as info:
        plan(scene.cfg, scene.goal, [far, {"shape": "sphere", "center_m": [0, 0, 0],
                                           "radius_m": -1.0}], budget_iterations=1)
    assert info.value.field == "obstacles.1.radius_m"


def test_an_obstacle_on_the_goal_pose_is_refused(scene) -> None:
    g = np.asarray(scene.goal.object_pose)
    s = np.asarray(scene.cfg.object.pose_init)
    # just inside the box's bottom face at the goal, and 14 cm along x toward where the
    # box moved (the half depth is 15 cm), so outside the box and clear of the arms at
    # the start
    assert abs(g[0] - s[0]) > 0.01
    x = float(g[0] + np.sign(g[0] - s[0]) * 0.14)
    on_goal = {"shape": "sphere", "center_m": [x, float(g[1]), float(g[2]) - 0.14],
               "radius_m": 0.003}
    with pytest.raises(ConfigError) as info:
        plan(scene.cfg, scene.goal, [on_goal], budget_iterations=1, options=scene.options)
    assert info.value.field == "obstacles.0" and "goal" in info.value.message


# ---------------------------------------------------------------------------
# SE(3) poses


def test_pose_metric_interpolation_and_samples() -> None:
    rng = np.random.default_rng(3)
    a = pose_of(np.array([0.5, 0.0, 0.4]), _random_rotation(rng))
    b = pose_of(np.array([0.52, -0.01, 0.38]), _random_rotation(rng))
    assert np.allclose(interpolate(a, b, 0.0), a) or np.allclose(interpolate(a, b, 0.0)[3:],
                                                                  -a[3:])
    assert np.allclose(rotation_of(interpolate(a, b, 1.0)), rotation_of(b), atol=1e-12)
    mid = interpolate(a, b, 0.5)
    assert rotation_angle(a, mid) == pytest.approx(0.5 * rotation_angle(a, b), rel=1e-9)
    assert spatial_pose_distance(a, b, 0.25, 0.25) == pytest.approx(
        spatial_pose_distance(b, a, 0.25, 0.25), rel=1e-12)
    angle = 0.2
    for _ in range(200):
        s = sample_pose(rng, a, b, margin_m=0.01, margin_rad=angle)
        lo, hi = np.minimum(a[:3], b[:3]) - 0.01, np.maximum(a[:3], b[:3]) + 0.01
        assert np.all(s[:3] >= lo) and np.all(s[:3] <= hi)
        assert abs(np.linalg.norm(s[3:]) - 1.0) < 1e-12
        # within `angle` of some orientation on the start–goal geodesic
        best = min(rotation_angle(s, interpolate(a, b, t)) for t in np.linspace(0, 1, 201))
        assert best <= angle + 0.5 * rotation_angle(a, b) / 200 + 1e-9


def test_the_sample_stream_depends_on_the_seed_only() -> None:
    a = np.array([0.55, 0.0, 0.4, 0.0, 0.0, 0.0, 1.0])
    b = np.array([0.56, 0.0, 0.38, 0.0, 0.02, 0.0, np.sqrt(1 - 0.02 ** 2)])
    s1 = [sample_pose(np.random.default_rng(7), a, b, margin_m=0.01, margin_rad=0.05)
          for _ in range(3)]
    r1, r2, r3 = (np.random.default_rng(s) for s in (7, 7, 8))
    x1 = [sample_pose(r1, a, b, margin_m=0.01, margin_rad=0.05) for _ in range(5)]
    x2 = [sample_pose(r2, a, b, margin_m=0.01, margin_rad=0.05) for _ in range(5)]
    x3 = [sample_pose(r3, a, b, margin_m=0.01, margin_rad=0.05) for _ in range(5)]
    assert all(np.array_equal(p, q) for p, q in zip(x1, x2, strict=True))
    assert not np.allclose(x1[0], x3[0])
    assert np.array_equal(s1[0], x1[0])


# ---------------------------------------------------------------------------
# the search


class _NeverReaches:
    """A stand-in runner: every rollout stops at once (counts the calls)."""

    def __init__(self, cfg, checker) -> None:
        self.cfg, self.checker, self.dt_s, self.rollouts = cfg, checker, cfg.dt_s, 0

    def run(self, start, goal, max_ticks, controller=None) -> EdgeResult:
        self.rollouts += 1
        return EdgeResult([start], False, "clearance", 0.0, 0.0)


def test_the_iteration_budget_is_respected(scene) -> None:
    """A search that never extends stops after exactly N iterations, at most three
    rollouts each, and says so; the budget is a count, not a time."""
    from wamqp.model.robot import load_robot

    pcfg = planning_config(scene.cfg, scene.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    chk = StateChecker(pcfg, robot, [], 0.002, start.forces_n[:, 0] >= 2.0)
    runner = _NeverReaches(pcfg, chk)
    rrt = ClosedLoopRRT(runner, RRTOptions(theta_mode="box"), 0.0)  # type: ignore[arg-type]
    for n in (1, 7):
        with pytest.raises(PlanningError) as info:
            rrt.search(start, scene.goal, budget_iterations=n, seed=0, wall_limit_s=1e9)
        tree = info.value.tree  # type: ignore[attr-defined]
        assert tree.iterations == n and len(tree.nodes) == 1
        assert f"in {n} iterations: iteration budget {n} used up" in str(info.value)
    assert runner.rollouts <= 3 * 8


class _ReachesInPlace:
    """A stand-in runner: every rollout "reaches" its target without moving (so only
    goal extensions add nodes); records the targets."""

    def __init__(self, cfg, checker) -> None:
        self.cfg, self.checker, self.dt_s, self.rollouts = cfg, checker, cfg.dt_s, 0
        self.targets: list[Goal] = []

    def end(self, start, goal):
        return start

    def run(self, start, goal, max_ticks, controller=None) -> EdgeResult:
        self.rollouts += 1
        self.targets.append(goal)
        return EdgeResult([start, self.end(start, goal)], True, "at goal", 0.01, 0.0)


class _Teleports(_ReachesInPlace):
    """A stand-in runner whose rollouts put the object exactly on their target."""

    def end(self, start, goal):
        import dataclasses

        pose = np.asarray(goal.object_pose)
        return dataclasses.replace(start, position_m=pose[:3].copy(), rotation=rotation_of(pose))


def _stub_search(scene, runner_cls, **rrt):
    from wamqp.model.robot import load_robot

    pcfg = planning_config(scene.cfg, scene.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    chk = StateChecker(pcfg, robot, [], 0.002, start.forces_n[:, 0] >= 2.0)
    runner = runner_cls(pcfg, chk)
    return runner, ClosedLoopRRT(runner, RRTOptions(theta_mode="box", **rrt), 0.0), start


def test_goal_connect_tries_the_goal_itself_first(scene) -> None:
    """With ``goal_connect`` the first iteration's target is the final goal itself (the
    straight run), however far it is; without it the first target is steered."""
    runner, rrt, start = _stub_search(scene, _ReachesInPlace, goal_connect=True)
    tree = rrt.search(start, scene.goal, budget_iterations=5, seed=0, wall_limit_s=1e9)
    assert runner.targets[0] is scene.goal and tree.iterations == 1
    assert tree.goal_index == 1 and tree.nodes[1].goal is scene.goal
    runner, rrt, start = _stub_search(scene, _ReachesInPlace, goal_connect=False)
    with pytest.raises(PlanningError):  # nothing moves: only the goal could end it
        rrt.search(start, scene.goal, budget_iterations=3, seed=0, wall_limit_s=1e9)
    assert all(t is not scene.goal for t in runner.targets)  # goal 16 mm > step_m away


def test_a_refused_goal_path_is_dropped_and_the_search_goes_on(scene) -> None:
    """``accept`` refusing a goal node (the daemon-rate re-execution failed): the node
    leaves the tree, the search continues within its budget, and a budget spent on
    refusals says so."""
    _runner, rrt, start = _stub_search(scene, _Teleports, goal_connect=True)
    calls: list[tuple[int, int]] = []

    def accept_third(tree, node) -> bool:
        calls.append((node.index, len(tree.nodes)))
        assert tree.nodes[-1] is node and node.goal is scene.goal
        return len(calls) == 3

    tree = rrt.search(start, scene.goal, budget_iterations=200, seed=0, wall_limit_s=1e9,
                      accept=accept_third)
    assert tree.rejected == 2 and len(calls) == 3
    assert tree.goal_index == len(tree.nodes) - 1 == calls[-1][0]
    # each refused node was dropped before the search went on: the next goal node takes
    # the index the tree had grown to, not one after the refused node
    assert all(n.goal is not scene.goal for n in tree.nodes[:-1])
    assert len(tree.nodes) == calls[-1][1] and 1 < tree.iterations <= 200
    _runner, rrt, start = _stub_search(scene, _Teleports, goal_connect=True)
    with pytest.raises(PlanningError) as info:
        rrt.search(start, scene.goal, budget_iterations=6, seed=0, wall_limit_s=1e9,
                   accept=lambda tree, node: False)
    assert info.value.tree.iterations == 6  # type: ignore[attr-defined]
    assert "goal paths refused by re-execution" in str(info.value)


def test_the_stall_stop_ends_a_creeping_run_at_its_best_state(scene) -> None:
    """A push 5 cm forward and 5 cm down to 2 mm, which creeps (measured: 6.6 mm short
    after 4 s, the controller's slack stays 0): with the object-progress stop the run
    ends "no progress" well before the horizon, at the state of least goal error;
    without it the same run creeps on."""
    from wamqp.model.robot import load_robot

    pcfg = planning_config(scene.cfg, scene.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    chk = StateChecker(pcfg, robot, [], 0.002, start.forces_n[:, 0] >= 2.0)
    target = start.object_pose.copy()
    target[:3] += [0.05, 0.0, -0.05]
    goal = Goal(object_pose=target, tolerance_pos_m=0.002, tolerance_theta_rad=0.05)
    horizon = round(2.0 / pcfg.dt_s)
    kw = {"bisection_depth": scene.options.plant_bisection_depth}
    stall = EdgeRunner(pcfg, robot, chk, stall_window_s=0.3, stall_progress=0.1, **kw)
    res = stall.run(start, goal, horizon)
    assert res.reason == "no progress" and not res.reached and res.ticks < horizon
    errors = [stall.goal_error(s, goal) for s in res.states]
    assert errors[-1] == min(errors) and errors[-1] < errors[0]
    assert len(res.clearances) == len(res.states)
    assert res.min_clearance_m == min(res.clearances)
    plain = EdgeRunner(pcfg, robot, chk, **kw).run(start, goal, horizon)
    assert plain.ticks > res.ticks and plain.reason != "no progress"


@pytest.fixture(scope="module")
def planned(scene):
    return [plan(scene.cfg, scene.goal, scene.obstacles, budget_iterations=scene.budget_iterations,
                 seed=0, options=scene.options, wall_limit_s=NO_WALL_GUARD_S) for _ in range(2)]


def test_same_seed_same_plan_and_it_executes(planned) -> None:
    a, b = planned
    sa, sb = a.signature(), b.signature()
    assert len(sa) == len(sb)
    for (wa, ta), (wb, tb) in zip(sa, sb, strict=True):
        assert ta == tb and np.allclose(wa, wb, atol=1e-9)
    assert a.iterations == b.iterations and len(a.tree.nodes) == len(b.tree.nodes)
    assert a.iterations <= load_scene(SPATIAL[0]).budget_iterations
    from wamqp.planner.planning import execute

    ex = execute(a, a.waypoints)
    assert ex.succeeded, ex.reason
    assert ex.min_clearance_m >= a.options.d_safe_m
    f = np.asarray(ex.log.forces_n)[:, :, 0]
    assert f.max() <= a.planning_cfg.grasp.force_max_n
    # the plan was re-executed at the daemon's rate before it was returned, and that
    # run is the one execute() makes at that rate
    rate = load_scene(SPATIAL[0]).cfg.controller.rate_hz
    assert a.verify_rate_hz == rate and a.verification is not None
    assert a.verification.succeeded and a.verify_ticks >= len(a.verification.clearance_m) - 1
    assert a.verification.min_clearance_m >= a.options.d_safe_m
    again = execute(a, a.waypoints, rate_hz=rate)
    assert again.succeeded, again.reason
    assert len(again.clearance_m) == len(a.verification.clearance_m)
    assert np.allclose(again.clearance_m, a.verification.clearance_m, atol=1e-6)
    assert np.asarray(again.log.forces_n)[:, :, 0].max() <= a.planning_cfg.grasp.force_max_n


def test_there_are_three_spatial_scenes_with_obstacles() -> None:
    assert len(SPATIAL) >= 3
    for p in SPATIAL:
        sc = load_scene(p)
        assert sc.cfg.dimension == 3 and sc.obstacles
        assert all(isinstance(o, SpatialObstacle) for o in sc.obstacles)
        assert np.asarray(sc.goal.object_pose).shape == (7,)


def test_spatial_scenes_and_the_daemon_start_from_the_spatial_defaults() -> None:
    """A spatial scene's options are :data:`SPATIAL_DEFAULTS` overridden key by key by
    its ``[planner]`` table; a planar scene's are the dataclass defaults."""
    from wamqp.planner.planning import SPATIAL_DEFAULTS, PlannerOptions

    sc = load_scene(next(p for p in SPATIAL if p.stem == "baxter_table_edge"))
    o = sc.options
    assert o.rrt.goal_connect and o.stall_window_s == SPATIAL_DEFAULTS["stall_window_s"]
    assert o.plant_newton_iterations == SPATIAL_DEFAULTS["plant_newton_iterations"]
    assert o.rrt.waypoint_tolerance_pos_m == 0.007  # the scene's own overrides
    assert o.rrt.step_m == 0.02 != SPATIAL_DEFAULTS["rrt"]["step_m"]
    assert o.rrt.sample_margin_m == SPATIAL_DEFAULTS["rrt"]["sample_margin_m"]
    mixed = PlannerOptions.for_scene(sc.cfg, {"rate_hz": 50.0, "rrt": {"step_m": 0.01}})
    assert mixed.rate_hz == 50.0 and mixed.rrt.step_m == 0.01
    assert mixed.rrt.goal_connect and mixed.plant_bisection_depth == 2
    assert mixed.rrt.sample_margin_m == SPATIAL_DEFAULTS["rrt"]["sample_margin_m"]
    planar = load_scene(scene_paths(dimension=2)[0])
    assert PlannerOptions.for_scene(planar.cfg) == PlannerOptions()


def test_the_runner_is_the_spatial_plant(scene) -> None:
    """An edge is the controller on the 3-D quasi-static plant: the pose has 7 entries
    and the box moves toward the goal."""
    from wamqp.model.robot import load_robot

    pcfg = planning_config(scene.cfg, scene.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    chk = StateChecker(pcfg, robot, scene.obstacles, 0.002, start.forces_n[:, 0] >= 2.0)
    runner = EdgeRunner(pcfg, robot, chk, bisection_depth=scene.options.plant_bisection_depth)
    res = runner.run(start, Goal(object_pose=np.asarray(scene.goal.object_pose),
                                 tolerance_pos_m=0.005, tolerance_theta_rad=0.05), 10)
    g = np.asarray(scene.goal.object_pose)
    assert res.end.object_pose.shape == (7,)
    assert np.linalg.norm(res.end.object_pose[:3] - g[:3]) < np.linalg.norm(
        start.object_pose[:3] - g[:3])


def _direct_runs(sc):
    """The controller alone toward the scene's goal (one planning-rate edge, as the
    planner's first iteration), once against the obstacles, once without them."""
    from wamqp.model.robot import load_robot

    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    grasp = start.forces_n[:, 0] >= pcfg.grasp.force_min_n
    d_safe = sc.options.d_safe_m
    horizon = round(sc.options.rrt.edge_horizon_s * pcfg.controller.rate_hz)
    runs = []
    for obstacles in (sc.obstacles, []):
        runner = EdgeRunner(pcfg, robot, StateChecker(pcfg, robot, obstacles, d_safe, grasp),
                            bisection_depth=sc.options.plant_bisection_depth)
        runs.append(runner.run(start, sc.goal, horizon))
    return runs


@pytest.mark.parametrize("name", ["baxter_post", "baxter_overhead_bar", "baxter_table_edge"])
def test_every_scene_is_a_detour_the_direct_run_collides(name) -> None:
    """Issue 12: in each spatial scene the controller alone (obstacles checked) stops
    at the obstacle — the box's edge would cut through it (the object part of the
    clearance) — while the same run without the obstacle reaches the goal."""
    sc = load_scene(next(p for p in SPATIAL if p.stem == name))
    blocked, free = _direct_runs(sc)
    assert not blocked.reached and blocked.reason.startswith("clearance")
    assert "(object)" in blocked.reason
    assert free.reached


def test_table_edge_the_plan_avoids_what_the_direct_run_hits() -> None:
    """baxter_table_edge: the planned waypoints, executed daemon-style, keep d_safe and
    the force window at every tick and reach the goal (the direct run does not:
    :func:`test_every_scene_is_a_detour_the_direct_run_collides`)."""
    from wamqp.model.robot import load_robot
    from wamqp.planner.planning import execute

    sc = load_scene(next(p for p in SPATIAL if p.stem == "baxter_table_edge"))
    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    grasp = start.forces_n[:, 0] >= pcfg.grasp.force_min_n
    d_safe = sc.options.d_safe_m
    p = plan(sc.cfg, sc.goal, sc.obstacles, budget_iterations=sc.budget_iterations,
             seed=sc.seed, options=sc.options, wall_limit_s=NO_WALL_GUARD_S)
    assert p.iterations <= sc.budget_iterations and len(p.waypoints) >= 2
    ex = execute(p, p.waypoints)
    assert ex.succeeded, ex.reason
    chk = StateChecker(pcfg, robot, sc.obstacles, d_safe, grasp)
    poses = np.asarray(ex.log.object_pose)
    assert np.linalg.norm(poses[-1, :3] - np.asarray(sc.goal.object_pose)[:3]) \
        <= sc.goal.tolerance_pos_m
    assert ex.min_clearance_m >= d_safe
    assert chk.clearance_of(ex.final_state).min_m >= d_safe
    f = np.asarray(ex.log.forces_n)[:, :, 0]
    assert f.max() <= pcfg.grasp.force_max_n


def test_the_daemon_hook_plans_a_spatial_goal_from_a_measurement() -> None:
    """``make_daemon_planner`` on a spatial scene: the start is rebuilt from a measured
    state, the obstacles arrive as wire tables, the last waypoint is the goal."""
    from wamqp.planner.planning import make_daemon_planner
    from wamqp.sim.quasistatic import QuasiStaticSim

    sc = load_scene(next(p for p in SPATIAL if p.stem == "baxter_post"))
    # the scene's [planner] table (2 cm steps for its 7 cm detour) passed as the hook's
    # options; without them the hook plans with SPATIAL_DEFAULTS
    hook = make_daemon_planner(sc.cfg, budget_iterations=sc.budget_iterations,
                               options=sc.options, wall_limit_s=NO_WALL_GUARD_S)
    measured = QuasiStaticSim(planning_config(sc.cfg, sc.options.rate_hz)).measure(0.0)
    tables = [o.to_dict() for o in sc.obstacles]
    wps = hook(measured, sc.goal, tables)
    assert wps and np.array_equal(np.asarray(wps[-1].object_pose), sc.goal.object_pose)
    with pytest.raises(ConfigError) as info:
        hook(measured, sc.goal, [{**tables[0], "radius_m": float("nan")}])
    assert info.value.field == "obstacles.0.radius_m"


def test_the_3d_plot_is_written_for_a_plan_and_for_a_failed_search(planned, scene,
                                                                   tmp_path) -> None:
    from wamqp.planner.cli import plot_plan

    p = planned[0]
    for name, result in (("plan.png", p), ("failed.png", None)):
        out = plot_plan(scene, tmp_path / name, result, p.tree, None, name)
        assert out.stat().st_size > 10_000  # a rendered figure, not an empty file


def test_wamqp_plan_prints_spatial_waypoints_in_the_goal_files_order(capsys) -> None:
    """``wamqp plan`` prints poses as a user writes them ([x, y, z, qw, qx, qy, qz]):
    its last waypoint is the scene's goal as the goal file has it."""
    import tomllib

    from wamqp.planner.cli import main
    from wamqp.planner.scenes import goal_path

    scene = next(p for p in SPATIAL if p.stem == "baxter_post")
    assert main(["--scene", str(scene), "--no-execute"]) == 0
    out = capsys.readouterr().out
    assert "waypoints (object [x, y, z, qw, qx, qy, qz]):" in out
    last = [line for line in out.splitlines() if line.strip().startswith("waypoint ")][-1]
    printed = [float(v) for v in last.split("[")[1].split("]")[0].split(",")]
    goal = tomllib.loads(goal_path(scene).read_text())["goal"]["object"]
    np.testing.assert_allclose(printed, goal, atol=1e-4)
