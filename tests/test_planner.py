"""Closed-loop RRT: per scene, the straight run fails and the planned run succeeds;
stored edges re-simulate; impossible goals fail within their budget; seeds repeat.

Every budget here is an RRT iteration count (the scenes' ``budget_iterations``), never
seconds: the verdicts are the same on a fast, a slow or a loaded machine. The planner's
wall-time guard is left at its generous default and never decides a test.
"""

from __future__ import annotations

import copy
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wamqp.control.types import Goal
from wamqp.exceptions import ConfigError, PlanningError
from wamqp.model.robot import RobotModel, load_robot
from wamqp.planner import Plan, execute, make_daemon_planner, plan
from wamqp.planner.obstacles import (
    DiscObstacle,
    chain_ids,
    clearance,
    disc_obstacle_distance,
    self_collision_pairs,
)
from wamqp.planner.planning import start_from_robot_state
from wamqp.planner.rollout import EdgeRunner, planning_config
from wamqp.planner.scenes import Scene, load_scene, scene_paths
from wamqp.planner.validity import StateChecker
from wamqp.sim.quasistatic import QuasiStaticSim

SCENES = scene_paths()
#: Controller ticks are reproducible to ~1e-11 rad, not bit for bit: the linear algebra
#: under the QP takes alignment-dependent SIMD paths (docs/planner.md, "Determinism").
REPLAY_TOL = 1e-7


def test_there_are_at_least_three_scenes() -> None:
    assert len(SCENES) >= 3
    for p in SCENES:
        sc = load_scene(p)
        assert sc.obstacles, f"{p.name} has no obstacles"


_PLANS: dict[str, tuple[Scene, Plan]] = {}


def _planned(path: Path) -> tuple[Scene, Plan]:
    if path.name not in _PLANS:
        sc = load_scene(path)
        _PLANS[path.name] = (sc, plan(sc.cfg, sc.goal, sc.obstacles,
                                      budget_iterations=sc.budget_iterations,
                                      seed=sc.seed, options=sc.options))
    return _PLANS[path.name]


