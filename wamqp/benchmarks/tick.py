"""``wamqp bench tick``: the cost of one controller tick, against the bare floor.

A moving closed loop on the quasi-static plant (default scene, default grasp): the
controller chases object goals ±``distance`` along the grasp's squeeze-free direction,
switching to the other one whenever a goal is reached (or the run stalls), and
resetting plant and controller if the grasp is lost — so the arms keep moving for the
whole run. Per tick, only :meth:`Controller.step` is timed (``time.perf_counter``
around the call); the plant step is not. In the same run, on the same configuration
and the same QP, it times:

- **floor**: ``pin.computeJointJacobians`` on the tick's ``q`` plus one warm-started
  ProxSuite dense ``update`` + ``solve`` of the QP the controller just assembled (its
  ``qp`` arrays), on a separate solver that was warm-started from the previous tick's
  QP exactly as the controller's is. No Python around it but the two bindings calls.
- **daqp**: for scale, DAQP's own binding (cold, exact active set) on the same arrays.
- **stages**: the controller's pipeline re-run stage by stage with the very functions
  :meth:`Controller._tick` calls (kinematics, geometry, maps, field, QP assembly,
  solve), on shadow objects so the controller's own warm start is untouched.

Reported: median / p99 / mean / max in µs, tick/floor ratios, the per-stage
breakdown, ProxSuite iteration counts, and how many ticks answered with the DAQP
fallback. ``--json`` prints one JSON object on stdout; a tqdm bar goes to stderr.
Timings include Python's garbage collector as it runs in the daemon.

Targets (issue 2): median ≤ 40 µs, p99 ≤ 100 µs, tick/floor ≤ 2.5 on 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import daqp
import numpy as np
import pinocchio as pin
import proxsuite
from tqdm import tqdm

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import (
    Controller,
    estimate_forces_from_efforts,
    tangential_from_equilibrium,
)
from wamqp.control.qp import GraspQP, QPData
from wamqp.control.types import Goal, RobotState, TickStatus
from wamqp.field.fields import naive_field, perturbed_field
from wamqp.field.lyapunov import goal_errors, lyapunov, lyapunov_gradient
from wamqp.model.contacts import capsule_disc_geometry, update_active
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium
from wamqp.model.grasp import active_maps, incompatibility, squeeze_metric
from wamqp.model.robot import RobotModel
from wamqp.scenarios import free_direction
from wamqp.sim.quasistatic import QuasiStaticSim

#: Issue-2 targets [µs] and the tick/floor ratio.
TARGETS = {"tick_median_us": 40.0, "tick_p99_us": 100.0, "ratio_median": 2.5}
STAGES = ("kinematics", "geometry", "maps", "field", "qp_assembly", "solve")
BACKENDS = ("numpy", "casadi")
#: (backend, solver) pairs that ``--compare`` times side by side.
CONFIGS = (("numpy", "proxqp"), ("casadi", "proxqp"), ("casadi", "daqp"))


@dataclass
class Samples:
    """Per-tick durations [s] of everything the benchmark times."""

    tick: list[float] = field(default_factory=list)
    tick_internal: list[float] = field(default_factory=list)
    floor_kin: list[float] = field(default_factory=list)
    floor_solve: list[float] = field(default_factory=list)
    floor_iters: list[int] = field(default_factory=list)
    daqp_solve: list[float] = field(default_factory=list)
    tick_iters: list[int] = field(default_factory=list)
    stages: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})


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


def make_controller(cfg: SceneConfig, robot: RobotModel, backend: str,
                    qp_solver: str = "proxqp") -> Controller:
    """The controller under test: the numpy path, or the compiled CasADi fast path.

    ``qp_solver`` (``proxqp`` | ``daqp``) picks the fast path's solver; the numpy path
    always uses ProxSuite as :class:`Controller` does.
    """
    if backend == "numpy":
        if qp_solver != "proxqp":
            raise RuntimeError("--solver daqp needs --backend casadi (the numpy tick is "
                               "ProxSuite's)")
        return Controller(cfg, robot=robot)
    if backend == "casadi":
        from wamqp.control.fast_tick import FastController  # optional dependency on gcc

        ctrl = FastController(cfg, robot=robot, qp_solver=qp_solver)
        if not ctrl.compiled:
            raise RuntimeError(f"casadi backend unavailable: {ctrl.compile_error}")
        return ctrl
    raise ValueError(f"unknown backend {backend!r} (choose from {BACKENDS})")


def shuttle_goals(cfg: SceneConfig, robot: RobotModel,
                  distance_m: float) -> tuple[Goal, Goal]:
    """Two object goals ``±distance_m`` along the free direction of the settled grasp."""
    eq = initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                             np.asarray(cfg.grasp.q_init_rad), np.asarray(cfg.object.pose_init))
    d = free_direction(cfg, robot)
    return (Goal(object_pose=eq.object_pose + distance_m * d),
            Goal(object_pose=eq.object_pose - distance_m * d))


class FloorSolver:
    """Bare ProxSuite dense solver with the controller's settings, fed its QP arrays.

    Warm-started from its own previous result, i.e. from the previous tick's QP — the
    same warm start the controller's solver gets.
    """

    def __init__(self, qp: GraspQP) -> None:
        self.qp = qp
        self.solver: proxsuite.proxqp.dense.QP | None = None

    def solve(self) -> tuple[float, int]:
        """Update + solve on the controller's current arrays; (seconds, iterations)."""
        q = self.qp
        s = self.solver
        if s is None:
            s = proxsuite.proxqp.dense.QP(q.n_var, 0, q.n_in, True)
            ref = q._solver.settings if q._solver is not None else None
            s.settings.eps_abs = ref.eps_abs if ref is not None else 1e-9
            s.settings.eps_rel = ref.eps_rel if ref is not None else 0.0
            s.settings.default_rho = ref.default_rho if ref is not None else 1e-3
            s.settings.verbose = False
            s.init(q.H, q.g, q._A_eq, q._b_eq, q.C, q.lo, q.up, q.lb, q.ub)
            s.solve()
            s.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.solver = s
        t0 = time.perf_counter()
        s.update(q.H, q.g, q._A_eq, q._b_eq, q.C, q.lo, q.up, q.lb, q.ub)
        s.solve()
        dt = time.perf_counter() - t0
        if s.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            self.solver = None  # as the controller does: rebuild rather than warm-start
        return dt, int(s.results.info.iter)

    def solve_daqp(self) -> tuple[float, int]:
        """DAQP's binding (cold, exact active set) on the same arrays; (s, iterations)."""
        q = self.qp
        bu = np.concatenate([q.ub, q.up])
        bl = np.concatenate([q.lb, q.lo])
        sense = np.zeros(bu.size, dtype=np.int32)
        t0 = time.perf_counter()
        _, _, _, info = daqp.solve(q.H, q.g, q.C, bu, bl, sense)
        return time.perf_counter() - t0, int(info["iterations"])


