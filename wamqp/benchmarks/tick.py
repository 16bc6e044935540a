"""``wamqp bench tick``: the cost of one controller tick, against the bare floor.

A moving closed loop on the quasi-static plant (default scene, default grasp): the
controller chases object goals ±``distance`` along the grasp's squeeze-free direction,
switching to the other one whenever a goal is reached (or the run stalls), and
resetting plant and controller if the grasp is lost — so the arms keep moving for the
whole run. Per tick, only :meth:`Controller.step` is timed (``time.perf_counter``
around the call); the plant step is not. In the same run, on the same configuration
and the same QP, it times:

- **floor**: ``pin.computeJointJacobians`` on the tick's ``q`` plus one warm-started
  update + solve of the QP the controller just assembled, with the controller's own
  primary solver (:meth:`GraspQP.solve_daqp` or :meth:`GraspQP.solve_proxqp`) on a
  copy of its arrays, warm-started from the previous tick's QP exactly as the
  controller's is. The other solver is timed the same way, for scale.
- **stages**: the durations the tick itself records as it runs
  (``Controller.last_stage_times``: kinematics, geometry, maps, field, QP assembly,
  solve, post for the numpy tick; input, compiled map, glue, solve, post for the
  compiled one).

Reported: median / p99 / mean / max in µs, tick/floor ratios, the per-stage
breakdown, ProxSuite iteration counts, and how many ticks answered with the DAQP
fallback. ``--json`` prints one JSON object on stdout; a tqdm bar goes to stderr.
Timings include Python's garbage collector as it runs in the daemon.

Targets (issue 2): median ≤ 40 µs, p99 ≤ 100 µs, tick/floor ≤ 2.5 on 2 cores.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import sys
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
import proxsuite
from tqdm import tqdm

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.control.factory import make_controller
from wamqp.control.qp import QP_SOLVERS, GraspQP
from wamqp.control.types import Goal, TickStatus
from wamqp.exceptions import ConfigError, SolverError
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium
from wamqp.model.robot import RobotModel
from wamqp.scenarios import free_direction
from wamqp.sim.quasistatic import QuasiStaticSim

#: Issue-2 targets [µs] and the tick/floor ratio.
TARGETS = {"tick_median_us": 40.0, "tick_p99_us": 100.0, "ratio_median": 2.5}
BACKENDS = ("numpy", "casadi", "auto")
#: (backend, solver) pairs that ``--compare`` times side by side.
CONFIGS = (("numpy", "daqp"), ("numpy", "proxqp"), ("casadi", "daqp"), ("casadi", "proxqp"))


@dataclass
class Samples:
    """Per-tick durations [s] of everything the benchmark times."""

    tick: list[float] = field(default_factory=list)
    tick_internal: list[float] = field(default_factory=list)
    floor_kin: list[float] = field(default_factory=list)
    floor_solve: list[float] = field(default_factory=list)
    floor_iters: list[int] = field(default_factory=list)
    other_solve: list[float] = field(default_factory=list)
    tick_iters: list[int] = field(default_factory=list)
    stages: dict[str, list[float]] = field(default_factory=dict)


def _stats_us(values: list[float] | np.ndarray) -> dict[str, float]:
    """median / p99 / mean / max of durations in seconds, as µs (NaN when empty)."""
    a = np.asarray(values, dtype=float) * 1e6
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "mean": float("nan"),
                "max": float("nan"), "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()), "max": float(a.max()), "n": int(a.size)}


def _count_stats(values: list[int]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "mean": float("nan"),
                "max": float("nan")}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean()), "max": float(a.max())}


def shuttle_goals(cfg: SceneConfig, robot: RobotModel,
                  distance_m: float) -> tuple[Goal, Goal]:
    """Two object goals ``±distance_m`` along the free direction of the settled grasp."""
    eq = initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                             np.asarray(cfg.grasp.q_init_rad), np.asarray(cfg.object.pose_init))
    d = free_direction(cfg, robot)
    return (Goal(object_pose=eq.object_pose + distance_m * d),
            Goal(object_pose=eq.object_pose - distance_m * d))


class FloorSolver:
    """A copy of the controller's QP, re-solved on its arrays with a bare solver call.

    Warm-started from its own previous result, i.e. from the previous tick's QP — the
    same warm start the controller's solver gets.
    """

    def __init__(self, qp: GraspQP, solver: str) -> None:
        self.qp = qp
        self.solver = solver
        self.copy = copy.deepcopy(qp)  # own arrays, cold solver workspaces

    def solve(self) -> tuple[float, int]:
        """Update + solve on the controller's current arrays; (seconds, iterations)."""
        src, dst = self.qp, self.copy
        for name in ("H", "g", "C", "lo", "up", "lb", "ub"):
            getattr(dst, name)[...] = getattr(src, name)
        t0 = time.perf_counter()
        try:
            sol = dst.solve_daqp() if self.solver == "daqp" else dst.solve_proxqp()
        except SolverError:
            return time.perf_counter() - t0, -1
        return time.perf_counter() - t0, sol.iterations


