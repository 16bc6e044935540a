"""``wamqp bench plan``: the closed-loop RRT over seeds, per scene.

For every scene in ``config/scenes`` (planar and spatial; ``--dimension 2|3`` picks
one kind; or ``--scene``), for seeds ``0 … N−1``: plan
with the iteration budget (default: the scene's ``budget_iterations``; wall time is
only an outer guard, ``--wall-limit-s``), then execute the waypoints daemon-style (one
controller, not reset between waypoints) on the planning model and record

- success (planned *and* executed with clearance ≥ ``d_safe`` and forces in window),
- RRT iterations used (median, p95, max) — machine-independent — and, separately,
  the wall time of the plan [s] (median, p95, max) on this machine; tree size, rollouts,
  controller ticks of the search (planning rate) and of the planner's own
  re-execution (``Plan.verify_ticks``: the planning rate plus the daemon's) — counts,
  so the work of a plan can be compared across machines —, goal paths the
  re-execution refused,
- object path length [m] of the executed run,
- minimum clearance [mm] and maximum normal force [N] over the executed run;
- with ``--check-rate-hz 500``: whether the same waypoints also execute with the
  controller and plant at that rate (the daemon's) keeping ``d_safe`` and the force
  window, the clearance and the largest normal force there.

Success depends only on the seeds and the iteration budget; the wall times depend on
the machine and its load (the output names the host).
``--json FILE`` writes every run; a tqdm bar goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from wamqp.exceptions import PlanningError
from wamqp.planner.planning import DEFAULT_WALL_LIMIT_S, execute, path_length_m, plan
from wamqp.planner.scenes import load_scene, scene_paths


@dataclass
class Run:
    """One (scene, seed) outcome."""

    scene: str
    seed: int
    planned: bool
    executed: bool
    #: RRT iterations used (all of the budget when planning failed).
    iterations: int
    #: Wall time of the plan [s] (this machine, reported only).
    plan_time_s: float
    nodes: int
    rollouts: int
    waypoints: int
    path_length_m: float
    min_clearance_mm: float
    max_force_n: float
    reason: str
    #: Controller ticks of the search and shortcut, and of the plan's re-execution.
    ticks: int = 0
    verify_ticks: int = 0
    #: Goal paths the planner's re-execution refused.
    rejected: int = 0
    #: Executed again at ``--check-rate-hz`` (None when not asked).
    executed_at_check_rate: bool | None = None
    min_clearance_check_mm: float = float("nan")
    max_force_check_n: float = float("nan")


def run_one(path: Path, seed: int, budget_iterations: int | None = None,
            check_rate_hz: float | None = None,
            wall_limit_s: float = DEFAULT_WALL_LIMIT_S) -> Run:
    """Plan and execute one (scene, seed); ``budget_iterations`` None: the scene's."""
    sc = load_scene(path)
    budget = sc.budget_iterations if budget_iterations is None else budget_iterations
    t0 = time.perf_counter()
    try:
        p = plan(sc.cfg, sc.goal, sc.obstacles, budget_iterations=budget, seed=seed,
                 options=sc.options, wall_limit_s=wall_limit_s)
    except PlanningError as err:
        tree = getattr(err, "tree", None)
        return Run(sc.name, seed, False, False, tree.iterations if tree else 0,
                   time.perf_counter() - t0, len(tree.nodes) if tree else 0, 0, 0,
                   float("nan"), float("nan"), float("nan"), str(err),
                   rejected=tree.rejected if tree else 0)
    ex = execute(p, p.waypoints)
    length = path_length_m(np.asarray(ex.log.object_pose))
    run = Run(sc.name, seed, True, ex.succeeded, p.iterations, p.plan_time_s, len(p.tree.nodes),
              p.rollouts,
              len(p.waypoints), length, ex.min_clearance_m * 1e3, ex.log.max_normal_force_n,
              ex.reason, ticks=p.ticks, verify_ticks=p.verify_ticks, rejected=p.tree.rejected)
    if check_rate_hz is not None:
        ex2 = execute(p, p.waypoints, rate_hz=check_rate_hz)
        run.executed_at_check_rate = ex2.succeeded
        run.min_clearance_check_mm = ex2.min_clearance_m * 1e3
        run.max_force_check_n = ex2.log.max_normal_force_n
        if not ex2.succeeded:
            run.reason = f"at {check_rate_hz:g} Hz: {ex2.reason}"
    return run


def summarize(runs: list[Run]) -> dict[str, float]:
    t = np.array([r.plan_time_s for r in runs if r.planned])
    it = np.array([r.iterations for r in runs if r.planned])
    ok = [r for r in runs if r.executed]
    return {
        "iterations_median": float(np.median(it)) if it.size else float("nan"),
        "iterations_p95": float(np.percentile(it, 95)) if it.size else float("nan"),
        "iterations_max": float(it.max()) if it.size else float("nan"),
        "seeds": len(runs),
        "success_rate": len(ok) / max(1, len(runs)),
        "planned_rate": sum(r.planned for r in runs) / max(1, len(runs)),
        "plan_time_median_s": float(np.median(t)) if t.size else float("nan"),
        "plan_time_p95_s": float(np.percentile(t, 95)) if t.size else float("nan"),
        "plan_time_max_s": float(t.max()) if t.size else float("nan"),
        "path_length_median_m": float(np.median([r.path_length_m for r in ok])) if ok else
        float("nan"),
        "min_clearance_mm": float(min(r.min_clearance_mm for r in ok)) if ok else float("nan"),
        "max_force_n": float(max(r.max_force_n for r in ok)) if ok else float("nan"),
        "waypoints_median": float(np.median([r.waypoints for r in ok])) if ok else float("nan"),
        "ticks_median": float(np.median([r.ticks for r in runs if r.planned]))
        if it.size else float("nan"),
        "verify_ticks_median": float(np.median([r.verify_ticks for r in runs if r.planned]))
        if it.size else float("nan"),
        "rejected_total": float(sum(r.rejected for r in runs)),
        "check_rate_success": (sum(bool(r.executed_at_check_rate) for r in runs)
                               / max(1, len(runs))),
        "check_rate_min_clearance_mm": float(np.nanmin(
            [r.min_clearance_check_mm for r in runs] + [np.inf])),
        "check_rate_max_force_n": float(np.nanmax(
            [r.max_force_check_n for r in runs] + [-np.inf])),
    }