def time_numpy_stages(ctrl: Controller, state: RobotState, prev_active: np.ndarray | None,
                      shadow: GraspQP) -> dict[str, float] | None:
    """Re-run :meth:`Controller._tick`'s numpy pipeline stage by stage [s per stage].

    Same functions, same arguments, on the controller's configuration; the QP goes into
    ``shadow`` so the controller's solver keeps its warm start. ``None`` when the tick
    would not reach the QP (hold: no goal, at goal, rank-deficient grasp).
    """
    cfg, c = ctrl.cfg, ctrl.cfg.controller
    pc = time.perf_counter
    out: dict[str, float] = {}
    q = np.asarray(state.q_rad, dtype=float)
    pose = np.array(state.object_pose, dtype=float) if state.object_pose is not None \
        else ctrl._pose
    t0 = pc()
    kin = ctrl.robot.kinematics(q)
    t1 = pc()
    geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, ctrl.robot.radius_m, pose[:2],
                                cfg.object.radius_m)
    active = update_active(prev_active, geo.penetration_m, cfg.contacts.hysteresis_m)
    idx = np.nonzero(active)[0]
    t2 = pc()
    out["kinematics"], out["geometry"] = t1 - t0, t2 - t1
    kn, mu = cfg.contacts.normal_stiffness_n_per_m, cfg.contacts.friction_mu
    forces = np.zeros((ctrl.k, 2))
    measured = state.contact_forces_n is not None
    if measured:
        forces = np.array(state.contact_forces_n, dtype=float)
    else:
        forces[idx, 0] = kn * np.maximum(geo.penetration_m[idx], 0.0)
    fa = forces[idx]
    sliding = (fa[:, 0] > 0.0) & (np.abs(fa[:, 1]) >= 0.999 * mu * fa[:, 0])
    sliding_mu = np.zeros(ctrl.k)
    sliding_mu[idx] = mu * np.sign(fa[:, 1])
    sl = np.zeros(ctrl.k, bool)
    sl[idx] = sliding
    maps = active_maps(kin, geo, active, sl, sliding_mu, kn,
                       cfg.contacts.tangential_stiffness_n_per_m,
                       cfg.robot.joint_stiffness_nm_per_rad)
    if not measured and idx.size:
        if state.effort_nm is not None:
            forces[idx] = estimate_forces_from_efforts(
                maps, np.asarray(state.effort_nm), ctrl.wrench_ext).reshape(-1, 2)
        elif maps.full_rank:
            forces[idx, 1] = tangential_from_equilibrium(maps, forces[idx, 0], ctrl.wrench_ext)
    t3 = pc()
    out["maps"] = t3 - t2
    if not maps.full_rank or ctrl.goal is None or ctrl._weights is None:
        return None
    goal, w = ctrl.goal, ctrl._weights
    e_q, e_o = goal_errors(q, pose, goal.q_rad, goal.object_pose)
    V = lyapunov(e_q, e_o, w)
    a = lyapunov_gradient(e_q, e_o, maps.M, w)
    W = squeeze_metric(maps.F, maps.K, c.squeeze_metric_weight)
    if ctrl.field == "naive":
        fo = naive_field(a, c.gain_per_s)
    else:
        fo = perturbed_field(a, V, maps.M, W, c.gain_per_s, c.decay_per_s, c.rho_low,
                             c.rho_high, c.pinv_damping)
    t4 = pc()
    out["field"] = t4 - t3
    lower = np.maximum(-ctrl.velocity_max_rad_s, (ctrl.q_min_rad - q) / ctrl.dt_s)
    upper = np.minimum(ctrl.velocity_max_rad_s, (ctrl.q_max_rad - q) / ctrl.dt_s)
    lower = np.minimum(lower, 0.0)
    upper = np.maximum(upper, 0.0)
    data = QPData(u_rad_s=fo.u_rad_s, W=W, active_index=idx, sliding=sliding,
                  forces_n=forces[idx], F=maps.F, D=maps.J - maps.G.T @ maps.M, M=maps.M,
                  a=a, V=V, dq_lower_rad_s=lower, dq_upper_rad_s=upper)
    shadow.assemble(data)
    t5 = pc()
    out["qp_assembly"] = t5 - t4
    sol = shadow.solve()
    dq = np.clip(sol.dq_rad_s, lower, upper)
    incompatibility(dq, maps.J, maps.K, maps.F)
    t6 = pc()
    out["solve"] = t6 - t5
    return out