def run(ticks: int, backend: str = "numpy", distance_m: float = 0.025,
        stages: bool = True, progress: bool = True,
        cfg: SceneConfig | None = None, qp_solver: str = "daqp",
        compare: bool = False) -> dict:
    """Run the benchmark and return the report (see module docstring).

    With ``compare``, every other (backend, solver) pair of :data:`CONFIGS` steps the
    same measured state in the same tick, in an order that rotates tick by tick, so all
    are timed under the same load and cache conditions (only the first drives the
    plant); their tick statistics go to ``compare_us``.
    """
    cfg = cfg if cfg is not None else load_config(default_config_path())
    plant = QuasiStaticSim(cfg)
    ctrl = make_controller(cfg, plant.robot, backend=backend, qp_solver=qp_solver)
    goals = shuttle_goals(cfg, plant.robot, distance_m)
    which = 0
    ctrl.set_goal(goals[which])
    label = f"{backend}/{qp_solver}"
    runners: list[tuple[str, Controller]] = [(label, ctrl)]
    if compare:
        for b, sv in CONFIGS:
            if f"{b}/{sv}" != label:
                other = make_controller(cfg, plant.robot, backend=b, qp_solver=sv)
                other.set_goal(goals[which])
                runners.append((f"{b}/{sv}", other))
    compare_ticks: dict[str, list[float]] = {name: [] for name, _ in runners}
    floor = FloorSolver(ctrl.qp, qp_solver)
    other_solver = FloorSolver(ctrl.qp, "proxqp" if qp_solver == "daqp" else "daqp")
    fdata = plant.robot.model.createData()
    fmodel = plant.robot.model
    samples = Samples()
    statuses: Counter[str] = Counter()
    solve_statuses: Counter[str] = Counter()
    fallback = 0
    goals_reached = 0
    switches = 0
    resets = 0
    dt = ctrl.dt_s
    t = 0.0
    pc = time.perf_counter
    for i in tqdm(range(ticks), desc=f"bench tick ({backend})", unit="tick", file=sys.stderr,
                  disable=not progress, mininterval=0.5):
        state = plant.measure(t, seq=i)
        ctrl.last_stage_times = {}
        r = i % len(runners)
        for name, c in runners[r:] + runners[:r]:
            ta = pc()
            out = c.step(state)
            tb = pc()
            compare_ticks[name].append(tb - ta)
            if c is ctrl:
                cmd, t0, t1 = out, ta, tb
        d = cmd.diagnostics
        samples.tick.append(t1 - t0)
        samples.tick_internal.append(d.tick_time_s)
        statuses[d.status.value] += 1
        if d.solve_status:
            solve_statuses[d.solve_status] += 1
        if "fallback" in d.solve_status:
            fallback += 1
        solved = d.status in (TickStatus.OK, TickStatus.STALLED) and bool(d.solve_status)
        if solved:
            samples.tick_iters.append(d.solve_iterations)
            q = np.asarray(state.q_rad, dtype=float)
            t2 = pc()
            pin.computeJointJacobians(fmodel, fdata, q)
            t3 = pc()
            samples.floor_kin.append(t3 - t2)
            dt_solve, iters = floor.solve()
            samples.floor_solve.append(dt_solve)
            samples.floor_iters.append(iters)
            samples.other_solve.append(other_solver.solve()[0])
            if stages:
                for name, v in ctrl.last_stage_times.items():
                    samples.stages.setdefault(name, []).append(v)
        # keep moving: next goal on arrival or stall; start over if the grasp is lost
        if d.status in (TickStatus.AT_GOAL, TickStatus.STALLED, TickStatus.NO_GOAL):
            goals_reached += d.status == TickStatus.AT_GOAL
            switches += 1
            which ^= 1
            for _, c in runners:
                c.set_goal(goals[which])
        elif d.status in (TickStatus.GRASP_RANK, TickStatus.SOLVER_FAILURE,
                          TickStatus.BAD_INPUT):
            resets += 1
            plant.reset()
            for _, c in runners:
                c.reset()
                c.set_goal(goals[which])
            t = 0.0
            continue
        plant.step(cmd.dq_rad_s, dt)
        t += dt

    tick = _stats_us(samples.tick)
    fk = np.asarray(samples.floor_kin)
    fs = np.asarray(samples.floor_solve)
    floor_total = fk + fs
    floor = _stats_us(floor_total)
    report: dict = {
        "benchmark": "tick",
        "backend": backend,
        "qp_solver": qp_solver,
        "ticks": ticks,
        "solved_ticks": int(fs.size),
        "tick_us": tick,
        "tick_internal_us": _stats_us(samples.tick_internal),
        "floor_us": floor,
        "floor_kinematics_us": _stats_us(fk),
        "floor_solve_us": _stats_us(fs),
        "other_solver": other_solver.solver,
        "other_solver_solve_us": _stats_us(samples.other_solve),
        "ratio_median": tick["median"] / floor["median"] if fs.size else float("nan"),
        "ratio_p99": tick["p99"] / floor["p99"] if fs.size else float("nan"),
        "stages_us": {name: _stats_us(v) for name, v in samples.stages.items() if v},
        "stages_note": "the tick's own stage timings",
        "solver_iterations": _count_stats(samples.tick_iters),
        "floor_iterations": _count_stats(samples.floor_iters),
        "fallback_ticks": fallback,
        "statuses": dict(statuses),
        "solve_statuses": dict(solve_statuses),
        "goals_reached": goals_reached,
        "goal_switches": switches,
        "resets": resets,
        "compiled": bool(ctrl.compiled),
        "compare_us": ({name: _stats_us(v) for name, v in compare_ticks.items()}
                       if compare else {}),
        "targets": TARGETS,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(), "pinocchio": pin.__version__,
                    "loadavg_1min": os.getloadavg()[0],
                    "proxsuite": getattr(proxsuite, "__version__", "?")},
    }
    report["meets_targets"] = bool(
        tick["median"] <= TARGETS["tick_median_us"] and tick["p99"] <= TARGETS["tick_p99_us"]
        and report["ratio_median"] <= TARGETS["ratio_median"])
    return report