def _counts_and_times(name: str, s: dict[str, float]) -> str:
    return (f"{name:<20} {100 * s['success_rate']:7.0f}% {s['iterations_median']:6.0f} "
            f"{s['iterations_p95']:6.0f} {s['iterations_max']:6.0f} "
            f"{s['plan_time_median_s']:7.2f}s {s['plan_time_p95_s']:7.2f}s "
            f"{s['plan_time_max_s']:7.2f}s")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="wamqp bench plan", description=__doc__.split("\n")[0])
    ap.add_argument("--scene", action="append", help="scene file (repeatable; default: all)")
    ap.add_argument("--dimension", type=int, choices=(2, 3), default=None,
                    help="only the planar (2) or the spatial (3) scenes (default: all)")
    ap.add_argument("--seeds", type=int, default=30, help="seeds per scene (default 30)")
    ap.add_argument("--budget-iterations", type=int, default=None, metavar="N",
                    help="RRT iteration budget (default: each scene's budget_iterations)")
    ap.add_argument("--wall-limit-s", type=float, default=DEFAULT_WALL_LIMIT_S, metavar="T",
                    help=f"outer wall-time guard per plan [s] (default {DEFAULT_WALL_LIMIT_S:g})")
    ap.add_argument("--json", metavar="FILE", help="write every run and the summaries")
    ap.add_argument("--jsonl", metavar="FILE",
                    help="append every run to FILE as soon as it is done (one JSON per line)")
    ap.add_argument("--check-rate-hz", type=float, default=None, metavar="HZ",
                    help="also execute every plan at this controller rate (e.g. 500)")
    args = ap.parse_args(argv)
    paths = [Path(p) for p in args.scene] if args.scene else \
        scene_paths(dimension=args.dimension)
    load_start = os.getloadavg()[0]
    runs: dict[str, list[Run]] = {}
    bar = tqdm(total=len(paths) * args.seeds, file=sys.stderr, desc="bench plan")
    for path in paths:
        runs[path.stem] = []
        for seed in range(args.seeds):
            runs[path.stem].append(run_one(path, seed, args.budget_iterations,
                                           args.check_rate_hz, args.wall_limit_s))
            if args.jsonl:
                with open(args.jsonl, "a") as fh:
                    fh.write(json.dumps(asdict(runs[path.stem][-1])) + "\n")
            bar.update()
    bar.close()
    budget = "each scene's" if args.budget_iterations is None else str(args.budget_iterations)
    print(f"wamqp bench plan: {args.seeds} seeds per scene, budget {budget} iterations "
          f"(wall guard {args.wall_limit_s:g} s), {platform.node()} ({platform.machine()}, "
          f"{os.cpu_count()} CPUs, load average {load_start:.1f} at the start, "
          f"{os.getloadavg()[0]:.1f} at the end)")
    print(f"{'scene':<20} {'success':>8} {'it_med':>6} {'it_p95':>6} {'it_max':>6} "
          f"{'wall_med':>8} {'wall_p95':>8} {'wall_max':>8} "
          f"{'wps':>4} {'length':>8} {'min_cl':>7} {'max_f':>6} {'ticks':>6} {'v_ticks':>7} "
          f"{'refused':>7}")
    summaries = {}
    for name, rs in runs.items():
        s = summarize(rs)
        summaries[name] = s
        print(f"{_counts_and_times(name, s)} "
              f"{s['waypoints_median']:4.0f} {100 * s['path_length_median_m']:6.2f}cm "
              f"{s['min_clearance_mm']:5.2f}mm {s['max_force_n']:5.2f}N "
              f"{s['ticks_median']:6.0f} {s['verify_ticks_median']:7.0f} "
              f"{s['rejected_total']:7.0f}")
        if args.check_rate_hz is not None:
            print(f"{'':<20} at {args.check_rate_hz:g} Hz: {100 * s['check_rate_success']:.0f}% "
                  f"executed, min clearance {s['check_rate_min_clearance_mm']:.2f} mm, "
                  f"max normal force {s['check_rate_max_force_n']:.2f} N")
        for r in rs:
            if not r.executed or r.executed_at_check_rate is False:
                print(f"    seed {r.seed}: {r.reason}")
    allr = [r for rs in runs.values() for r in rs]
    s = summarize(allr)
    summaries["all"] = s
    print(_counts_and_times("all", s))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"summaries": summaries, "runs": [asdict(r) for r in allr],
             "budget_iterations": args.budget_iterations,
             "wall_limit_s": args.wall_limit_s}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
