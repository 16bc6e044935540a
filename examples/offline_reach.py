"""Offline reach: move the held object 2 cm along its squeeze-free direction and plot it.

No network: the controller drives the quasi-static plant in one process. The plot
shows the arms and the object in the task plane and every contact's normal force
against the safe window.

    python examples/offline_reach.py [--distance-m 0.02] [--duration-s 10] [--out reach.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import wamqp


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--distance-m", type=float, default=0.02,
                   help="along the free direction [m]; the sign picks the way")
    p.add_argument("--duration-s", type=float, default=10.0, help="simulated time limit [s]")
    p.add_argument("--out", type=Path, default=Path("out/offline_reach.png"))
    args = p.parse_args()

    cfg = wamqp.load_config(wamqp.default_config_path())
    goal = wamqp.reachable_object_goal(cfg, distance_m=args.distance_m)
    run = wamqp.run_offline(cfg, goal, duration_s=args.duration_s)
    png = wamqp.plot_run(run, cfg, args.out, title=f"offline reach — {run.outcome}")

    window = (cfg.grasp.force_min_n, cfg.grasp.force_max_n)
    print(f"outcome: {run.outcome} after {run.t_s[-1]:.2f} s simulated ({len(run.t_s)} ticks)")
    print(f"normal forces [N]: min {run.min_active_normal_force_n:.2f}, "
          f"max {run.max_normal_force_n:.2f}, window {window}")
    print(f"plot: {png}")
    return 0 if run.outcome == "succeeded" else 1


if __name__ == "__main__":
    raise SystemExit(main())
