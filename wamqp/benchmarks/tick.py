"""``wamqp bench tick``: the cost of one controller tick, against the floor and Pink.

A moving closed loop on the quasi-static plant (default scene, default grasp): the
controller chases object goals ±``distance`` along the grasp's squeeze-free direction,
switching to the other one whenever a goal is reached (or the run stalls), and
resetting plant and controller if the grasp is lost — so the arms keep moving for the
whole run. ``--config`` takes another scene; a spatial one (``dimension = 3``, e.g.
``config/spatial/baxter_box.toml``) runs on the 3-D statics
(:class:`SpatialBenchPlant`), its goals ±``distance`` (default 1 cm) along world z.
The controller is the daemon's (``make_controller(cfg)``: the config's
``controller.backend`` and ``controller.qp_solver``) unless ``--backend``/``--solver``
say otherwise. Per tick, only :meth:`Controller.step` is timed (``time.perf_counter``
around the call); the plant step is not. In the same run, on the same states, it times:

- **floor**: ``pin.computeJointJacobians`` on a tick's ``q`` plus one warm-started
  solve of the QP the controller formed from it, through DAQP's Python binding
  (:meth:`GraspQP.solve_daqp` on a copy of its arrays, warm-started from the QP before).
  It is one more job of the shuffled tick: it solves the previous tick's QP (copied
  untimed when that tick ended), so it can run anywhere in the order. Run last, as it
  used to be, it always followed Pink's Pinocchio and DAQP calls and the copy of its
  arrays, i.e. it ran warm; that placement is still timed, as ``floor_fixed_order``,
  with ProxSuite the same way for scale.
- **kinds** (``--kinds``, on by default): the same controller fed the same state as
  *sensed* (measured forces), *efforts* (joint efforts, no forces), *blind* (neither:
  the compliance model) and *sliding* (measured forces with one contact on its
  friction-cone edge), each with its own controller so each keeps its own memory;
  the order of everything timed in a tick is shuffled tick by tick. Reported as
  medians and the ratio to *sensed*.
- **Pink** (``--compare-pink``, needs the ``bench`` extra): one ``pink.solve_ik`` step
  on the same URDF and the same ``q`` — a ``FrameTask`` per contact link (targets: the
  links' placements at the initial grasp), a ``PostureTask`` (the initial grasp), the
  configuration and velocity limits, qpsolvers' ``daqp`` — timed as
  ``Configuration.update(q)`` + ``solve_ik``.
- **stages**: the durations the tick records (``Controller.last_stage_times``: Python
  input, the native call, Python output).

Reported: median / p99 / mean / max in µs; tick/floor; Pink/tick; p99/median; the
per-kind ratios; ``--json`` prints one JSON object on stdout; a tqdm bar goes to
stderr. Timings include Python's garbage collector as it runs in the daemon.

Targets (issue 9): median tick ≤ 1.0× floor, ≥ 10× faster than Pink, p99 ≤ 3× median,
each kind within 1.3× of the sensed tick's median; a spatial scene (issue 11, Baxter):
≥ 5× faster than Pink (:func:`targets_for`).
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
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin
import proxsuite
from tqdm import tqdm

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import BACKENDS, Controller
from wamqp.control.factory import make_controller
from wamqp.control.qp import QP_SOLVERS, GraspQP
from wamqp.control.types import Goal, RobotState, TickStatus
from wamqp.exceptions import SolverError, WamqpError
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium
from wamqp.model.robot import RobotModel, load_robot
from wamqp.scenarios import free_direction
from wamqp.sim.quasistatic import QuasiStaticSim

#: Issue-9 targets: tick/floor (median), Pink/tick (median), tick p99/median, kind/sensed.
TARGETS = {"ratio_median": 1.0, "pink_speedup": 10.0, "p99_over_median": 3.0,
           "kind_ratio": 1.3}
#: Issue 11's Pink target for a spatial scene (Baxter, 14 joints): ≥ 5× (10× in the plane).
SPATIAL_PINK_SPEEDUP = 5.0


def targets_for(dimension: int) -> dict[str, float]:
    """The targets of a scene: issue 9's, with issue 11's Pink speed-up in 3-D."""
    return TARGETS if dimension == 2 else {**TARGETS, "pink_speedup": SPATIAL_PINK_SPEEDUP}
#: (backend, solver) pairs that ``--compare`` times side by side.
CONFIGS = (("interpreted", "daqp"), ("interpreted", "proxqp"), ("compiled", "daqp"),
           ("compiled", "proxqp"))
#: The tick kinds timed by ``--kinds`` (see the module docstring).
KINDS = ("sensed", "efforts", "blind", "sliding")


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


class SpatialBenchPlant:
    """The 3-D statics (:class:`~wamqp.model.spatial_statics.SpatialStaticSolver`) as the
    benchmark's plant of a spatial scene, as the quasi-static simulator is in the plane:
    the command integrates the servo references, each step solves the equilibrium
    there; it measures ``q``, ``q̇`` (the step's difference), the servo torques
    ``K_θ (q_ref − q)``, the object pose and the contact forces, without noise."""

    def __init__(self, cfg: SceneConfig) -> None:
        from wamqp.model.spatial_grasp import nominal_pose, object_geometry
        from wamqp.model.spatial_statics import (
            SpatialStaticSolver,
            initial_equilibrium,
            spatial_contact_law,
        )

        self.robot = load_robot(cfg, spatial=True)
        law = spatial_contact_law(cfg)
        self.solver = SpatialStaticSolver(self.robot, object_geometry(cfg, self.robot), law)
        self._kth = np.broadcast_to(np.asarray(law.joint_stiffness_nm_per_rad, float),
                                    (self.robot.n_joints,))
        self._initial = initial_equilibrium(self.solver, np.asarray(cfg.grasp.q_init_rad),
                                            *nominal_pose(cfg))
        self.reset()

    def reset(self) -> None:
        """Back to the initial grasp's equilibrium, at rest."""
        self.eq = self._initial
        self._dq = np.zeros(self.robot.n_joints)

    def pose(self) -> np.ndarray:
        """``(x, y, z, qx, qy, qz, qw)`` of the object."""
        return np.concatenate([self.eq.position_m, pin.Quaternion(self.eq.rotation).coeffs()])

    def shuttle_goals(self, distance_m: float) -> tuple[Goal, Goal]:
        """The initial pose ``±distance_m`` along world z, same orientation."""
        pose = self.pose()
        up = np.array([0.0, 0.0, distance_m, 0.0, 0.0, 0.0, 0.0])
        return Goal(object_pose=pose + up), Goal(object_pose=pose - up)

    def measure(self, stamp_s: float, seq: int = 0) -> RobotState:
        eq = self.eq
        return RobotState(stamp_s=stamp_s, q_rad=eq.q_rad.copy(), dq_rad_s=self._dq.copy(),
                          effort_nm=self._kth * (eq.q_ref_rad - eq.q_rad),
                          object_pose=self.pose(), contact_forces_n=eq.forces_n.copy(),
                          seq=seq)

    def step(self, dq_cmd_rad_s: np.ndarray, dt_s: float) -> None:
        prev, robot = self.eq, self.robot
        q_ref = np.clip(prev.q_ref_rad + dt_s * dq_cmd_rad_s, robot.q_min_rad, robot.q_max_rad)
        self.eq = self.solver.solve(q_ref, prev, q0=prev.q_rad + dt_s * dq_cmd_rad_s,
                                    position0=prev.position_m, rotation0=prev.rotation,
                                    check=False)
        self._dq = (self.eq.q_rad - prev.q_rad) / dt_s


def kind_state(state: RobotState, kind: str, friction_mu: float) -> RobotState:
    """``state`` as a bridge of the given kind would send it (see the module docstring)."""
    if kind == "sensed":
        return state
    if kind == "sliding":
        forces = np.array(state.contact_forces_n, dtype=float)
        i = int(np.argmax(forces[:, 0]))
        forces[i, 1] = friction_mu * forces[i, 0]  # on the cone's edge: sliding
        return replace(state, contact_forces_n=forces)
    return replace(state, contact_forces_n=None,
                   effort_nm=state.effort_nm if kind == "efforts" else None)


class PinkStep:
    """One Pink differential-IK step on the same URDF, with a comparable task set.

    A ``FrameTask`` per contact link (target: its placement at ``q_ref``), a
    ``PostureTask`` (target ``q_ref``), configuration and velocity limits; solved with
    qpsolvers' ``daqp``. :meth:`step` times ``Configuration.update`` + ``solve_ik``.
    """

    def __init__(self, robot: RobotModel, q_ref: np.ndarray, dt_s: float) -> None:
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        self._pink = pink
        self.dt_s = dt_s
        model = robot.model
        self.configuration = pink.Configuration(model, model.createData(), q_ref)
        self.tasks = []
        for link in robot.link_names:
            task = FrameTask(link, position_cost=1.0, orientation_cost=0.1)
            task.set_target_from_configuration(self.configuration)
            self.tasks.append(task)
        posture = PostureTask(cost=1e-3)
        posture.set_target(q_ref)
        self.tasks.append(posture)
        self.limits = [ConfigurationLimit(model), VelocityLimit(model)]

    def step(self, q_rad: np.ndarray) -> float:
        """Seconds for one update + solve at ``q_rad``."""
        t0 = time.perf_counter()
        self.configuration.update(q_rad)
        v = self._pink.solve_ik(self.configuration, self.tasks, self.dt_s, solver="daqp",
                                limits=self.limits, safety_break=False)
        t1 = time.perf_counter()
        if not np.all(np.isfinite(v)):
            raise RuntimeError("Pink returned a non-finite velocity")
        return t1 - t0


class FloorSolver:
    """A copy of the controller's QP, re-solved on its arrays with a bare solver call.

    Warm-started from its own previous result, i.e. from the QP loaded before — the
    same warm start the controller's solver gets.
    """

    def __init__(self, qp: GraspQP, solver: str) -> None:
        self.qp = qp
        self.solver = solver
        self.copy = copy.deepcopy(qp)  # own arrays, cold solver workspaces

    def load(self) -> None:
        """Copy the controller's current QP arrays (untimed)."""
        src, dst = self.qp, self.copy
        for name in ("H", "g", "C", "lo", "up", "lb", "ub"):
            getattr(dst, name)[...] = getattr(src, name)

    def solve(self) -> tuple[float, int]:
        """Update + solve on the loaded arrays; (seconds, iterations)."""
        dst = self.copy
        t0 = time.perf_counter()
        try:
            sol = dst.solve_daqp() if self.solver == "daqp" else dst.solve_proxqp()
        except SolverError:
            return time.perf_counter() - t0, -1
        return time.perf_counter() - t0, sol.iterations


def run(ticks: int, backend: str | None = None, distance_m: float | None = None,
        stages: bool = True, progress: bool = True,
        cfg: SceneConfig | None = None, qp_solver: str | None = None,
        compare: bool = False, kinds: bool = True, compare_pink: bool = False) -> dict:
    """Run the benchmark and return the report (see module docstring).

    ``backend``/``qp_solver`` ``None``: the config's (the daemon's controller);
    ``distance_m`` ``None``: 2.5 cm in the plane, 1 cm in a spatial scene. With
    ``compare``, every (backend, solver) pair of :data:`CONFIGS` steps the same
    measured state in the same tick; with ``kinds``, a controller per tick kind does;
    with ``compare_pink``, a Pink step does. The order is shuffled tick by tick, so all
    are timed under the same load and cache conditions; only the first drives the plant.
    """
    cfg = cfg if cfg is not None else load_config(default_config_path())
    plant: QuasiStaticSim | SpatialBenchPlant
    if cfg.dimension == 3:
        plant = SpatialBenchPlant(cfg)
        goals = plant.shuttle_goals(0.01 if distance_m is None else distance_m)
    else:
        plant = QuasiStaticSim(cfg)
        goals = shuttle_goals(cfg, plant.robot, 0.025 if distance_m is None else distance_m)
    robot = plant.robot
    ctrl = make_controller(cfg, robot, backend=backend, qp_solver=qp_solver)
    backend, qp_solver = ctrl.backend, ctrl.qp_solver
    which = 0
    label = f"{backend}/{qp_solver}"
    mu = cfg.contacts.friction_mu
    # (name, controller, kind): the first drives the plant
    runners: list[tuple[str, Controller, str]] = [(label, ctrl, "sensed")]
    if kinds:
        runners += [(f"kind:{k}", make_controller(cfg, robot, backend=backend,
                                                  qp_solver=qp_solver), k)
                    for k in KINDS if k != "sensed"]
    if compare:
        runners += [(f"{b}/{sv}", make_controller(cfg, robot, backend=b, qp_solver=sv),
                     "sensed") for b, sv in CONFIGS if f"{b}/{sv}" != label]
    for _, c, _ in runners:
        c.set_goal(goals[which])
    pink = PinkStep(robot, np.asarray(cfg.grasp.q_init_rad, dtype=float), ctrl.dt_s) \
        if compare_pink else None
    timed: dict[str, list[float]] = {name: [] for name, _, _ in runners}
    kind_status: dict[str, Counter[str]] = {k: Counter() for k in KINDS}
    pink_times: list[float] = []
    floor = FloorSolver(ctrl.qp, "daqp")
    fixed_floor = FloorSolver(ctrl.qp, "daqp")
    other_solver = FloorSolver(ctrl.qp, "proxqp")
    floor_q: np.ndarray | None = None  # q of the QP loaded into ``floor``, not yet timed
    fixed_kin: list[float] = []
    fixed_solve: list[float] = []
    fdata = robot.model.createData()
    fmodel = robot.model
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
    pink_job = len(runners) if pink is not None else -1
    floor_job = len(runners) + (pink is not None)
    n_jobs = floor_job + 1
    order_rng = np.random.default_rng(0)
    for i in tqdm(range(ticks), desc=f"bench tick ({label})", unit="tick", file=sys.stderr,
                  disable=not progress, mininterval=0.5):
        state = plant.measure(t, seq=i)
        ctrl.last_stage_times = {}
        # a fresh random order each tick: no job always follows the same one (a cyclic
        # rotation put the sensed tick right after Pink's cache-flushing step 4 ticks in 5)
        for j in order_rng.permutation(n_jobs).tolist():
            if j == floor_job:
                if floor_q is not None:
                    t2 = pc()
                    pin.computeJointJacobians(fmodel, fdata, floor_q)
                    t3 = pc()
                    samples.floor_kin.append(t3 - t2)
                    dt_solve, iters = floor.solve()
                    samples.floor_solve.append(dt_solve)
                    samples.floor_iters.append(iters)
                    floor_q = None
                continue
            if j == pink_job:
                assert pink is not None
                pink_times.append(pink.step(np.asarray(state.q_rad, dtype=float)))
                continue
            name, c, kind = runners[j]
            st = kind_state(state, kind, mu)
            ta = pc()
            out = c.step(st)
            tb = pc()
            timed[name].append(tb - ta)
            if name.startswith("kind:") or c is ctrl:
                kind_status[kind][out.diagnostics.status.value] += 1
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
            floor.load()  # timed in the next tick's shuffled order
            floor_q = q.copy()
            t2 = pc()
            pin.computeJointJacobians(fmodel, fdata, q)
            t3 = pc()
            fixed_kin.append(t3 - t2)
            fixed_floor.load()
            fixed_solve.append(fixed_floor.solve()[0])
            other_solver.load()
            samples.other_solve.append(other_solver.solve()[0])
            if stages:
                for name, v in ctrl.last_stage_times.items():
                    samples.stages.setdefault(name, []).append(v)
        # keep moving: next goal on arrival or stall; start over if the grasp is lost
        if d.status in (TickStatus.AT_GOAL, TickStatus.STALLED, TickStatus.NO_GOAL):
            goals_reached += d.status == TickStatus.AT_GOAL
            switches += 1
            which ^= 1
            for _, c, _ in runners:
                c.set_goal(goals[which])
        elif d.status in (TickStatus.GRASP_RANK, TickStatus.SOLVER_FAILURE,
                          TickStatus.BAD_INPUT):
            resets += 1
            plant.reset()
            for _, c, _ in runners:
                c.reset()
                c.set_goal(goals[which])
            t = 0.0
            continue
        plant.step(cmd.dq_rad_s, dt)
        t += dt

    tick = _stats_us(samples.tick)
    fk = np.asarray(samples.floor_kin)
    fs = np.asarray(samples.floor_solve)
    floor_stats = _stats_us(fk + fs)
    kind_us = {"sensed": tick} | {k: _stats_us(timed[f"kind:{k}"]) for k in KINDS
                                  if kinds and k != "sensed"}
    pink_us = _stats_us(pink_times) if pink is not None else {}
    report: dict = {
        "benchmark": "tick",
        "scene": {"robot": cfg.robot.name, "dimension": cfg.dimension,
                  "joints": robot.n_joints, "candidates": robot.n_capsules},
        "backend": backend,
        "qp_solver": qp_solver,
        "compiled": bool(ctrl.compiled),
        "ticks": ticks,
        "solved_ticks": len(fixed_solve),
        "tick_us": tick,
        "tick_internal_us": _stats_us(samples.tick_internal),
        "p99_over_median": tick["p99"] / tick["median"],
        "floor_us": floor_stats,
        "floor_kinematics_us": _stats_us(fk),
        "floor_solve_us": _stats_us(fs),
        "floor_fixed_order_us": _stats_us(np.asarray(fixed_kin) + np.asarray(fixed_solve)),
        "ratio_median_fixed_order": (tick["median"] / float(np.median(
            np.asarray(fixed_kin) + np.asarray(fixed_solve)) * 1e6) if fixed_kin
                                     else float("nan")),
        "other_solver": other_solver.solver,
        "other_solver_solve_us": _stats_us(samples.other_solve),
        "ratio_median": tick["median"] / floor_stats["median"] if fs.size else float("nan"),
        "ratio_p99": tick["p99"] / floor_stats["p99"] if fs.size else float("nan"),
        "pink_us": pink_us,
        "pink_speedup": (pink_us["median"] / tick["median"]) if pink_us else float("nan"),
        "kinds_us": kind_us,
        "kind_ratio": {k: v["median"] / tick["median"] for k, v in kind_us.items()},
        "kind_statuses": {k: dict(v) for k, v in kind_status.items() if v},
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
        "compare_us": ({name: _stats_us(v) for name, v in timed.items()
                        if not name.startswith("kind:")} if compare else {}),
        "targets": targets_for(cfg.dimension),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                    "platform": platform.platform(), "pinocchio": pin.__version__,
                    "loadavg_1min": os.getloadavg()[0],
                    "proxsuite": getattr(proxsuite, "__version__", "?")},
    }
    targets = report["targets"]
    met = {
        "ratio_median": report["ratio_median"] <= targets["ratio_median"],
        "p99_over_median": report["p99_over_median"] <= targets["p99_over_median"],
    }
    if kinds:
        met["kind_ratio"] = all(v <= targets["kind_ratio"]
                                for v in report["kind_ratio"].values())
    if pink is not None:
        met["pink_speedup"] = report["pink_speedup"] >= targets["pink_speedup"]
    report["targets_met"] = met
    report["meets_targets"] = bool(all(met.values()))
    return report