def format_report(r: dict) -> str:
    """Human-readable summary of :func:`run`'s report."""
    def line(name: str, s: dict) -> str:
        return (f"  {name:<16} median {s['median']:9.1f}  p99 {s['p99']:9.1f}  "
                f"mean {s['mean']:9.1f}  max {s['max']:9.1f} µs")

    out = [f"tick benchmark — backend {r['backend']}, solver {r['qp_solver']}, "
           f"{r['ticks']} ticks "
           f"({r['solved_ticks']} solved), {r['machine']['cpus']} CPUs",
           line("tick", r["tick_us"]),
           line("floor", r["floor_us"]),
           line("  pin kinematics", r["floor_kinematics_us"]),
           line(f"  {r['qp_solver']}", r["floor_solve_us"]),
           line(f"({r['other_solver']}, same QP)", r["other_solver_solve_us"]),
           f"  ratio tick/floor  median {r['ratio_median']:.2f}  p99 {r['ratio_p99']:.2f}"]
    if r["stages_us"]:
        out.append(f"  stages ({r['stages_note']}):")
        out += ["  " + line(n, s) for n, s in r["stages_us"].items()]
    it = r["solver_iterations"]
    out.append(f"  {r['qp_solver']} iterations median {it['median']:.0f}  p99 {it['p99']:.0f}"
               f"  max {it['max']:.0f};  fallback solver on {r['fallback_ticks']} ticks")
    out.append(f"  statuses {r['statuses']};  goals reached {r['goals_reached']}, "
               f"resets {r['resets']}")
    out.append(f"  tick graph evaluated as {'generated C' if r['compiled'] else 'CasADi'}")
    if r.get("compare_us"):
        out.append("  same states, same ticks, rotating order:")
        out += ["  " + line(n, s) for n, s in r["compare_us"].items()]
    tg = r["targets"]
    out.append(f"  targets: median ≤ {tg['tick_median_us']:.0f} µs, p99 ≤ "
               f"{tg['tick_p99_us']:.0f} µs, ratio ≤ {tg['ratio_median']}: "
               f"{'met' if r['meets_targets'] else 'NOT met'}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """CLI entry (``wamqp bench tick``, ``tools/bench_tick.py``); returns the exit code."""
    ap = argparse.ArgumentParser(prog="wamqp bench tick", description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=5000, help="controller ticks (≥ 1)")
    ap.add_argument("--backend", choices=BACKENDS, default="numpy",
                    help="numpy path or the compiled CasADi fast path")
    ap.add_argument("--solver", choices=QP_SOLVERS, default="daqp",
                    help="QP solver tried first (the floor uses the same one)")
    ap.add_argument("--distance", type=float, default=0.025,
                    help="object goal distance along the free direction [m]")
    ap.add_argument("--no-stages", action="store_true", help="skip the per-stage breakdown")
    ap.add_argument("--compare", action="store_true",
                    help="also time every other backend/solver on the same states")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.ticks < 1:
        ap.error("--ticks must be ≥ 1")
    try:
        report = run(args.ticks, args.backend, args.distance, stages=not args.no_stages,
                     progress=not args.no_progress, qp_solver=args.solver,
                     compare=args.compare)
    except (RuntimeError, ConfigError) as err:
        print(f"wamqp bench tick: {err}", file=sys.stderr)
        return 1
    print(json.dumps(report) if args.json else format_report(report))
    return 0