def _independent_clearance(sc: Scene, q: np.ndarray, pose: np.ndarray,
                           robot: RobotModel) -> float:
    kin = robot.kinematics(q)
    pairs = self_collision_pairs(chain_ids(list(robot.model.parents),
                                           [c.joint_id for c in robot.capsules]))
    return clearance(kin.seg_a_m, kin.seg_b_m, robot.radius_m, pose[:2], sc.cfg.object.radius_m,
                     sc.obstacles, pairs).min_m


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_direct_run_collides(path: Path) -> None:
    """The controller sent straight to the goal (no planner) breaks d_safe."""
    sc = load_scene(path)
    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    ex = execute(pcfg, [sc.goal], obstacles=sc.obstacles, d_safe_m=sc.options.d_safe_m)
    assert not ex.succeeded
    assert "clearance" in ex.reason or "stalled" in ex.reason or "no progress" in ex.reason
    # the logged run really got closer than d_safe to an obstacle
    assert ex.min_clearance_m < sc.options.d_safe_m
    # ... while the same run without the obstacles reaches the goal
    free = execute(pcfg, [sc.goal], obstacles=[], d_safe_m=sc.options.d_safe_m)
    assert free.succeeded, free.reason


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_planned_run_succeeds_with_clearance_and_forces(path: Path) -> None:
    sc, p = _planned(path)
    assert 1 <= p.iterations <= sc.budget_iterations  # the budget bounds the search
    assert len(p.waypoints) >= 1
    final = p.waypoints[-1]
    assert np.array_equal(final.object_pose, sc.goal.object_pose)
    ex = execute(p, p.waypoints)
    assert ex.succeeded, ex.reason
    arr = ex.log.arrays()
    fn = arr["forces_n"][:, :, 0]
    grasp = p.start.forces_n[:, 0] >= sc.cfg.grasp.force_min_n
    # forces inside the window at every tick (grasp contacts never below f_min)
    assert fn.max() <= sc.cfg.grasp.force_max_n
    assert fn[:, grasp].min() >= sc.cfg.grasp.force_min_n
    # clearance ≥ d_safe at every tick, recomputed from the logged q and pose
    robot = load_robot(p.planning_cfg)
    cl = [_independent_clearance(sc, q, x, robot)
          for q, x in zip(arr["q_rad"], arr["object_pose"], strict=True)]
    assert min(cl) >= sc.options.d_safe_m
    # it ends at the goal
    xg = np.asarray(sc.goal.object_pose)
    assert np.linalg.norm(arr["object_pose"][-1, :2] - xg[:2]) <= sc.goal.tolerance_pos_m
    assert abs(arr["object_pose"][-1, 2] - xg[2]) <= sc.goal.tolerance_theta_rad


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_planned_waypoints_hold_at_the_daemon_rate(path: Path) -> None:
    """The same waypoints tracked at the configured 500 Hz (plans are made at 25 Hz)."""
    sc, p = _planned(path)
    rate = sc.cfg.controller.rate_hz
    assert rate > p.planning_cfg.controller.rate_hz
    ex = execute(p, p.waypoints, rate_hz=rate)
    assert ex.succeeded, ex.reason
    assert ex.min_clearance_m >= sc.options.d_safe_m
    assert ex.log.max_normal_force_n <= sc.cfg.grasp.force_max_n


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_every_stored_edge_resimulates(path: Path) -> None:
    """Replaying (start state, waypoint, tick count) reproduces each node and segment."""
    _sc, p = _planned(path)
    robot = load_robot(p.planning_cfg)
    checker = StateChecker(p.planning_cfg, robot, [], 0.0, np.zeros(robot.n_capsules, bool))
    runner = EdgeRunner(p.planning_cfg, robot, checker)
    edges = [(p.tree.nodes[n.parent].state, n.goal, n.ticks, n.state)
             for n in p.tree.nodes[1:] if n.parent is not None]
    edges += [(s.start, s.goal, s.ticks, s.end) for s in p.segments]
    assert any(ticks > 0 for _, _, ticks, _ in edges)
    for start, goal, ticks, end in edges:
        got = runner.replay(start, goal, ticks)
        np.testing.assert_allclose(got.q_rad, end.q_rad, atol=REPLAY_TOL, rtol=0)
        np.testing.assert_allclose(got.q_ref_rad, end.q_ref_rad, atol=REPLAY_TOL, rtol=0)
        np.testing.assert_allclose(got.object_pose, end.object_pose, atol=REPLAY_TOL, rtol=0)
        np.testing.assert_allclose(got.stretch_m, end.stretch_m, atol=REPLAY_TOL, rtol=0)


_SIGNATURE_SCRIPT = """
import json, sys
from wamqp.planner import plan
from wamqp.planner.scenes import load_scene
sc = load_scene(sys.argv[1])
p = plan(sc.cfg, sc.goal, sc.obstacles, budget_iterations=sc.budget_iterations,
         seed=int(sys.argv[2]), options=sc.options)
print(json.dumps({"signature": p.signature(), "nodes": len(p.tree.nodes)}))
"""


def _signature_in_subprocess(path: Path, seed: int) -> dict:
    # With address-space randomisation off, a fixed hash seed and one BLAS thread, the
    # heap layout (hence the alignment of every temporary array handed to OpenBLAS) and
    # the order of every reduction repeat from run to run.
    cmd = ["setarch", platform.machine(), "-R",
           sys.executable, "-c", _SIGNATURE_SCRIPT, str(path), str(seed)]
    env = {**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1",
           "OMP_NUM_THREADS": "1"}
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_same_seed_same_plan() -> None:
    """Bit-identical waypoints, tick counts and tree size for one seed, in fresh processes.

    The planner itself is deterministic (one seeded generator, deterministic rollouts
    and a budget that only bounds the search). The numerics under it are not quite:
    OpenBLAS's kernels round differently with the alignment of their operands (~1e-11
    per tick), heap addresses change from run to run (address-space randomisation, hash
    seeds), and the closed loop amplifies the difference (docs/planner.md,
    "Determinism"). Both processes run with those sources pinned.
    """
    path = SCENES[0]
    a = _signature_in_subprocess(path, 3)
    b = _signature_in_subprocess(path, 3)
    assert a["signature"]
    assert a == b
    c = _signature_in_subprocess(path, 4)
    assert c["signature"] != a["signature"]  # the seed does drive the search


