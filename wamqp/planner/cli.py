"""``wamqp plan --scene FILE [--plot out.png] [--seed N] [--budget-iterations N] [--no-execute]``.

Plans the scene's goal around its obstacles, prints the waypoints, executes them
daemon-style on the planning model (one controller, quasi-static plant) and, with
``--plot``, draws: left, the task plane (obstacles, arm snapshots at the start, at
each waypoint and at the end, the object at start and goal); right, a zoom on the
object centre with the tree's edges, the chosen path, the executed path, and the
``d_safe`` contour of the object against each obstacle (the object centre must stay
outside it; link clearances are checked too but have no such picture).
The budget is in RRT iterations (the same seed plans the same on any machine); the
wall time used is printed beside it, and ``--wall-limit-s`` is only an outer guard.
A spatial scene (``dimension = 3``) gets a 3-D figure instead (:func:`plot_plan_3d`).
Exit status: 0 planned (and executed), 1 planning failed, 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from wamqp.exceptions import PlanningError, WamqpError
from wamqp.planner.obstacles import Obstacle, disc_obstacle_distance, pose_to_wire
from wamqp.planner.planning import DEFAULT_WALL_LIMIT_S, Execution, Plan, execute, plan
from wamqp.planner.rrt import Tree
from wamqp.planner.scenes import Scene, load_scene
from wamqp.planner.spatial_obstacles import SpatialObstacle


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wamqp plan", description=__doc__.split("\n")[0])
    p.add_argument("--scene", required=True, help="scene config (config/scenes/<name>.toml)")
    p.add_argument("--plot", metavar="PNG", help="write a plot of the tree and the path")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scene's)")
    p.add_argument("--budget-iterations", type=int, default=None, metavar="N",
                   help="RRT iteration budget (default: the scene's budget_iterations)")
    p.add_argument("--wall-limit-s", type=float, default=DEFAULT_WALL_LIMIT_S, metavar="T",
                   help="outer wall-time guard [s] against a runaway search "
                        f"(default {DEFAULT_WALL_LIMIT_S:g})")
    p.add_argument("--no-execute", action="store_true", help="plan only")
    return p


def plot_plan(scene: Scene, path: str | Path, result: Plan | None, tree: Tree | None,
              execution: Execution | None, title: str) -> Path:
    """Write the planner figure (module docstring)."""
    if int(scene.cfg.dimension) == 3:
        return plot_plan_3d(scene, path, result, tree, execution, title)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from wamqp.plotting import ArmKinematics, draw_arms, draw_obstacles, style_task_plane

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = scene.cfg
    R = cfg.object.radius_m
    fig, (ax, az) = plt.subplots(1, 2, figsize=(14, 6.5))
    kin = ArmKinematics(cfg)
    obstacles = [o.to_dict() for o in scene.obstacles]
    goal_pose = np.asarray(scene.goal.object_pose, dtype=float)
    nodes = tree.nodes if tree is not None else []
    start = nodes[0].state if nodes else None
    snaps: list[np.ndarray] = []
    if start is not None:
        snaps.append(start.q_rad)
    if result is not None:
        snaps += [s.end.q_rad for s in result.segments]
    cmap = plt.get_cmap("viridis")
    for i, q in enumerate(snaps):
        c = matplotlib.colors.to_hex(cmap(i / max(1, len(snaps) - 1)))
        draw_arms(ax, cfg, q, color=c, alpha=0.35, kinematics=kin,
                  label="start" if i == 0 else (f"waypoint {i}" if i < len(snaps) - 1 else "end"))
    draw_obstacles(ax, obstacles)
    if start is not None:
        ax.add_patch(Circle(tuple(start.object_pose[:2]), R, fill=False, color="k", lw=1.2))
    ax.add_patch(Circle(tuple(goal_pose[:2]), R, fill=False, color="tab:red", lw=1.2, ls="--",
                        label="goal"))
    style_task_plane(ax, "task plane: obstacles, arm snapshots")

    # zoom on the object centre
    pts = [goal_pose[:2]] + [n.pose[:2] for n in nodes]
    if execution is not None and execution.log.object_pose:
        pts += [p[:2] for p in execution.log.object_pose]
    pts_a = np.asarray(pts)
    lo, hi = pts_a.min(axis=0) - 0.01, pts_a.max(axis=0) + 0.01
    for n in nodes[1:]:
        az.plot(n.trace[:, 0], n.trace[:, 1], color="0.6", lw=0.7)
    if nodes:
        az.plot([n.pose[0] for n in nodes], [n.pose[1] for n in nodes], ".", color="0.4", ms=3,
                label=f"tree ({len(nodes)} nodes)")
    if result is not None:
        for i, s in enumerate(result.segments):
            az.plot(s.trace[:, 0], s.trace[:, 1], color="tab:red", lw=2,
                    label="planned path" if i == 0 else None)
            az.plot(*s.goal.object_pose[:2], "x", color="tab:red", ms=7)  # type: ignore[index]
    if execution is not None:
        e = np.asarray(execution.log.object_pose)
        az.plot(e[:, 0], e[:, 1], "--", color="tab:blue", lw=1.2, label="executed (daemon-style)")
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 160), np.linspace(lo[1], hi[1], 160))
    d_safe = result.options.d_safe_m if result is not None else scene.options.d_safe_m
    for ob in scene.obstacles:
        dist = _object_distance_grid(gx, gy, R, ob)
        az.contourf(gx, gy, dist, levels=[-1.0, d_safe], colors=["0.5"], alpha=0.35)
        az.contour(gx, gy, dist, levels=[d_safe], colors=["0.3"], linewidths=1)
    if start is not None:
        az.plot(*start.object_pose[:2], "ko", label="start")
    az.plot(*goal_pose[:2], "*", color="tab:red", ms=12, label="goal")
    az.set_xlim(lo[0], hi[0])
    az.set_ylim(lo[1], hi[1])
    az.set_aspect("equal")
    az.set_xlabel("object x [m]")
    az.set_ylabel("object y [m]")
    az.set_title("object centre: tree, path; grey = object within d_safe of an obstacle")
    az.legend(loc="best", fontsize=7)
    az.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _obstacle_surface(ob: SpatialObstacle, n: int = 18
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (n, n) ×3 of an obstacle's surface, for a wireframe [m]."""
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, n), np.linspace(0, np.pi, n))
    sphere = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], axis=-1)
    if ob.shape == "sphere":
        local = ob.dims[0] * sphere
    elif ob.shape == "box":  # a cube's surface by pushing the sphere out to the faces
        half = 0.5 * np.asarray(ob.dims)
        local = half * sphere / np.abs(sphere).max(axis=-1, keepdims=True)
    else:
        length, r = ob.dims
        local = r * sphere
        local[..., 2] += np.where(local[..., 2] >= 0, 0.5 * length, -0.5 * length)
    pts = local @ ob.rotation.T + ob.position_m
    return pts[..., 0], pts[..., 1], pts[..., 2]


