"""The 3-D quasi-static plant's Newton solve: iterations and time per step, old and new.

Records the joint-velocity commands of one closed loop (the controller driving the
quasi-static plant on ``config/spatial/baxter_box.toml`` toward ``--goal``), then replays
them through three plants side by side, step by step in turn: ``before``, the
contact-stiffness Newton matrix alone from the plain start (``quasi_newton=False,
predict=False``, the solver before); ``secant``, with the secant correction of the
geometric stiffness; ``after``, with the extrapolated start too (the defaults). Prints
iterations and wall time per plant step (every Newton solve of a step, bisections
included), the residual contraction per iteration, and the largest difference of the
plants' states from ``before``.

    wamqp bench statics [--goal lift:0.05] [--duration 1.0]

``--plan SCENE --seeds N`` instead runs ``wamqp bench plan`` on ``SCENE`` twice, every
spatial solver as before (``quasi_newton = predict = False``), then as now.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from wamqp.config import load_config
    from wamqp.control.controller import Controller
    from wamqp.experiments.spatial import make_goal, scene_path
    from wamqp.model.robot import load_robot
    from wamqp.sim.quasistatic import QuasiStaticSim
    from wamqp.sim.rollout import rollout

    ap = argparse.ArgumentParser(prog="wamqp bench statics")
    ap.add_argument("--goal", default="lift:0.05",
                    help="spatial goal of the closed loop the plant runs (default lift:0.05, "
                         "a 5 cm lift)")
    ap.add_argument("--duration", type=float, default=1.0, help="simulated time [s]")
    ap.add_argument("--plan", metavar="SCENE", help="plan bench on SCENE, before and after")
    ap.add_argument("--seeds", type=int, default=5,
                    help="planner seeds of --plan (default 5)")
    args = ap.parse_args(argv)
    if args.plan:
        return plan_before_after(args.plan, args.seeds)
    cfg = load_config(scene_path())
    robot = load_robot(cfg, spatial=True)
    goal = make_goal(cfg, args.goal, robot)

    # one closed loop, its commands recorded
    sim = QuasiStaticSim(cfg, robot)
    commands: list[tuple[np.ndarray, float]] = []
    step = sim.step

    def recording(dq, dt_s):
        commands.append((np.array(dq, dtype=float), dt_s))
        return step(dq, dt_s)

    sim.step = recording  # type: ignore[method-assign]
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(goal)
    rollout(ctrl, sim, args.duration)

    # the replay: two plants, the same commands, alternating step by step
    plants = {k: QuasiStaticSim(cfg, robot) for k in ("before", "secant", "after")}
    for name, qn, predict in (("before", False, False), ("secant", True, False)):
        plants[name].solver.quasi_newton = qn
        plants[name].solver.predict = predict
    stats = {k: {"it": [], "t": [], "rates": []} for k in plants}
    for name, plant in plants.items():
        solve = plant.solver.solve
        log = stats[name]

        def counting(*a, _solve=solve, _log=log, **kw):
            eq = _solve(*a, **kw)
            _log["count"] = _log.get("count", 0) + eq.iterations
            if eq.history is not None and len(eq.history) > 2:
                h = np.asarray(eq.history)
                h = h[h > 0.0]
                if h.size > 2:
                    _log["rates"].append(float(np.exp(np.mean(np.diff(np.log(h))))))
            return eq

        plant.solver.solve = counting  # type: ignore[method-assign]
        plant.reset()
    dev = 0.0
    for dq, dt_s in commands:
        for name, plant in plants.items():
            log = stats[name]
            log["count"] = 0
            t0 = time.perf_counter()
            plant.step(dq, dt_s)
            log["t"].append(time.perf_counter() - t0)
            log["it"].append(log["count"])
        a = plants["before"].state
        for b in (plants["secant"].state, plants["after"].state):
            dev = max(dev, float(np.abs(a.q_rad - b.q_rad).max()),
                      float(np.abs(a.position_m - b.position_m).max()))
    print(f"goal {args.goal}, {len(commands)} plant steps of "
          f"{commands[0][1] * 1e3:.0f} ms, load {os.getloadavg()[0]:.2f} "
          f"(1 min), {os.cpu_count()} cores")
    print("plant   iterations/step (mean, median, max)   time/step ms (mean, median, p99)"
          "   contraction/iteration (median)   unconverged")
    for name, log in stats.items():
        it, t = np.asarray(log["it"]), 1e3 * np.asarray(log["t"])
        print(f"{name:7s} {it.mean():6.2f} {np.median(it):5.0f} {it.max():5d}"
              f"            {t.mean():6.2f} {np.median(t):6.2f} {np.percentile(t, 99):7.2f}"
              f"          {np.median(log['rates']):.3f}"
              f"                      {plants[name].unconverged_steps}")
    print(f"largest state difference from before (q [rad], p [m]): {dev:.2e}")
    return 0


def plan_before_after(scene: str, seeds: int) -> int:
    """``wamqp bench plan`` on ``scene``: the solver before, then the current one."""
    from wamqp.benchmarks.plan import main as bench_plan
    from wamqp.model.spatial_statics import SpatialStaticSolver

    init = SpatialStaticSolver.__init__

    def before(self, *a, **kw):
        init(self, *a, **kw)
        self.quasi_newton = self.predict = False

    for name in ("before", "after"):
        SpatialStaticSolver.__init__ = before if name == "before" else init
        print(f"--- {name}")
        t0 = time.perf_counter()
        bench_plan(["--scene", scene, "--seeds", str(seeds)])
        print(f"{name}: {time.perf_counter() - t0:.1f} s wall, load "
              f"{os.getloadavg()[0]:.2f}")
    SpatialStaticSolver.__init__ = init
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