def test_goal_inside_an_obstacle_fails_at_once() -> None:
    sc = load_scene(SCENES[0])
    xg = np.asarray(sc.goal.object_pose)
    blocker = DiscObstacle(xg[:2].copy(), 0.01)
    with pytest.raises(PlanningError) as exc:
        plan(sc.cfg, sc.goal, [*sc.obstacles, blocker], budget_iterations=sc.budget_iterations,
             seed=0, options=sc.options)
    # "at once": before any search (no tree rides along), whatever the machine's speed
    assert str(exc.value).startswith("no jamming-free collision-free path found in 0 iterations")
    assert "goal object pose" in str(exc.value)
    assert not hasattr(exc.value, "tree")


def _cage(sc: Scene, gap_m: float, r_m: float = 0.005) -> list[DiscObstacle]:
    """Discs ``gap_m`` from the outer side and the end of each arm's last link at the start."""
    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    robot = load_robot(pcfg)
    start = start_from_robot_state(pcfg, robot, None)
    kin = start.kinematics
    out = []
    centre = start.object_pose[:2]
    for i in (2, 5):  # last link of each arm
        a, b, rl = kin.seg_a_m[i], kin.seg_b_m[i], robot.radius_m[i]
        u = (b - a) / np.linalg.norm(b - a)
        n = np.array([-u[1], u[0]])
        if n @ (b - centre) < 0:
            n = -n  # the side away from the object
        off = rl + gap_m + r_m
        out += [DiscObstacle(b - 0.01 * u + off * n, r_m), DiscObstacle(b + off * u, r_m)]
    # keep the goal pose itself clear, so that only the way there is walled off
    xg = np.asarray(sc.goal.object_pose)[:2]
    return [o for o in out
            if disc_obstacle_distance(xg, sc.cfg.object.radius_m, o) > 2 * sc.options.d_safe_m]


def test_walled_off_goal_fails_within_budget() -> None:
    sc = load_scene(SCENES[0])
    d_safe = sc.options.d_safe_m
    cage = _cage(sc, gap_m=d_safe + 0.3 * sc.options.plan_margin_m)
    # the start itself is valid (≥ d_safe) and the goal pose is clear of the cage:
    # the failure can only come from the search
    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    robot = load_robot(pcfg)
    start = start_from_robot_state(pcfg, robot, None)
    checker = StateChecker(pcfg, robot, cage, d_safe, start.forces_n[:, 0] >= 1.0)
    assert checker.check(start).ok
    budget = 25
    with pytest.raises(PlanningError) as exc:
        plan(sc.cfg, sc.goal, cage, budget_iterations=budget, seed=0, options=sc.options)
    # the whole iteration budget was spent, and the message says so (not the wall guard)
    msg = str(exc.value)
    assert msg.startswith(f"no jamming-free collision-free path found in {budget} iterations")
    assert f"iteration budget {budget} used up" in msg and "rollouts" in msg and "wall" in msg
    tree = exc.value.tree  # type: ignore[attr-defined]
    assert tree.goal_index is None
    assert tree.iterations == budget


def test_wall_guard_is_reported_as_such() -> None:
    """The outer wall-time guard stops a search and says it was the guard, not the budget."""
    sc = load_scene(SCENES[0])
    with pytest.raises(PlanningError) as exc:
        plan(sc.cfg, sc.goal, sc.obstacles, budget_iterations=sc.budget_iterations, seed=0,
             options=sc.options, wall_limit_s=1e-9)
    assert "wall-time guard" in str(exc.value)
    assert exc.value.tree.iterations < sc.budget_iterations  # type: ignore[attr-defined]


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"budget_iterations": 0}, "budget_iterations"),
    ({"budget_iterations": 2.5}, "budget_iterations"),
    ({"budget_iterations": True}, "budget_iterations"),
    ({"wall_limit_s": 0.0}, "wall_limit_s"),
    ({"wall_limit_s": float("nan")}, "wall_limit_s"),
])
def test_bad_budgets_name_the_argument(kwargs: dict, field: str) -> None:
    sc = load_scene(SCENES[0])
    with pytest.raises(ConfigError) as exc:
        plan(sc.cfg, sc.goal, sc.obstacles, options=sc.options, **kwargs)
    assert exc.value.field == field
    with pytest.raises(ConfigError) as exc:
        make_daemon_planner(sc.cfg, **kwargs)
    assert exc.value.field == field