StageTimer = Callable[[Controller, RobotState, "np.ndarray | None", GraspQP],
                      "dict[str, float] | None"]


def run(ticks: int, backend: str = "numpy", distance_m: float = 0.025,
        stages: bool = True, progress: bool = True,
        cfg: SceneConfig | None = None, qp_solver: str = "proxqp",
        compare: bool = False) -> dict:
    """Run the benchmark and return the report (see module docstring).

    With ``compare``, every other (backend, solver) pair of :data:`CONFIGS` steps the
    same measured state in the same tick, in an order that rotates tick by tick, so all
    are timed under the same load and cache conditions (only the first drives the
    plant); their tick statistics go to ``compare_us``.
    """
    cfg = cfg if cfg is not None else load_config(default_config_path())
    plant = QuasiStaticSim(cfg)
    ctrl = make_controller(cfg, plant.robot, backend, qp_solver)
    goals = shuttle_goals(cfg, plant.robot, distance_m)
    which = 0
    ctrl.set_goal(goals[which])
    label = f"{backend}/{qp_solver}"
    runners: list[tuple[str, Controller]] = [(label, ctrl)]
    if compare:
        for b, sv in CONFIGS:
            if f"{b}/{sv}" != label:
                other = make_controller(cfg, plant.robot, b, sv)
                other.set_goal(goals[which])
                runners.append((f"{b}/{sv}", other))
    compare_ticks: dict[str, list[float]] = {name: [] for name, _ in runners}
    stage_timer: StageTimer | None = None
    if stages:
        if backend == "numpy":
            stage_timer = time_numpy_stages
        else:
            from wamqp.control.fast_tick import time_compiled_stages  # needs casadi only

            stage_timer = time_compiled_stages
    shadow = GraspQP(ctrl.n_joints, ctrl.k, ctrl.params)
    floor = FloorSolver(ctrl.qp)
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
        prev_active = None if ctrl._active is None else ctrl._active.copy()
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
            if ctrl.qp._solver is not None:
                samples.tick_iters.append(int(ctrl.qp._solver.results.info.iter))
            q = np.asarray(state.q_rad, dtype=float)
            t2 = pc()
            pin.computeJointJacobians(fmodel, fdata, q)
            t3 = pc()
            samples.floor_kin.append(t3 - t2)
            dt_solve, iters = floor.solve()
            samples.floor_solve.append(dt_solve)
            samples.floor_iters.append(iters)
            samples.daqp_solve.append(floor.solve_daqp()[0])
            if stage_timer is not None:
                st = stage_timer(ctrl, state, prev_active, shadow)
                if st is not None:
                    for name, v in st.items():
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
        "daqp_solve_us": _stats_us(samples.daqp_solve),
        "ratio_median": tick["median"] / floor["median"] if fs.size else float("nan"),
        "ratio_p99": tick["p99"] / floor["p99"] if fs.size else float("nan"),
        "stages_us": {name: _stats_us(v) for name, v in samples.stages.items() if v},
        "stages_note": ("re-run with the tick's functions on shadow objects"
                        if backend == "numpy" else "the compiled tick's own stage timings"),
        "proxsuite_iterations": _count_stats(samples.tick_iters),
        "floor_iterations": _count_stats(samples.floor_iters),
        "fallback_ticks": fallback,
        "statuses": dict(statuses),
        "solve_statuses": dict(solve_statuses),
        "goals_reached": goals_reached,
        "goal_switches": switches,
        "resets": resets,
        "fast_path_ticks": int(getattr(ctrl, "fast_ticks", 0)),
        "numpy_path_ticks": int(getattr(ctrl, "numpy_ticks", ticks)),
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
           line("  proxsuite", r["floor_solve_us"]),
           line("(daqp, same QP)", r["daqp_solve_us"]),
           f"  ratio tick/floor  median {r['ratio_median']:.2f}  p99 {r['ratio_p99']:.2f}"]
    if r["stages_us"]:
        out.append(f"  stages ({r['stages_note']}):")
        out += ["  " + line(n, s) for n, s in r["stages_us"].items()]
    it = r["proxsuite_iterations"]
    out.append(f"  proxsuite iterations median {it['median']:.0f}  p99 {it['p99']:.0f}  "
               f"max {it['max']:.0f};  DAQP fallback on {r['fallback_ticks']} ticks")
    out.append(f"  statuses {r['statuses']};  goals reached {r['goals_reached']}, "
               f"resets {r['resets']}")
    if r["backend"] != "numpy":
        out.append(f"  compiled path on {r['fast_path_ticks']} ticks, numpy path on "
                   f"{r['numpy_path_ticks']}")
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
    ap.add_argument("--solver", choices=("proxqp", "daqp"), default="proxqp",
                    help="QP solver of the casadi backend's tick (the floor is ProxSuite)")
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
    except RuntimeError as err:
        print(f"wamqp bench tick: {err}", file=sys.stderr)
        return 1
    print(json.dumps(report) if args.json else format_report(report))
    return 0
