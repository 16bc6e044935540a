"""``wamqp bench plant``: one quasi-static plant step, against the 1 kHz budget.

A moving closed loop on the default scene: the controller chases object goals
±``--distance`` along the grasp's squeeze-free direction (the goals of ``wamqp bench
tick``), switching whenever one is reached or the run stalls, and its commands step two
plants side by side in the same loop, in an order that alternates step by step: the
compiled one (:class:`~wamqp.model.equilibrium.CompiledStaticSolver`, the default) and
the numpy one (``compiled=False``, the reference). The controller sees the compiled
plant's measurements. Only ``plant.step`` is timed (``time.perf_counter``).

Reported per plant: median / p99 / max step time [ms] beside the budget ``1/--rate``
(1 ms at 1 kHz), Newton iterations, bisected steps, and how far apart the two plants
ended (they must agree: same equations, same Newton iteration). Exit status 0 when the
compiled median is within ``--target-median-ms`` (default 0.5 ms).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from wamqp.benchmarks.tick import shuttle_goals
from wamqp.config import default_config_path, load_config
from wamqp.control.factory import make_controller
from wamqp.control.types import TickStatus
from wamqp.sim.quasistatic import QuasiStaticSim


def run(cfg_path: str, *, steps: int, rate_hz: float, distance_m: float) -> dict[str, Any]:
    """Run the benchmark; return the figures (times in ms)."""
    cfg = load_config(cfg_path)
    load_start = os.getloadavg()[0]
    fast = QuasiStaticSim(cfg)
    ref = QuasiStaticSim(cfg, robot=fast.robot, compiled=False)
    plants = {"compiled": fast, "numpy": ref}
    ctrl = make_controller(cfg, fast.robot)
    goals = shuttle_goals(cfg, fast.robot, distance_m)
    which, switches = 0, 0
    ctrl.set_goal(goals[which])
    dt = 1.0 / rate_hz
    times: dict[str, list[float]] = {name: [] for name in plants}
    iterations: dict[str, list[int]] = {name: [] for name in plants}
    order = list(plants)
    pc = time.perf_counter
    for i in range(steps):
        cmd = ctrl.step(fast.measure(i * dt, seq=i))
        if cmd.diagnostics.status in (TickStatus.AT_GOAL, TickStatus.STALLED):
            which, switches = 1 - which, switches + 1
            ctrl.set_goal(goals[which])
        for name in order[i % 2:] + order[:i % 2]:
            t0 = pc()
            eq = plants[name].step(cmd.dq_rad_s, dt)
            times[name].append(pc() - t0)
            iterations[name].append(eq.iterations)
    out: dict[str, Any] = {
        "steps": steps, "rate_hz": rate_hz, "budget_ms": 1e3 * dt, "goal_switches": switches,
        "cpu_count": os.cpu_count(), "loadavg_1min_start": load_start,
        "loadavg_1min_end": os.getloadavg()[0],
        "max_diff_q_rad": float(np.abs(fast.state.q_rad - ref.state.q_rad).max()),
        "max_diff_object": float(np.abs(fast.state.object_pose - ref.state.object_pose).max()),
        "max_diff_forces_n": float(np.abs(fast.state.forces_n - ref.state.forces_n).max()),
    }
    for name, plant in plants.items():
        t = 1e3 * np.asarray(times[name])
        out[name] = {
            "median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
            "max_ms": float(t.max()), "over_budget": int(np.count_nonzero(t > 1e3 * dt)),
            "iterations_median": float(np.median(iterations[name])),
            "unconverged_steps": plant.unconverged_steps,
        }
    solver = fast.solver
    out["compiled"]["compiled"] = bool(getattr(solver, "compiled", False))
    out["compiled"]["compile_error"] = getattr(solver, "compile_error", None)
    out["compiled"]["numpy_fallback_steps"] = getattr(solver, "numpy_steps", None)
    out["speedup_median"] = out["numpy"]["median_ms"] / out["compiled"]["median_ms"]
    return out


def _report(r: dict[str, Any]) -> str:
    lines = [f"wamqp plant step benchmark: {r['steps']} steps at dt = {r['budget_ms']:g} ms "
             f"(budget at {r['rate_hz']:g} Hz), moving closed loop, {r['goal_switches']} "
             "goal switches",
             "| plant | median ms | p99 ms | max ms | steps over budget | Newton its "
             "(median) | unconverged |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name in ("compiled", "numpy"):
        s = r[name]
        lines.append(f"| {name} | {s['median_ms']:.3f} | {s['p99_ms']:.3f} | "
                     f"{s['max_ms']:.3f} | {s['over_budget']} | {s['iterations_median']:g} "
                     f"| {s['unconverged_steps']} |")
    c = r["compiled"]
    lines += [
        f"  compiled: {c['compiled']}" + (f" ({c['compile_error']})" if c["compile_error"]
                                          else "")
        + f", steps on the numpy path {c['numpy_fallback_steps']} (the cold start "
        f"included); median speed-up {r['speedup_median']:.1f}×",
        f"  the two plants ended {r['max_diff_q_rad']:.1e} rad, {r['max_diff_object']:.1e} "
        f"(m, rad) and {r['max_diff_forces_n']:.1e} N apart",
        f"  machine: {r['cpu_count']} CPUs, load average {r['loadavg_1min_start']:.2f} → "
        f"{r['loadavg_1min_end']:.2f} (1 min)",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wamqp bench plant", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(default_config_path()))
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--rate", type=float, default=1000.0, help="step rate [Hz] (dt = 1/rate)")
    p.add_argument("--distance", type=float, default=0.025, help="goal offset [m]")
    p.add_argument("--target-median-ms", type=float, default=0.5)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    r = run(args.config, steps=args.steps, rate_hz=args.rate, distance_m=args.distance)
    r["target_median_ms"] = args.target_median_ms
    r["pass"] = bool(r["compiled"]["median_ms"] <= args.target_median_ms)
    print(json.dumps(r, indent=2) if args.json else _report(r))
    return 0 if r["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