def _equal_limits(ax, pts: np.ndarray, pad_m: float) -> None:
    """Equal-scale 3-D axis limits around ``pts`` (m, 3) [m]."""
    lo, hi = pts.min(axis=0) - pad_m, pts.max(axis=0) + pad_m
    half, mid = 0.5 * float((hi - lo).max()), 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))


def plot_plan_3d(scene: Scene, path: str | Path, result: Plan | None, tree: Tree | None,
                 execution: Execution | None, title: str) -> Path:
    """The spatial planner figure: left, the arms' link capsules (axes) at the start and
    at each waypoint's end, the obstacles (wireframes) and the box's centre path; right,
    a zoom on the box centre: the tree's edges (grey), the planned path (red), the
    executed one (blue, dashed), start and goal. Axes in metres, equal scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(14, 6.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    az = fig.add_subplot(1, 2, 2, projection="3d")
    nodes = tree.nodes if tree is not None else []
    goal = np.asarray(scene.goal.object_pose, dtype=float)
    states = [nodes[0].state] if nodes else []
    if result is not None:
        states += [s.end for s in result.segments]
    cmap = plt.get_cmap("viridis")
    for k, st in enumerate(states):
        c = cmap(k / max(1, len(states) - 1))
        kin = st.kinematics
        for i in range(kin.seg_a_m.shape[0]):
            seg = np.stack([kin.seg_a_m[i], kin.seg_b_m[i]])
            ax.plot(*seg.T, color=c, lw=3, alpha=0.7,
                    label=("start" if k == 0 else f"waypoint {k}") if i == 0 else None)
    for ob in scene.obstacles:
        if isinstance(ob, SpatialObstacle):
            for a in (ax, az):
                a.plot_wireframe(*_obstacle_surface(ob), color="0.35", lw=0.4)
    for a in (ax, az):
        for n in nodes[1:]:
            a.plot(*n.trace[:, :3].T, color="0.6", lw=0.7)
        if result is not None:
            for i, s in enumerate(result.segments):
                a.plot(*s.trace[:, :3].T, color="tab:red", lw=2,
                       label="planned path" if i == 0 else None)
        if execution is not None and execution.log.object_pose:
            e = np.asarray(execution.log.object_pose)
            a.plot(*e[:, :3].T, "--", color="tab:blue", lw=1.2, label="executed")
        if nodes:
            a.scatter(*nodes[0].pose[:3], color="k", label="start")
        a.scatter(*goal[:3], color="tab:red", marker="*", s=80, label="goal")
        a.set_xlabel("x [m]")
        a.set_ylabel("y [m]")
        a.set_zlabel("z [m]")
    _equal_limits(az, np.array([goal[:3]] + [n.pose[:3] for n in nodes]), 0.01)
    arm_pts = [goal[:3]] + [p for st in states for p in (*st.kinematics.seg_a_m,
                                                           *st.kinematics.seg_b_m)]
    _equal_limits(ax, np.array(arm_pts), 0.08)
    az.set_title(f"box centre: tree ({len(nodes)} nodes), path")
    ax.set_title("link capsules (axes), obstacles, box centre path")
    ax.legend(loc="upper left", fontsize=7)
    az.legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _object_distance_grid(gx: np.ndarray, gy: np.ndarray, radius_m: float,
                          ob: Obstacle) -> np.ndarray:
    out = np.empty_like(gx)
    for idx in np.ndindex(gx.shape):
        out[idx] = disc_obstacle_distance(np.array([gx[idx], gy[idx]]), radius_m, ob)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        scene = load_scene(args.scene)
    except WamqpError as err:
        print(f"wamqp plan: {err}", file=sys.stderr)
        return 2
    seed = scene.seed if args.seed is None else args.seed
    budget = scene.budget_iterations if args.budget_iterations is None \
        else args.budget_iterations
    result: Plan | None = None
    tree: Tree | None = None
    execution: Execution | None = None
    try:
        result = plan(scene.cfg, scene.goal, scene.obstacles, budget_iterations=budget,
                      seed=seed, options=scene.options, wall_limit_s=args.wall_limit_s)
        tree = result.tree
    except PlanningError as err:
        print(f"wamqp plan: {err}", file=sys.stderr)
        tree = getattr(err, "tree", None)
        if args.plot:
            plot_plan(scene, args.plot, None, tree, None, f"{scene.name}: {err}")
            print(f"plot: {args.plot}")
        return 1
    except WamqpError as err:
        print(f"wamqp plan: {err}", file=sys.stderr)
        return 2
    print(f"scene {scene.name}: planned in {result.iterations} of {budget} iterations, "
          f"{len(tree.nodes)} nodes, {result.rollouts} rollouts, {result.ticks} ticks at "
          f"{result.options.rate_hz:g} Hz; wall {result.plan_time_s:.2f} s "
          f"(search {result.search_time_s:.2f} s)")
    v = result.verification
    if v is not None:
        print(f"re-executed at {result.verify_rate_hz:g} Hz before returning: "
              f"{len(v.clearance_m) - 1} ticks, min clearance {v.min_clearance_m * 1e3:.2f} mm, "
              f"max normal force {v.log.max_normal_force_n:.2f} N ({result.tree.rejected} goal "
              f"paths refused, {result.verify_ticks} re-execution ticks in all)")
    # printed as a user writes them (the goal file's and the wire's order: a spatial
    # pose is [x, y, z, qw, qx, qy, qz], not wamqp's scalar-last internal order)
    spatial = result.waypoints and np.asarray(result.waypoints[0].object_pose).size == 7
    print(f"waypoints (object {'[x, y, z, qw, qx, qy, qz]' if spatial else '[x, y, θ]'}):")
    for i, wp in enumerate(result.waypoints):
        x = np.asarray(wp.object_pose)
        if x.size == 7:
            x = np.asarray(pose_to_wire(x))
        print(f"  waypoint {i + 1}: object [{', '.join(f'{v:+.4f}' for v in x)}] "
              f"(tol {wp.tolerance_pos_m * 1e3:.1f} mm, {wp.tolerance_theta_rad:.3f} rad)")
    title = (f"{scene.name}: {len(result.waypoints)} waypoints, "
             f"{result.iterations} iterations ({result.plan_time_s:.2f} s)")
    if not args.no_execute:
        execution = execute(result, result.waypoints)
        status = "succeeded" if execution.succeeded else f"FAILED ({execution.reason})"
        print(f"execution: {status}; min clearance {execution.min_clearance_m * 1e3:.2f} mm, "
              f"max normal force {execution.log.max_normal_force_n:.2f} N")
        title += f"; executed: {status}"
    if args.plot:
        plot_plan(scene, args.plot, result, tree, execution, title)
        print(f"plot: {args.plot}")
    return 0 if execution is None or execution.succeeded else 1


if __name__ == "__main__":
    sys.exit(main())
