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
around the call); the plant step is not.

Two timings (``--timing``, :data:`TIMINGS`; the report's ``timing`` says which):

- **blocked** (the default): the closed loop, driven by the daemon's controller, is
  recorded once, untimed (:func:`record_closed_loop`: states, commands, statuses,
  goal switches and resets, the QPs solved); then every contender is timed over that
  state sequence in blocks of ``--block`` consecutive states (default 500), block after
  block in the recording's order, the contenders' order shuffled per block (so drift
  and the other sessions' load hit all), each carrying its own memory and warm starts
  from block to block. The tick is a fresh controller replayed from a reset
  (:func:`replay`), with the recording's goal switches and resets at the same ticks;
  its commands and statuses must equal the recording's to
  :data:`REPLAY_TOL_RAD_S` (it raises otherwise), so it computes exactly what it
  computed in the loop. Each contender runs at its own steady state, state after
  state, as the daemon runs its one controller.
- **interleaved**: all contenders on each state before the plant steps, their order
  shuffled tick by tick; each one's code and data come back from L3 every tick,
  evicted by the others' (the figures before 2026-12-16 23:39).

On the same states:

- **floor**: ``pin.computeJointJacobians`` on a tick's ``q`` plus one warm-started
  solve of the QP the controller formed from it, through DAQP's Python binding
  (:meth:`GraspQP.solve_daqp` on a copy of its arrays, warm-started from the QP before),
  the arrays loaded untimed. Blocked: each solved tick's recorded QP, in order.
  Interleaved: one more job of the shuffled tick, solving the previous tick's QP
  (copied untimed when that tick ended), so it can run anywhere in the order; run
  last, as it used to be, it always followed Pink's Pinocchio and DAQP calls and the
  copy of its arrays, i.e. it ran warm; that placement is still timed, as
  ``floor_fixed_order``. ProxSuite on the same QPs, for scale, in either mode
  (blocked: after all the blocks, since a controller's block right after ProxSuite's
  ran ~25 % slower throughout).
- **kinds** (``--kinds``, on by default): the same controller fed the same state as
  *sensed* (measured forces), *efforts* (joint efforts, no forces), *blind* (neither:
  the compliance model) and *sliding* (measured forces with one contact on its
  friction-cone edge), each with its own controller so each keeps its own memory.
  Reported as medians and the ratio to *sensed*.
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
import gc
import json
import os
import platform
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin
import proxsuite
from tqdm import tqdm

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import BACKENDS, Controller
from wamqp.control.factory import make_controller
from wamqp.control.qp import QP_SOLVERS, GraspQP
from wamqp.control.types import Command, Diagnostics, Goal, RobotState, TickStatus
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

    #: The arrays that define the QP (what :meth:`load` copies).
    ARRAYS = ("H", "g", "C", "lo", "up", "lb", "ub")

    def __init__(self, qp: GraspQP, solver: str, model: pin.Model | None = None) -> None:
        self.qp = qp
        self.solver = solver
        self.copy = copy.deepcopy(qp)  # own arrays, cold solver workspaces
        #: The robot's Pinocchio model and its own data (:meth:`time` needs them).
        self.kinematics = (model, model.createData()) if model is not None else None

    def load(self, arrays: dict[str, np.ndarray] | None = None) -> None:
        """Copy the controller's current QP arrays, or recorded ones (untimed)."""
        dst = self.copy
        for name in self.ARRAYS:
            getattr(dst, name)[...] = (getattr(self.qp, name) if arrays is None
                                       else arrays[name])

    def solve(self) -> tuple[float, int]:
        """Update + solve on the loaded arrays; (seconds, iterations)."""
        dst = self.copy
        t0 = time.perf_counter()
        try:
            sol = dst.solve_daqp() if self.solver == "daqp" else dst.solve_proxqp()
        except SolverError:
            return time.perf_counter() - t0, -1
        return time.perf_counter() - t0, sol.iterations

    def time(self, q_rad: np.ndarray, samples: Samples) -> None:
        """The floor at ``q_rad`` on the loaded QP: ``pin.computeJointJacobians``, then
        :meth:`solve`, each timed into ``samples`` (``floor_kin``, ``floor_solve``)."""
        assert self.kinematics is not None, "FloorSolver(model=...) times the kinematics"
        model, data = self.kinematics
        t0 = time.perf_counter()
        pin.computeJointJacobians(model, data, q_rad)
        samples.floor_kin.append(time.perf_counter() - t0)
        seconds, iterations = self.solve()
        samples.floor_solve.append(seconds)
        samples.floor_iters.append(iterations)


#: How contenders are timed (``--timing``): ``blocked`` (default) replays the recorded
#: closed loop to each contender in blocks of consecutive states, so each runs at its
#: own steady state, as a daemon runs one controller; ``interleaved`` times all of them
#: on each state before the plant steps, in a shuffled order (each one's code and data
#: evicted by the others' every tick).
TIMINGS = ("blocked", "interleaved")
#: Default states per block of the blocked timing: many blocks, so a burst of the other
#: sessions' load lands on a few blocks of every contender, not on all of one's (a
#: block of the whole run leaves it to chance); long enough that a block's first,
#: cold ticks (after the other contenders, Pink's above all) are < 1 % of its ticks,
#: below the p99. 200 was, until the planar tick fell to ≈ 13 µs: then the cold ticks
#: after a Pink block set the p99 (planar, 5000 ticks with Pink, 2026-12-17: p99/median
#: 3.04–3.61 at 200, 1.88–2.10 at 500, 2.03 at 1000; the medians the same).
BLOCK_STATES = 500

#: What the closed loop does after a tick: move to the other goal, or start over.
SWITCH, RESET = "switch", "reset"


def loop_event(status: TickStatus) -> str | None:
    """The bench loop's reaction to a tick's status: the next goal on arrival or stall
    (:data:`SWITCH`), plant and controllers back to the initial grasp when the grasp is
    lost (:data:`RESET`), else ``None`` — so the arms keep moving for the whole run."""
    if status in (TickStatus.AT_GOAL, TickStatus.STALLED, TickStatus.NO_GOAL):
        return SWITCH
    if status in (TickStatus.GRASP_RANK, TickStatus.SOLVER_FAILURE, TickStatus.BAD_INPUT):
        return RESET
    return None


def _solved(d: Diagnostics) -> bool:
    """Whether a tick formed and solved a QP (what the floor re-solves)."""
    return d.status in (TickStatus.OK, TickStatus.STALLED) and bool(d.solve_status)


@dataclass
class Recording:
    """The closed loop driven by one controller, tick by tick: the state it got, the
    command and status it returned, what the loop did after it (:func:`loop_event`, and
    the goal index then), and the QP it solved (arrays and ``q``, solved ticks only)."""

    goals: tuple[Goal, Goal]
    states: list[RobotState] = field(default_factory=list)
    commands: list[np.ndarray] = field(default_factory=list)
    statuses: list[str] = field(default_factory=list)
    events: list[str | None] = field(default_factory=list)
    goal_after: list[int] = field(default_factory=list)
    qps: dict[int, tuple[np.ndarray, dict[str, np.ndarray]]] = field(default_factory=dict)


@dataclass
class _Tally:
    """What the driving controller's ticks did (counted once per tick)."""

    statuses: Counter[str] = field(default_factory=Counter)
    solve_statuses: Counter[str] = field(default_factory=Counter)
    iterations: list[int] = field(default_factory=list)
    fallback: int = 0
    goals_reached: int = 0
    switches: int = 0
    resets: int = 0

    def add(self, d: Diagnostics) -> str | None:
        """Count one tick; return its :func:`loop_event`."""
        self.statuses[d.status.value] += 1
        if d.solve_status:
            self.solve_statuses[d.solve_status] += 1
        self.fallback += "fallback" in d.solve_status
        if _solved(d):
            self.iterations.append(d.solve_iterations)
        event = loop_event(d.status)
        self.goals_reached += d.status == TickStatus.AT_GOAL
        self.switches += event == SWITCH
        self.resets += event == RESET
        return event


def _new_plant(cfg: SceneConfig, distance_m: float | None
               ) -> tuple[QuasiStaticSim | SpatialBenchPlant, tuple[Goal, Goal]]:
    """The scene's bench plant and its two shuttle goals (see the module docstring)."""
    if cfg.dimension == 3:
        plant = SpatialBenchPlant(cfg)
        return plant, plant.shuttle_goals(0.01 if distance_m is None else distance_m)
    sim = QuasiStaticSim(cfg)
    return sim, shuttle_goals(cfg, sim.robot, 0.025 if distance_m is None else distance_m)


def record_closed_loop(plant: QuasiStaticSim | SpatialBenchPlant, ctrl: Controller,
                       goals: tuple[Goal, Goal], ticks: int, *, progress: bool = False,
                       tally: _Tally | None = None) -> Recording:
    """Drive ``plant`` with ``ctrl`` for ``ticks`` ticks from the initial grasp (untimed)
    and record what happened (:class:`Recording`); ``ctrl`` starts at goal 0."""
    rec = Recording(goals=goals)
    tally = tally if tally is not None else _Tally()
    which, t, dt = 0, 0.0, ctrl.dt_s
    ctrl.set_goal(goals[which])
    for i in tqdm(range(ticks), desc="bench tick: recording", unit="tick", file=sys.stderr,
                  disable=not progress, mininterval=0.5):
        state = plant.measure(t, seq=i)
        out = ctrl.step(state)
        d = out.diagnostics
        rec.states.append(state)
        rec.commands.append(np.array(out.dq_rad_s, dtype=float))
        rec.statuses.append(d.status.value)
        if _solved(d):
            rec.qps[i] = (np.array(state.q_rad, dtype=float),
                          {name: getattr(ctrl.qp, name).copy() for name in FloorSolver.ARRAYS})
        event = tally.add(d)
        which ^= event == SWITCH
        rec.events.append(event)
        rec.goal_after.append(which)
        if event is not None:
            if event == RESET:
                plant.reset()
                ctrl.reset()
                t = 0.0
            ctrl.set_goal(goals[which])
            if event == RESET:
                continue
        plant.step(out.dq_rad_s, dt)
        t += dt
    return rec


def replay(ctrl: Controller, rec: Recording, start: int, stop: int, *, kind: str = "sensed",
           friction_mu: float = 0.0,
           on_tick: Callable[[int, float, Command], None] | None = None) -> None:
    """Feed ``ctrl`` the recorded states ``start … stop − 1`` (as ``kind`` sees them) with
    the recording's goal switches and resets, timing each ``step``;
    ``on_tick(i, seconds, command)`` gets each (untimed). A fresh controller replayed
    from 0 with goal 0 computes what the recording's did (:func:`replay_mismatch`)."""
    pc = time.perf_counter
    for i in range(start, stop):
        st = kind_state(rec.states[i], kind, friction_mu)
        ta = pc()
        out = ctrl.step(st)
        tb = pc()
        if on_tick is not None:
            on_tick(i, tb - ta, out)
        event = rec.events[i]
        if event is not None:
            if event == RESET:
                ctrl.reset()
            ctrl.set_goal(rec.goals[rec.goal_after[i]])


def replay_mismatch(rec: Recording, commands: list[np.ndarray],
                    statuses: list[str]) -> float:
    """Largest |Δ q̇| [rad/s] between replayed commands and the recording's; ``inf`` when
    a length or a status differs."""
    if len(commands) != len(rec.commands) or statuses != rec.statuses:
        return float("inf")
    return max((float(np.max(np.abs(a - b), initial=0.0))
                for a, b in zip(commands, rec.commands, strict=True)), default=0.0)


#: Largest |Δ q̇| [rad/s] the blocked timing accepts between replay and recording.
REPLAY_TOL_RAD_S = 1e-12


@dataclass
class _Timed:
    """Everything a timing mode measured, in the shape :func:`_report` reads."""

    samples: Samples = field(default_factory=Samples)
    timed: dict[str, list[float]] = field(default_factory=dict)
    kind_status: dict[str, Counter[str]] = field(
        default_factory=lambda: {k: Counter() for k in KINDS})
    pink_times: list[float] = field(default_factory=list)
    fixed_kin: list[float] = field(default_factory=list)
    fixed_solve: list[float] = field(default_factory=list)
    tally: _Tally = field(default_factory=_Tally)
    solved_ticks: int = 0
    replay_max_diff_rad_s: float = float("nan")
    blocks: int = 0


def _runners(cfg: SceneConfig, robot: RobotModel, first: Controller, *, kinds: bool,
             compare: bool) -> list[tuple[str, Controller, str]]:
    """(name, controller, kind) of every controller timed: ``first`` (the daemon's),
    one per other tick kind, one per other (backend, solver) pair of :data:`CONFIGS`."""
    backend, qp_solver = first.backend, first.qp_solver
    label = f"{backend}/{qp_solver}"
    runners: list[tuple[str, Controller, str]] = [(label, first, "sensed")]
    if kinds:
        runners += [(f"kind:{k}", make_controller(cfg, robot, backend=backend,
                                                  qp_solver=qp_solver), k)
                    for k in KINDS if k != "sensed"]
    if compare:
        runners += [(f"{b}/{sv}", make_controller(cfg, robot, backend=b, qp_solver=sv),
                     "sensed") for b, sv in CONFIGS if f"{b}/{sv}" != label]
    return runners


def _interleaved(cfg: SceneConfig, plant: QuasiStaticSim | SpatialBenchPlant,
                 goals: tuple[Goal, Goal], ctrl: Controller, pink: PinkStep | None,
                 ticks: int, *, kinds: bool, compare: bool, stages: bool,
                 progress: bool) -> _Timed:
    """Every contender on each state before the plant steps, in an order shuffled tick
    by tick (the floor solves the previous tick's QP, so it can run anywhere in it)."""
    robot = plant.robot
    runners = _runners(cfg, robot, ctrl, kinds=kinds, compare=compare)
    label = runners[0][0]
    which = 0
    mu = cfg.contacts.friction_mu
    for _, c, _ in runners:
        c.set_goal(goals[which])
    res = _Timed(timed={name: [] for name, _, _ in runners})
    samples, timed, kind_status = res.samples, res.timed, res.kind_status
    floor = FloorSolver(ctrl.qp, "daqp", robot.model)
    fixed_floor = FloorSolver(ctrl.qp, "daqp")
    other_solver = FloorSolver(ctrl.qp, "proxqp")
    floor_q: np.ndarray | None = None  # q of the QP loaded into ``floor``, not yet timed
    fdata = robot.model.createData()
    fmodel = robot.model
    dt = ctrl.dt_s
    t = 0.0
    pc = time.perf_counter
    pink_job = len(runners) if pink is not None else -1
    floor_job = len(runners) + (pink is not None)
    n_jobs = floor_job + 1
    order_rng = np.random.default_rng(0)
    for i in tqdm(range(ticks), desc=f"bench tick ({label}, interleaved)", unit="tick",
                  file=sys.stderr, disable=not progress, mininterval=0.5):
        state = plant.measure(t, seq=i)
        ctrl.clear_stage_times()
        # a fresh random order each tick: no job always follows the same one (a cyclic
        # rotation put the sensed tick right after Pink's cache-flushing step 4 ticks in 5)
        for j in order_rng.permutation(n_jobs).tolist():
            if j == floor_job:
                if floor_q is not None:
                    floor.time(floor_q, samples)
                    floor_q = None
                continue
            if j == pink_job:
                assert pink is not None
                res.pink_times.append(pink.step(np.asarray(state.q_rad, dtype=float)))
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
        event = res.tally.add(d)
        if _solved(d):
            q = np.asarray(state.q_rad, dtype=float)
            floor.load()  # timed in the next tick's shuffled order
            floor_q = q.copy()
            t2 = pc()
            pin.computeJointJacobians(fmodel, fdata, q)
            t3 = pc()
            res.fixed_kin.append(t3 - t2)
            fixed_floor.load()
            res.fixed_solve.append(fixed_floor.solve()[0])
            other_solver.load()
            samples.other_solve.append(other_solver.solve()[0])
            if stages:
                for name, v in ctrl.last_stage_times.items():
                    samples.stages.setdefault(name, []).append(v)
        if event is not None:
            which ^= event == SWITCH
            if event == RESET:
                plant.reset()
                for _, c, _ in runners:
                    c.reset()
            for _, c, _ in runners:
                c.set_goal(goals[which])
            if event == RESET:
                t = 0.0
                continue
        plant.step(cmd.dq_rad_s, dt)
        t += dt
    res.solved_ticks = len(res.fixed_solve)
    return res


def _run_blocks(jobs: list[Callable[[int, int], None]], starts: list[int], ticks: int,
                block_states: int, order_rng: np.random.Generator, *, desc: str,
                progress: bool) -> None:
    """Each block ``[a, a + block_states)`` in order, its jobs in a shuffled order."""
    with tqdm(total=len(starts) * len(jobs), desc=desc, unit="block", file=sys.stderr,
              disable=not progress, mininterval=0.5) as bar:
        for a in starts:
            b = min(a + block_states, ticks)
            for j in order_rng.permutation(len(jobs)).tolist():
                jobs[j](a, b)
                bar.update()


def _blocked(cfg: SceneConfig, plant: QuasiStaticSim | SpatialBenchPlant,
             goals: tuple[Goal, Goal], ctrl: Controller, pink: PinkStep | None,
             ticks: int, *, kinds: bool, compare: bool, stages: bool, progress: bool,
             block_states: int) -> _Timed:
    """Record the closed loop driven by ``ctrl`` once (untimed), then time every
    contender over the recorded states in blocks of ``block_states`` consecutive ones:
    block after block in the recording's order, the contenders' order shuffled per
    block, each contender carrying its own memory and warm starts from block to block.

    The tick and the other controllers are fresh ones replayed from a reset (the
    recording's goal switches and resets at the same ticks); the tick's commands and
    statuses must equal the recording's (:data:`REPLAY_TOL_RAD_S`) or it raises
    ``RuntimeError``. The floor loads each solved tick's recorded QP (untimed) and
    times kinematics + the warm DAQP solve; Pink steps each recorded ``q``. ProxSuite
    re-solves the recorded QPs the same way, after all the blocks (it slows whatever
    runs next).
    """
    robot = plant.robot
    mu = cfg.contacts.friction_mu
    res = _Timed()
    rec = record_closed_loop(plant, ctrl, goals, ticks, progress=progress, tally=res.tally)
    res.solved_ticks = len(rec.qps)
    fresh = make_controller(cfg, robot, backend=ctrl.backend, qp_solver=ctrl.qp_solver)
    runners = _runners(cfg, robot, fresh, kinds=kinds, compare=compare)
    label = runners[0][0]
    res.timed = {name: [] for name, _, _ in runners}
    samples = res.samples
    commands: list[np.ndarray] = []
    statuses: list[str] = []

    def on_main(i: int, seconds: float, out: Command) -> None:
        d = out.diagnostics
        samples.tick.append(seconds)
        samples.tick_internal.append(d.tick_time_s)
        res.timed[label].append(seconds)
        commands.append(np.array(out.dq_rad_s, dtype=float))
        statuses.append(d.status.value)
        res.kind_status["sensed"][d.status.value] += 1
        if stages and _solved(d):
            for name, v in fresh.last_stage_times.items():
                samples.stages.setdefault(name, []).append(v)

    def on_other(name: str, kind: str) -> Callable[[int, float, Command], None]:
        def on_tick(i: int, seconds: float, out: Command) -> None:
            res.timed[name].append(seconds)
            if name.startswith("kind:"):
                res.kind_status[kind][out.diagnostics.status.value] += 1
        return on_tick

    jobs: list[Callable[[int, int], None]] = []
    for name, c, kind in runners:
        c.set_goal(goals[0])
        hook = on_main if c is fresh else on_other(name, kind)
        jobs.append(lambda a, b, c=c, kind=kind, hook=hook: replay(
            c, rec, a, b, kind=kind, friction_mu=mu, on_tick=hook))
    floor = FloorSolver(ctrl.qp, "daqp", robot.model)
    other_solver = FloorSolver(ctrl.qp, "proxqp")

    def floor_job(a: int, b: int) -> None:
        for i in range(a, b):
            if i not in rec.qps:
                continue
            q, arrays = rec.qps[i]
            floor.load(arrays)
            floor.time(q, samples)

    def other_job(a: int, b: int) -> None:
        for i in range(a, b):
            if i in rec.qps:
                other_solver.load(rec.qps[i][1])
                samples.other_solve.append(other_solver.solve()[0])

    def pink_job(a: int, b: int) -> None:
        assert pink is not None
        for i in range(a, b):
            res.pink_times.append(pink.step(np.asarray(rec.states[i].q_rad, dtype=float)))

    jobs += [floor_job] + ([pink_job] if pink is not None else [])
    starts = list(range(0, ticks, block_states))
    order_rng = np.random.default_rng(0)
    # the recording (thousands of states and QPs) is not the daemon's heap: out of the
    # collector's sight, so its full collections cost what they would in the daemon
    gc.collect()
    gc.freeze()
    try:
        _run_blocks(jobs, starts, ticks, block_states, order_rng,
                    desc=f"bench tick ({label}, blocked)", progress=progress)
        # ProxSuite (its AVX-512 build here) only gives scale, and a controller's block
        # right after one of its blocks ran ~25 % slower throughout (planar, 2026-12-16):
        # it runs once the others are done
        other_job(0, ticks)
    finally:
        gc.unfreeze()
    res.blocks = len(starts)
    res.replay_max_diff_rad_s = replay_mismatch(rec, commands, statuses)
    if not res.replay_max_diff_rad_s <= REPLAY_TOL_RAD_S:
        raise RuntimeError(f"the replayed tick differs from the recorded closed loop "
                           f"(|Δq̇| {res.replay_max_diff_rad_s:.3g} rad/s, statuses "
                           f"{'equal' if statuses == rec.statuses else 'differ'})")
    return res


def run(ticks: int, backend: str | None = None, distance_m: float | None = None,
        stages: bool = True, progress: bool = True,
        cfg: SceneConfig | None = None, qp_solver: str | None = None,
        compare: bool = False, kinds: bool = True, compare_pink: bool = False,
        timing: str = "blocked", block_states: int = BLOCK_STATES) -> dict:
    """Run the benchmark and return the report (see module docstring).

    ``backend``/``qp_solver`` ``None``: the config's (the daemon's controller);
    ``distance_m`` ``None``: 2.5 cm in the plane, 1 cm in a spatial scene. With
    ``compare``, every (backend, solver) pair of :data:`CONFIGS` steps the same
    measured states; with ``kinds``, a controller per tick kind does; with
    ``compare_pink``, a Pink step does. ``timing`` (:data:`TIMINGS`): ``blocked``
    (:func:`_blocked`, blocks of ``block_states`` states) or ``interleaved``
    (:func:`_interleaved`); only the daemon's controller drives the plant.
    """
    if timing not in TIMINGS:
        raise ValueError(f"timing must be one of {TIMINGS}, got {timing!r}")
    if block_states < 1:
        raise ValueError(f"block_states must be ≥ 1, got {block_states}")
    cfg = cfg if cfg is not None else load_config(default_config_path())
    plant, goals = _new_plant(cfg, distance_m)
    robot = plant.robot
    ctrl = make_controller(cfg, robot, backend=backend, qp_solver=qp_solver)
    pink = PinkStep(robot, np.asarray(cfg.grasp.q_init_rad, dtype=float), ctrl.dt_s) \
        if compare_pink else None
    if timing == "blocked":
        res = _blocked(cfg, plant, goals, ctrl, pink, ticks, kinds=kinds, compare=compare,
                       stages=stages, progress=progress, block_states=block_states)
    else:
        res = _interleaved(cfg, plant, goals, ctrl, pink, ticks, kinds=kinds,
                           compare=compare, stages=stages, progress=progress)
    return _report(cfg, robot, ctrl, res, ticks, timing=timing, kinds=kinds,
                   compare=compare, pink=pink is not None,
                   block_states=block_states if timing == "blocked" else None)


def _report(cfg: SceneConfig, robot: RobotModel, ctrl: Controller, res: _Timed,
            ticks: int, *, timing: str, kinds: bool, compare: bool, pink: bool,
            block_states: int | None) -> dict:
    """The report of :func:`run` from what a timing mode measured."""
    samples, timed, tally = res.samples, res.timed, res.tally
    tick = _stats_us(samples.tick)
    fk = np.asarray(samples.floor_kin)
    fs = np.asarray(samples.floor_solve)
    floor_stats = _stats_us(fk + fs)
    fixed = np.asarray(res.fixed_kin) + np.asarray(res.fixed_solve)
    kind_us = {"sensed": tick} | {k: _stats_us(timed[f"kind:{k}"]) for k in KINDS
                                  if kinds and k != "sensed"}
    pink_us = _stats_us(res.pink_times) if pink else {}
    report: dict = {
        "benchmark": "tick",
        "timing": timing,
        "block_states": block_states,
        "blocks": res.blocks,
        "replay_max_diff_rad_s": res.replay_max_diff_rad_s,
        "scene": {"robot": cfg.robot.name, "dimension": cfg.dimension,
                  "joints": robot.n_joints, "candidates": robot.n_capsules},
        "backend": ctrl.backend,
        "qp_solver": ctrl.qp_solver,
        "compiled": bool(ctrl.compiled),
        "state_entry": ctrl.state_entry,
        "ticks": ticks,
        "solved_ticks": res.solved_ticks,
        "tick_us": tick,
        "tick_internal_us": _stats_us(samples.tick_internal),
        "p99_over_median": tick["p99"] / tick["median"],
        "floor_us": floor_stats,
        "floor_kinematics_us": _stats_us(fk),
        "floor_solve_us": _stats_us(fs),
        "floor_fixed_order_us": _stats_us(fixed),
        "ratio_median_fixed_order": (tick["median"] / float(np.median(fixed) * 1e6)
                                     if fixed.size else float("nan")),
        "other_solver": "proxqp",
        "other_solver_solve_us": _stats_us(samples.other_solve),
        "ratio_median": tick["median"] / floor_stats["median"] if fs.size else float("nan"),
        "ratio_p99": tick["p99"] / floor_stats["p99"] if fs.size else float("nan"),
        "pink_us": pink_us,
        "pink_speedup": (pink_us["median"] / tick["median"]) if pink_us else float("nan"),
        "kinds_us": kind_us,
        "kind_ratio": {k: v["median"] / tick["median"] for k, v in kind_us.items()},
        "kind_statuses": {k: dict(v) for k, v in res.kind_status.items() if v},
        "stages_us": {name: _stats_us(v) for name, v in samples.stages.items() if v},
        "stages_note": "the tick's own stage timings",
        "solver_iterations": _count_stats(tally.iterations),
        "floor_iterations": _count_stats(samples.floor_iters),
        "fallback_ticks": tally.fallback,
        "statuses": dict(tally.statuses),
        "solve_statuses": dict(tally.solve_statuses),
        "goals_reached": tally.goals_reached,
        "goal_switches": tally.switches,
        "resets": tally.resets,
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
    if pink:
        met["pink_speedup"] = report["pink_speedup"] >= targets["pink_speedup"]
    report["targets_met"] = met
    report["meets_targets"] = bool(all(met.values()))
    return report


def format_report(r: dict) -> str:
    """Human-readable summary of :func:`run`'s report."""
    def line(name: str, s: dict) -> str:
        return (f"  {name:<16} median {s['median']:9.1f}  p99 {s['p99']:9.1f}  "
                f"mean {s['mean']:9.1f}  max {s['max']:9.1f} µs")

    how = ("CasADi evaluation" if not r["compiled"] else
           "generated C, one-call state entry" if r.get("state_entry") else
           "generated C via ctypes, state loaded in Python")
    sc = r["scene"]
    out = [f"tick benchmark — {sc['robot']} ({sc['dimension']}-D, {sc['joints']} joints, "
           f"{sc['candidates']} candidate contacts), backend {r['backend']} ({how}), "
           f"solver {r['qp_solver']}, "
           f"{r['ticks']} ticks ({r['solved_ticks']} solved), {r['machine']['cpus']} CPUs, "
           f"load {r['machine']['loadavg_1min']:.1f}",
           (f"  timing: blocked — the recorded closed loop replayed to each contender in "
            f"{r['blocks']} block(s) of ≤ {r['block_states']} states (replay |Δq̇| "
            f"{r['replay_max_diff_rad_s']:.1g} rad/s)" if r["timing"] == "blocked" else
            "  timing: interleaved — every contender on each state, shuffled order"),
           line("tick", r["tick_us"]),
           line("floor", r["floor_us"]),
           line("  pin kinematics", r["floor_kinematics_us"]),
           line("  daqp binding", r["floor_solve_us"])]
    interleaved = r["timing"] == "interleaved"
    if interleaved:
        out.append(line("floor, run last", r["floor_fixed_order_us"]))
    out.append(line(f"({r['other_solver']}, same QP)", r["other_solver_solve_us"]))
    if r["pink_us"]:
        out.append(line("pink solve_ik", r["pink_us"]))
    out.append(f"  tick/floor median {r['ratio_median']:.2f}  p99 {r['ratio_p99']:.2f} "
               + (f"(floor run last: {r['ratio_median_fixed_order']:.2f})" if interleaved
                  else "")
               + f";  tick p99/median {r['p99_over_median']:.2f}"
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
        out.append("  same states, " + ("same ticks, shuffled order:" if interleaved
                                         else "each in its own blocks:"))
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
    ap.add_argument("--timing", choices=TIMINGS, default="blocked",
                    help="blocked (default): record the closed loop once, then time each "
                         "contender over it in blocks of consecutive states, each at its "
                         "own steady state; interleaved: all of them on each state in a "
                         "shuffled order, each evicting the others' caches")
    ap.add_argument("--block", type=int, default=BLOCK_STATES,
                    help=f"states per block of the blocked timing (default {BLOCK_STATES})")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.ticks < 1:
        ap.error("--ticks must be ≥ 1")
    if args.block < 1:
        ap.error("--block must be ≥ 1")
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
                     compare_pink=args.compare_pink, timing=args.timing,
                     block_states=args.block)
    except (RuntimeError, WamqpError) as err:
        print(f"wamqp bench tick: {err}", file=sys.stderr)
        return 1
    print(json.dumps(report) if args.json else format_report(report))
    return 0