def test_daemon_planner_hook_plans_from_a_measured_state() -> None:
    sc = load_scene(SCENES[0])
    planner = make_daemon_planner(sc.cfg, budget_iterations=sc.budget_iterations, seed=0,
                                  options=sc.options)
    sim = QuasiStaticSim(planning_config(sc.cfg, sc.options.rate_hz))
    wps = planner(sim.measure(0.0), sc.goal, [o.to_dict() for o in sc.obstacles])
    assert wps and all(isinstance(w, Goal) for w in wps)
    assert np.array_equal(wps[-1].object_pose, sc.goal.object_pose)
    # an impossible goal raises PlanningError (the daemon turns it into `aborted`)
    blocker = {"shape": "disc", "center_m": list(np.asarray(sc.goal.object_pose)[:2]),
               "radius_m": 0.01}
    with pytest.raises(PlanningError):
        planner(None, sc.goal, [blocker])
    # malformed obstacles name the field
    with pytest.raises(ConfigError) as exc:
        planner(None, sc.goal, [{"shape": "disc", "center_m": [0, 0], "radius_m": -1}])
    assert exc.value.field == "obstacles.0.radius_m"


def test_scene_goal_file_errors_name_the_key(tmp_path: Path) -> None:
    src = SCENES[0]
    text = src.read_text().replace('urdf = "../default.urdf"',
                                   f'urdf = "{(src.parent.parent / "default.urdf").as_posix()}"')
    (tmp_path / "s.toml").write_text(text)
    (tmp_path / "s.goal.toml").write_text('[goal]\nobject = [0.0, 0.3]\n')
    with pytest.raises(ConfigError) as exc:
        load_scene(tmp_path / "s.toml")
    assert exc.value.field == "goal.object"
    (tmp_path / "s.goal.toml").write_text('[goal]\nobject = [0.0, 0.3, 0.0]\n[planner]\nfoo = 1\n')
    with pytest.raises(ConfigError) as exc:
        load_scene(tmp_path / "s.toml")
    assert exc.value.field == "planner.foo"
    # the old wall-time budget key is refused by name, and so are bad iteration budgets
    for planner_table, key in [("budget_s = 5.0", "planner.budget_s"),
                               ("budget_iterations = 0", "planner.budget_iterations"),
                               ("budget_iterations = 10.5", "planner.budget_iterations"),
                               ('budget_iterations = "400"', "planner.budget_iterations"),
                               ("seed = -1", "planner.seed")]:
        (tmp_path / "s.goal.toml").write_text(
            f"[goal]\nobject = [0.0, 0.3, 0.0]\n[planner]\n{planner_table}\n")
        with pytest.raises(ConfigError) as exc:
            load_scene(tmp_path / "s.toml")
        assert exc.value.field == key, planner_table
    (tmp_path / "s.goal.toml").write_text(
        "[goal]\nobject = [0.0, 0.3, 0.0]\n[planner]\nbudget_iterations = 17\n")
    assert load_scene(tmp_path / "s.toml").budget_iterations == 17
    (tmp_path / "s.goal.toml").write_text('[goal]\nobject = [0.0, 0.3, 0.0]\n')
    bad = copy.copy(text) + '\n[[obstacles]]\nshape = "disc"\ncenter_m = [0.0, 0.0]\n'
    (tmp_path / "s.toml").write_text(bad)
    with pytest.raises(ConfigError) as exc:
        load_scene(tmp_path / "s.toml")
    assert exc.value.field == "obstacles.1.radius_m"
