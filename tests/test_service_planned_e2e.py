"""Issue 12 end to end: ``wamqp daemon`` with its real planner, a bridge, and a goal
planned around the table edge of ``config/scenes/baxter_table_edge``.

Both services run as processes on a fresh loopback port (scouting off) and are
stopped by their handles (:class:`service_helpers.Rig`). The goal and its obstacles
are the scene's goal file, read as a user's ``wamqp goal --obstacles FILE`` reads it
(:func:`wamqp.service.client.load_obstacles`). The daemon plans it in its planner
worker (``make_daemon_planner``: the spatial defaults, an RRT budget counted in
iterations, so the route is the same on a loaded machine); the test waits for events
only, with generous timeouts.

Two bridges, both ``--lockstep`` (the plant advances one tick per command, so the run
does not depend on the machine's speed):

- ``wamqp sim``, the quasi-static plant the planner models;
- ``wamqp mujoco``, MuJoCo's contacts. The daemon plans from MuJoCo's measured state
  with ``service.plan_margin_m = 5 mm``: MuJoCo tracks a waypoint up to 4.5 mm closer
  to the edge than the planning model predicts (its box rolls ≈ 13 mrad more and sags
  ≈ 1.5 mm more on the way down), so with the planner's default 1.5 mm margin the
  daemon's detour ran 0.4 mm *into* the table edge (``succeeded``, but not clear);
  with 5 mm its runs kept 4.3–6.1 mm, wherever MuJoCo's idle creep had put the
  planning start (docs/protocol.md, "Obstacles (version 2)").

What is checked, on both: the goal goes ``planning`` → ``executing`` through every
waypoint → ``succeeded``; the ``…/plan`` answer for the same goal is a detour (an
intermediate waypoint, every waypoint's box ``d_safe`` clear of the obstacle); and
the run the bridge recorded (its true plant states, every tick) kept ``d_safe`` from
the obstacle and the grasp's normal forces in the force window.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from service_helpers import Rig, wait_for

from wamqp.config import load_config
from wamqp.control.types import Goal
from wamqp.model.robot import load_robot
from wamqp.planner import planning
from wamqp.planner.obstacles import pose_from_wire
from wamqp.planner.planning import PlannerOptions, start_from_robot_state
from wamqp.planner.scenes import goal_path, scenes_dir
from wamqp.planner.spatial_obstacles import parse_spatial_obstacles
from wamqp.planner.spatial_poses import rotation_of
from wamqp.planner.validity import StateChecker
from wamqp.service import protocol as wire
from wamqp.service.client import load_obstacles
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.runlog import load_runlog

SCENE = scenes_dir() / "baxter_table_edge.toml"
#: Bound of one planning wait [s]: the daemon's plan takes ≈ 20 s on an idle 2-core
#: machine (24 RRT iterations); this only bounds a failure.
PLAN_WAIT_S = 600.0


def test_a_measured_spatial_state_is_the_planning_start_it_came_from() -> None:
    """The daemon plans from the bridge's last measurement: rebuilt from it, the start
    is the plant's state. Before the fix it read the arms' weight in the efforts as
    servo spring (a Baxter shoulder reference 70 mrad low) and sagged the measured box
    once more on release: the start sat 3.2 mm lower, its straight run 7 mm from the
    table edge instead of 1.4 mm, and the daemon planned no detour around it."""
    cfg = load_config(SCENE)
    sim = QuasiStaticSim(cfg)
    state = sim.measure(0.0)
    assert state.effort_nm is not None and state.object_pose is not None
    start = start_from_robot_state(cfg, sim.robot, state)
    truth = sim.state
    # the grasp is hyperstatic, its state depends on the path that led to it: the
    # rebuild lands 0.6 mrad, 0.3 mm and 1.5 N from the plant on the forearm + wrist
    # grasp (the broken rebuild was 65 mrad and 3.2 mm off)
    np.testing.assert_allclose(start.q_rad, truth.q_rad, atol=1e-3)
    np.testing.assert_allclose(start.object_pose[:3], truth.object_pose[:3], atol=5e-4)
    np.testing.assert_allclose(start.object_pose[3:], truth.object_pose[3:], atol=1e-3)
    np.testing.assert_allclose(start.forces_n[:, 0], truth.forces_n[:, 0], atol=2.5)


def test_the_daemon_planner_plans_with_the_scenes_service_margin(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``service.plan_margin_m`` is the margin the daemon's planner hook plans with; unset,
    the planner's own (the scene's options, :meth:`PlannerOptions.for_scene`)."""
    seen: list[PlannerOptions] = []

    def fake_plan(cfg, goal, obstacles, **kw):  # records the options, plans nothing
        seen.append(kw["options"])
        return type("P", (), {"waypoints": [goal]})()

    monkeypatch.setattr(planning, "plan", fake_plan)
    goal = Goal(object_pose=np.array([0.59, 0.0, 0.356, 0.0, 0.0, 0.0, 1.0]))
    config = tmp_path / SCENE.name
    for text in ("", "\n[service]\nplan_margin_m = 0.005\n"):
        config.write_text(f'extends = "{SCENE.resolve()}"\n' + text)
        assert planning.make_daemon_planner(load_config(config))(None, goal, []) == [goal]
    default = PlannerOptions.for_scene(load_config(SCENE))
    assert seen[0] == default and default.plan_margin_m != 0.005
    assert seen[1] == dataclasses.replace(default, plan_margin_m=0.005)


