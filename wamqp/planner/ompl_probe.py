"""Measurement: OMPL's control-based RRT with the closed-loop rollout as state propagator.

``python -m wamqp.planner.ompl_probe [--scene FILE] [--seeds N] [--budget-s T]``

How the closed loop is fitted into OMPL 2.x (Python bindings):

- state space: ``CompoundStateSpace([R² (x, y), R¹ θ, R¹ node id], weights [1, 0.1, 0])``.
  The plant state is path-dependent (servo references, tangential spring stretch,
  rolling), so it cannot be rebuilt from ``(x, y, θ)``: the id indexes a side table
  of :class:`~wamqp.model.equilibrium.Equilibrium` objects, and the zero weight keeps
  it out of OMPL's distance;
- control space: ``R³``, the absolute target object pose the controller tracks;
- propagator: look up the state's equilibrium, reset a controller there, track the
  target for ``duration`` seconds (``duration / dt`` ticks), store the result under a
  new id. OMPL calls it once per propagation step and checks validity between steps
  (``propagateWhileValid``), which is how an edge is truncated at the last valid state;
- validity: the planner's :class:`~wamqp.planner.validity.StateChecker` on the looked-up
  equilibrium (d_safe + planning margin, force window, joint limits);
- goal: the object pose within the goal's position tolerance (θ weighted by the same
  metric as the planner), ``oc.RRT`` with goal bias 0.3.

It reports success rate, solve time and propagator calls, for comparison with
:mod:`wamqp.planner.rrt` (docs/planner.md).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from wamqp.model.equilibrium import Equilibrium
from wamqp.model.robot import load_robot
from wamqp.planner.planning import start_from_robot_state
from wamqp.planner.rollout import EdgeRunner, planning_config
from wamqp.planner.scenes import Scene, load_scene, scene_paths
from wamqp.planner.validity import StateChecker


def solve_with_ompl(sc: Scene, budget_s: float, seed: int, step_s: float = 0.2,
                    max_steps: int = 10) -> dict[str, float]:
    """One OMPL control-RRT run on a scene; returns timing and outcome figures."""
    from ompl import base as ob
    from ompl import control as oc
    from ompl import util as ou

    if hasattr(ou, "setLogLevel"):
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
    if hasattr(ou, "RNG"):
        ou.RNG.setSeed(seed)
    opt = sc.options
    pcfg = planning_config(sc.cfg, opt.rate_hz)
    robot = load_robot(pcfg)
    start_eq = start_from_robot_state(pcfg, robot, None)
    grasp = start_eq.forces_n[:, 0] >= pcfg.grasp.force_min_n
    checker = StateChecker(pcfg, robot, sc.obstacles, opt.d_safe_m + opt.plan_margin_m, grasp)
    runner = EdgeRunner(pcfg, robot, checker, opt.no_progress_s)
    x0 = start_eq.object_pose
    xg = np.asarray(sc.goal.object_pose, dtype=float)
    m = opt.rrt.sample_margin_m
    lo = np.r_[np.minimum(x0[:2], xg[:2]) - m, min(x0[2], xg[2]) - 0.3]
    hi = np.r_[np.maximum(x0[:2], xg[:2]) + m, max(x0[2], xg[2]) + 0.3]

    xy_space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    for i in range(2):
        b.setLow(i, float(lo[i]))
        b.setHigh(i, float(hi[i]))
    xy_space.setBounds(b)
    th_space = ob.RealVectorStateSpace(1)
    bt = ob.RealVectorBounds(1)
    bt.setLow(float(lo[2]))
    bt.setHigh(float(hi[2]))
    th_space.setBounds(bt)
    id_space = ob.RealVectorStateSpace(1)
    bi = ob.RealVectorBounds(1)
    bi.setLow(0.0)
    bi.setHigh(1e9)
    id_space.setBounds(bi)
    # OMPL's compound distance is the weighted sum ‖Δxy‖ + 0.1 |Δθ| [m]
    space = ob.CompoundStateSpace([xy_space, th_space, id_space], [1.0, 0.1, 0.0])
    cspace = oc.RealVectorControlSpace(space, 3)
    cb = ob.RealVectorBounds(3)
    for i in range(3):
        cb.setLow(i, float(lo[i]))
        cb.setHigh(i, float(hi[i]))
    cspace.setBounds(cb)
    ss = oc.SimpleSetup(cspace)
    table: dict[int, Equilibrium] = {0: start_eq}
    calls = {"propagate": 0, "valid": 0}
    ticks_per_step = max(1, round(step_s / runner.dt_s))

    def eq_of(state: ob.State) -> Equilibrium:
        return table[round(state[2][0])]

    def valid(state: ob.State) -> bool:
        calls["valid"] += 1
        return bool(checker.check(eq_of(state)).ok)

    def propagate(state: ob.State, control: oc.Control, duration: float,
                  result: ob.State) -> None:
        calls["propagate"] += 1
        from wamqp.control.types import Goal

        target = Goal(object_pose=np.array([control[0], control[1], control[2]]),
                      tolerance_pos_m=opt.rrt.waypoint_tolerance_pos_m,
                      tolerance_theta_rad=opt.rrt.waypoint_tolerance_theta_rad)
        n = max(1, round(duration / runner.dt_s))
        res = runner.run(eq_of(state), target, n)
        end = res.end
        new_id = len(table)
        table[new_id] = end
        result[0][0] = float(end.object_pose[0])
        result[0][1] = float(end.object_pose[1])
        result[1][0] = float(end.object_pose[2])
        result[2][0] = float(new_id)

    ss.setStateValidityChecker(valid)
    ss.setStatePropagator(propagate)
    si = ss.getSpaceInformation()
    si.setPropagationStepSize(ticks_per_step * runner.dt_s)
    si.setMinMaxControlDuration(1, max_steps)
    start = space.allocState()
    goal = space.allocState()
    for s_, x_ in ((start, x0), (goal, xg)):
        s_[0][0], s_[0][1], s_[1][0], s_[2][0] = float(x_[0]), float(x_[1]), float(x_[2]), 0.0
    # goal region ‖Δxy‖ + 0.1 |Δθ| ≤ tol_pos + 0.1 tol_θ (3 mm and 0.03 rad by default)
    ss.setStartAndGoalStates(start, goal, float(sc.goal.tolerance_pos_m
                                                + 0.1 * sc.goal.tolerance_theta_rad))
    planner = oc.RRT(si)
    planner.setGoalBias(0.3)
    ss.setPlanner(planner)
    t0 = time.perf_counter()
    status = ss.solve(budget_s)
    elapsed = time.perf_counter() - t0
    exact = bool(ss.haveExactSolutionPath())
    return {"seed": seed, "exact": exact, "status": str(status), "time_s": elapsed,
            "propagate_calls": calls["propagate"], "validity_calls": calls["valid"],
            "ticks": runner.ticks, "states": len(table)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wamqp.planner.ompl_probe")
    ap.add_argument("--scene", action="append")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget-s", type=float, default=20.0)
    args = ap.parse_args(argv)
    paths = [Path(p) for p in args.scene] if args.scene else scene_paths()
    for path in paths:
        sc = load_scene(path)
        rows = [solve_with_ompl(sc, args.budget_s, seed) for seed in range(args.seeds)]
        ok = [r for r in rows if r["exact"]]
        t = np.array([r["time_s"] for r in ok]) if ok else np.array([np.nan])
        print(f"{sc.name}: OMPL oc.RRT solved {len(ok)}/{len(rows)} within {args.budget_s:g} s; "
              f"time median {np.median(t):.2f} s; propagate calls median "
              f"{np.median([r['propagate_calls'] for r in rows]):.0f}, ticks median "
              f"{np.median([r['ticks'] for r in rows]):.0f}")
        for r in rows:
            print(f"    {r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
