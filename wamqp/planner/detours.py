"""Is a spatial planner scene a detour? Clearance of its obstacles along chosen routes.

Used to place the obstacles of ``config/scenes/baxter_*`` (docs/planner.md, "Spatial
planning"). Each route is a chain of box translations from the settled start
(``dx,dy,dz`` [m], the start's rotation kept), tracked daemon-style at the scene's
planning rate (one controller, ``wamqp.planner.planning.execute``) with **no
obstacle in the checker**, so that a route is recorded in full; then the clearance
of the scene's obstacles to the box and to the link capsules is computed along it
with the planner's own coal queries (``SpatialDistance``) and printed [mm]: minimum,
at the start and at the end. A scene is a detour when the straight route's minimum
is below ``d_safe`` (negative: penetration) and another route keeps it::

    python tools/scene_detours.py config/scenes/baxter_overhead_bar.toml \\
        --route "straight: -0.05,0,0.05" --route "back, up: -0.05,0,0; -0.05,0,0.05"

The goal tolerance of every leg is the scene goal's; the waypoint positions are
reached only to it (the printed end offset shows where a route stopped).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from wamqp.control.types import Goal
from wamqp.exceptions import ConfigError
from wamqp.model.primitives import primitive_from_config
from wamqp.model.robot import load_robot
from wamqp.planner.planning import execute, start_from_robot_state
from wamqp.planner.rollout import planning_config
from wamqp.planner.scenes import load_scene
from wamqp.planner.spatial_obstacles import SpatialDistance


def parse_route(text: str) -> tuple[str, list[np.ndarray]]:
    """``"name: dx,dy,dz; dx,dy,dz"`` → the name and the translations [m]; a
    :class:`~wamqp.exceptions.ConfigError` naming ``--route`` when it is not that."""
    name, _, legs = text.partition(":")
    try:
        out = [np.array([float(v) for v in leg.split(",")]) for leg in legs.split(";")]
    except ValueError:
        out = []
    if not name.strip() or not out or any(leg.shape != (3,) or not np.all(np.isfinite(leg))
                                          for leg in out):
        raise ConfigError(f"{text!r} is not \"name: dx,dy,dz[; dx,dy,dz ...]\" [m]",
                          field="--route")
    return name.strip(), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="tools/scene_detours.py",
                                 description=__doc__.split("\n")[0])
    ap.add_argument("scene", help="config/scenes/<name>.toml (its .goal.toml beside it)")
    ap.add_argument("--route", action="append", required=True,
                    help='"name: dx,dy,dz[; dx,dy,dz ...]" box translations [m]')
    ap.add_argument("--horizon-s", type=float, default=4.0, help="per leg [s] (default 4)")
    args = ap.parse_args(argv)
    try:
        routes = [parse_route(text) for text in args.route]
    except ConfigError as err:
        ap.error(str(err))
    sc = load_scene(Path(args.scene))
    pcfg = planning_config(sc.cfg, sc.options.rate_hz)
    robot = load_robot(pcfg, spatial=True)
    start = start_from_robot_state(pcfg, robot, None)
    lengths = np.array([np.linalg.norm(c.p1_local_m - c.p0_local_m) for c in robot.capsules])
    dist = SpatialDistance(list(sc.obstacles), robot.radius_m, lengths,
                           primitive_from_config(sc.cfg.object))
    n = len(sc.obstacles)
    print(f"{sc.name}: settled start {np.round(start.object_pose[:3], 4)}, "
          f"d_safe {sc.options.d_safe_m * 1e3:.1f} mm")
    for name, legs in routes:
        wps = [Goal(object_pose=np.r_[start.object_pose[:3] + d, start.object_pose[3:]],
                    tolerance_pos_m=sc.goal.tolerance_pos_m,
                    tolerance_theta_rad=sc.goal.tolerance_theta_rad) for d in legs]
        box: list[float] = []
        links: list[float] = []

        def record(s, box=box, links=links) -> None:
            kin = s.kinematics
            box.append(min(dist.object_to_obstacle(s.object_pose, i) for i in range(n)))
            links.append(min(float(dist.capsules_to_obstacle(kin.seg_a_m, kin.seg_b_m,
                                                              i).min()) for i in range(n)))

        ex = execute(pcfg, wps, obstacles=[], start=start, d_safe_m=sc.options.d_safe_m,
                     horizon_s=args.horizon_s, on_tick=record)
        b, k = np.array(box) * 1e3, np.array(links) * 1e3
        end = (ex.final_state.object_pose[:3] - start.object_pose[:3]) * 1e3
        print(f"  {name:<16} {'reached' if ex.succeeded else ex.reason:<10} "
              f"{len(b) - 1:4d} ticks, end offset {np.round(end, 1)} mm | box min "
              f"{b.min():6.1f} (start {b[0]:5.1f}, end {b[-1]:5.1f}) | links min "
              f"{k.min():6.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