def _scene_goal() -> dict:
    """The scene's goal as a v2 goal request's keys (wire order, scalar first)."""
    g = tomllib.loads(goal_path(SCENE).read_text())["goal"]
    return {"object": g["object"], "tolerance_pos_m": g["tolerance_pos_m"],
            "tolerance_angle_rad": g["tolerance_theta_rad"]}


def test_daemon_plans_and_executes_a_spatial_goal_around_the_table_edge(tmp_path: Path) -> None:
    _plan_and_execute_around_the_edge(tmp_path, "sim")


#: The daemon's planning margin on MuJoCo [m] (module docstring): MuJoCo's run came
#: 4.5 mm closer to the edge than the planner's model predicted.
MUJOCO_PLAN_MARGIN_M = 0.005


def test_daemon_plans_and_executes_a_spatial_goal_around_the_table_edge_on_mujoco(
        tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    _plan_and_execute_around_the_edge(tmp_path, "mujoco",
                                      plan_margin_m=MUJOCO_PLAN_MARGIN_M)


def _plan_and_execute_around_the_edge(tmp_path: Path, program: str, *,
                                      plan_margin_m: float | None = None) -> None:
    """Daemon + ``wamqp <program> --lockstep`` on the scene: the ``…/plan`` detour, the
    planned goal executed to ``succeeded``, and the recorded run clear and in the
    force window (module docstring)."""
    obstacles = load_obstacles(goal_path(SCENE))
    goal = {**_scene_goal(), "obstacles": obstacles}
    record = tmp_path / "bridge-run.npz"
    # the plan's budget is iterations; its outer wall guard (service.plan_wall_limit_s,
    # 60 s by default, ≈ 2-3 plans' time here) raised so a slow host cannot fail it
    service = f"\n[service]\nplan_wall_limit_s = {PLAN_WAIT_S}\n"
    if plan_margin_m is not None:
        service += f"plan_margin_m = {plan_margin_m}\n"
    config = tmp_path / SCENE.name
    config.write_text(f'extends = "{SCENE.resolve()}"\n' + service)
    r = Rig(tmp_path, config)
    events: list[dict] = []
    try:
        # the lockstep bridge steps the 3-D statics between states; on a loaded host one
        # step can outlast the service tests' 5 s stale-bridge watchdog (seen at load 10)
        r.start_daemon("--state-timeout", str(PLAN_WAIT_S))
        r.start_bridge("--record", str(record), program=program)
        session = r.connect()
        sub = session.declare_subscriber(
            r.keys.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        r.wait_ready()
        cfg = r.cfg
        d_safe_m = PlannerOptions.for_scene(cfg).d_safe_m  # the daemon hook's
        specs = parse_spatial_obstacles(obstacles)
        robot = load_robot(cfg, spatial=True)
        # only its clearance is used (the force window is checked on the run below)
        checker = StateChecker(cfg, robot, specs, d_safe_m,
                               np.ones(len(cfg.contacts.links), dtype=bool))
        assert checker.spatial is not None

        # …/plan: the route, not executed — a detour whose every box pose is clear
        ok, rep = r.query(r.keys.plan, json.dumps({"version": 2, **goal}).encode(),
                          timeout_s=PLAN_WAIT_S)
        assert ok, rep
        plan = wire.PlanReplyV2.model_validate(rep)
        assert len(plan.waypoints) >= 2, f"no detour: {plan.waypoints}"
        # the last waypoint is the goal (its quaternion renormalised on the wire)
        np.testing.assert_allclose(plan.waypoints[-1].object, goal["object"], atol=1e-5)
        first = np.asarray(plan.waypoints[0].object[:3])
        assert np.linalg.norm(first - goal["object"][:3]) > goal["tolerance_pos_m"], \
            "the first waypoint is the goal itself: not a detour"
        for k, wp in enumerate(plan.waypoints):
            assert wp.object is not None
            d = checker.spatial.object_to_obstacle(pose_from_wire(wp.object), 0)
            assert d >= d_safe_m, f"waypoint {k}'s box is {d * 1e3:.2f} mm from the edge"
        assert r.status().state is wire.GoalState.IDLE  # nothing was executed

        # the goal itself: planned in the daemon, then executed waypoint by waypoint
        ok, rep = r.goal(id="around-edge", timeout_s=300, **goal)
        assert ok and rep["state"] == "planning", rep
        end = r.wait_terminal("around-edge", PLAN_WAIT_S)
        assert end.state is wire.GoalState.SUCCEEDED, end
        n = end.waypoints
        assert n >= 2 and end.waypoint == n - 1, end
        wait_for(lambda: any(e["code"] == "goal_succeeded" for e in events),
                 what="the goal_succeeded event")
        mine = [e["code"] for e in events if e.get("goal_id") == "around-edge"
                and e["code"].startswith(("goal_", "waypoint_"))]  # the life cycle
        assert mine == ["goal_accepted", "goal_executing",
                        *["waypoint_reached"] * (n - 1), "goal_succeeded"], mine
        executing = next(e for e in events if e["code"] == "goal_executing")
        assert f"({n} waypoint(s))" in executing["message"], executing
        assert end.goal_max_normal_force_n <= cfg.grasp.force_max_n, end
        sub.undeclare()
        # the bridge writes its run when stopped
        assert r.bridge is not None and r.bridge.stop() == 0
    finally:
        r.close()

    run = load_runlog(record)
    forces = np.asarray(run.forces_n)[:, :, 0]  # (ticks, links) true normal forces [N]
    assert len(forces) > 100  # the whole lockstep run, idle hold and goal
    held = forces[0] >= cfg.grasp.force_min_n  # the links holding the box at the start
    assert held.sum() >= 2, forces[0]
    assert forces[:, held].min() >= cfg.grasp.force_min_n, "grasp force below the window"
    assert forces.max() <= cfg.grasp.force_max_n, "normal force above the window"
    low, clear, exact = _run_clearance_m(cfg, robot, checker, run)
    assert low >= d_safe_m, f"clearance {low * 1e3:.2f} mm < d_safe"
    # the run did go near the edge: the obstacle mattered (the idle start is far clearer)
    assert min(clear) < clear[0]
    print(f"{program}: {n} waypoints; run of {len(run.q_rad)} ticks ({exact} computed): "
          f"clearance >= {low * 1e3:.2f} mm (start {clear[0] * 1e3:.2f}), grasp forces "
          f"{forces[:, held].min():.1f}..{forces.max():.1f} N")


#: Motion bound of :func:`_run_clearance_m` [m]: a tick whose every point moved less
#: than this since the last computed tick is bounded, not computed.
CLEARANCE_STEP_M = 5e-5


def _run_clearance_m(cfg, robot, checker, run) -> tuple[float, list[float], int]:
    """A lower bound of the smallest clearance over *every* tick of ``run`` [m], the
    clearances computed and how many.

    A clearance (capsule–obstacle, box–obstacle and capsule–capsule distances) moves
    by at most twice the largest displacement of a point of a body: a capsule's points
    move no more than its segment's ends, the box's no more than ``|Δp| + ρ θ`` (ρ its
    half-diagonal, θ the angle of ``R' Rᵀ``). So a tick whose bodies moved less than
    :data:`CLEARANCE_STEP_M` since the last computed tick has a clearance of at least
    that tick's less ``2 ×`` the step; the others are computed (0.7 ms each: the idle
    ticks while the daemon plans, ≈ 20 000 on MuJoCo, would cost ≈ 15 s)."""
    rho = 0.5 * float(np.linalg.norm(cfg.object.size_m))
    clear: list[float] = []
    ref = None
    for q, pose in zip(run.q_rad, run.object_pose, strict=True):
        a, b = _segments(robot, q)
        rot = rotation_of(np.asarray(pose))
        if ref is not None:
            a0, b0, p0, rot0 = ref
            moved = max(float(np.linalg.norm(a - a0, axis=1).max()),
                        float(np.linalg.norm(b - b0, axis=1).max()),
                        float(np.linalg.norm(np.asarray(pose[:3]) - p0))
                        + rho * float(np.linalg.norm(pin.log3(rot @ rot0.T))))
            if moved < CLEARANCE_STEP_M:
                continue
        clear.append(checker.spatial.clearance(a, b, pose, checker.pairs).min_m)
        ref = (a, b, np.asarray(pose[:3]), rot)
    return min(clear) - 2.0 * CLEARANCE_STEP_M, clear, len(clear)


def _segments(robot, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    kin = robot.kinematics(np.asarray(q_rad))
    return kin.seg_a_m, kin.seg_b_m