def format_report(r: dict) -> str:
    """Human-readable summary of :func:`run`'s report."""
    def line(name: str, s: dict) -> str:
        return (f"  {name:<16} median {s['median']:9.1f}  p99 {s['p99']:9.1f}  "
                f"mean {s['mean']:9.1f}  max {s['max']:9.1f} µs")

    how = "generated C" if r["compiled"] else "CasADi evaluation"
    sc = r["scene"]
    out = [f"tick benchmark — {sc['robot']} ({sc['dimension']}-D, {sc['joints']} joints, "
           f"{sc['candidates']} candidate contacts), backend {r['backend']} ({how}), "
           f"solver {r['qp_solver']}, "
           f"{r['ticks']} ticks ({r['solved_ticks']} solved), {r['machine']['cpus']} CPUs, "
           f"load {r['machine']['loadavg_1min']:.1f}",
           line("tick", r["tick_us"]),
           line("floor", r["floor_us"]),
           line("  pin kinematics", r["floor_kinematics_us"]),
           line("  daqp binding", r["floor_solve_us"]),
           line("floor, run last", r["floor_fixed_order_us"]),
           line(f"({r['other_solver']}, same QP)", r["other_solver_solve_us"])]
    if r["pink_us"]:
        out.append(line("pink solve_ik", r["pink_us"]))
    out.append(f"  tick/floor median {r['ratio_median']:.2f}  p99 {r['ratio_p99']:.2f} "
               f"(floor run last: {r['ratio_median_fixed_order']:.2f});  "
               f"tick p99/median {r['p99_over_median']:.2f}"
               + (f";  Pink/tick {r['pink_speedup']:.1f}×" if r["pink_us"] else ""))
    if len(r["kinds_us"]) > 1:
        out.append("  tick kinds (same states; ratio to sensed median):")
        out += [line(k, s) + f"  ×{r['kind_ratio'][k]:.2f}" for k, s in r["kinds_us"].items()]
    if r["stages_us"]:
        out.append(f"  stages ({r['stages_note']}):")
        out += ["  " + line(n, s) for n, s in r["stages_us"].items()]
    out.append(f"  fallback solver on {r['fallback_ticks']} ticks;  statuses {r['statuses']};"
               f"  goals reached {r['goals_reached']}, resets {r['resets']}")
    if r.get("compare_us"):
        out.append("  same states, same ticks, shuffled order:")
        out += ["  " + line(n, s) for n, s in r["compare_us"].items()]
    tg, met = r["targets"], r["targets_met"]
    def verdict(key: str) -> str:
        return "met" if met[key] else "NOT met"

    parts = [f"tick/floor ≤ {tg['ratio_median']} ({verdict('ratio_median')})",
             f"p99/median ≤ {tg['p99_over_median']} ({verdict('p99_over_median')})"]
    if "kind_ratio" in met:
        parts.append(f"kinds ≤ {tg['kind_ratio']}× sensed ({verdict('kind_ratio')})")
    if "pink_speedup" in met:
        parts.append(f"Pink/tick ≥ {tg['pink_speedup']} ({verdict('pink_speedup')})")
    out.append("  targets: " + ", ".join(parts))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    """CLI entry (``wamqp bench tick``, ``tools/bench_tick.py``); returns the exit code."""
    ap = argparse.ArgumentParser(prog="wamqp bench tick", description=__doc__.split("\n")[0])
    ap.add_argument("--ticks", type=int, default=5000, help="controller ticks (≥ 1)")
    ap.add_argument("--backend", choices=BACKENDS, default=None,
                    help="how the tick graph is evaluated (default: the config's, as the "
                         "daemon runs it)")
    ap.add_argument("--solver", choices=QP_SOLVERS, default=None,
                    help="QP solver tried first (default: the config's)")
    ap.add_argument("--config", default=None,
                    help="scene config (default: the default scene); a spatial one runs "
                         "on the 3-D statics")
    ap.add_argument("--distance", type=float, default=None,
                    help="object goal distance [m] along the free direction (default "
                         "0.025), in a spatial scene along z (default 0.01)")
    ap.add_argument("--no-stages", action="store_true", help="skip the per-stage breakdown")
    ap.add_argument("--no-kinds", action="store_true",
                    help="skip the efforts / blind / sliding tick kinds")
    ap.add_argument("--compare", action="store_true",
                    help="also time every backend/solver pair on the same states")
    ap.add_argument("--compare-pink", action="store_true",
                    help="also time a Pink solve_ik step on the same states (extra 'bench')")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.ticks < 1:
        ap.error("--ticks must be ≥ 1")
    if args.compare_pink:
        try:
            import pink  # noqa: F401
        except ImportError:
            print("wamqp bench tick: --compare-pink needs Pink: pip install 'wamqp[bench]'",
                  file=sys.stderr)
            return 1
    try:
        cfg = load_config(args.config) if args.config else None
        report = run(args.ticks, args.backend, args.distance, stages=not args.no_stages,
                     cfg=cfg,
                     progress=not args.no_progress, qp_solver=args.solver,
                     compare=args.compare, kinds=not args.no_kinds,
                     compare_pink=args.compare_pink)
    except (RuntimeError, WamqpError) as err:
        print(f"wamqp bench tick: {err}", file=sys.stderr)
        return 1
    print(json.dumps(report) if args.json else format_report(report))
    return 0
