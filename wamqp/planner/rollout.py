"""Closed-loop edges: the controller itself (field + QP) driving the quasi-static plant.

An **edge** from a plant state ``x`` is "track goal ``g`` with a freshly reset
controller for at most ``N`` ticks of ``dt`` seconds". Each tick:

1. ``u = controller.step(measure(x))`` (the plant publishes the object pose and the
   contact forces, so a reset controller needs no other estimate);
2. stop if the controller holds: ``AT_GOAL`` (reached), ``STALLED`` / ``GRASP_RANK`` /
   solver failure, or when the Lyapunov slack has exceeded ``stall_slack_rad_s`` for
   ``no_progress_s`` (planner-side "no jamming-free progress", much shorter than the
   controller's own abort delay);
3. ``x ← plant.step(u, dt)``; stop (and discard that state) at the first invalid one
   (:class:`~wamqp.planner.validity.StateChecker`);
4. optionally (``stall_window_s``, the planner's rollouts; never the daemon-style
   execution) stop when the object has stopped closing on the goal: the
   tolerance-normalised error ``ε = max(‖p − p_g‖ / tol_pos, ∠(R, R_g) / tol_θ)``
   (``AT_GOAL`` needs ``ε ≤ 1``) has not fallen by ``stall_progress`` within
   ``stall_window_s``; the run then ends at its best state ("no progress"). The
   controller's own slack test misses this creep (measured on Baxter: a forward push
   closing 0.3 mm per 0.4 s at zero slack ran out its whole 2 s horizon, 3.5 s of
   plant time, while ``ε`` had stalled after 0.8 s).

So the stored end state is the **last valid state**, and re-running the same edge
(same start state, goal and tick count) reproduces it bit for bit: the controller is
deterministic and the plant state is exactly the stored
:class:`~wamqp.model.equilibrium.Equilibrium` (the planning model has no actuator lag
and no measurement noise, so that is the whole plant state).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np

from wamqp.config import SceneConfig, parse_config
from wamqp.control.controller import Controller
from wamqp.control.types import Goal, TickStatus
from wamqp.model.equilibrium import Equilibrium
from wamqp.model.robot import RobotModel
from wamqp.planner.validity import StateChecker
from wamqp.sim.quasistatic import QuasiStaticSim


def planning_config(cfg: SceneConfig, rate_hz: float) -> SceneConfig:
    """``cfg`` with the controller and plant at ``rate_hz``, no actuator lag, no noise,
    object pose and contact forces published.

    The planner's model: coarser ticks make rollouts cheap (at 50 Hz the object
    path differs from the 500 Hz one by < 0.1 mm over a 2.5 cm move).
    """
    data = cfg.model_dump()
    base_dir = data.pop("base_dir")
    if "wrench_ext" not in cfg.object.model_fields_set:
        # the dump writes the planar default (3 entries); unset means "zero in the
        # scene's dimension", which a spatial scene must keep
        data["object"].pop("wrench_ext", None)
    data["controller"]["rate_hz"] = float(rate_hz)
    data["sim"]["rate_hz"] = float(rate_hz)
    data["sim"]["actuator_lag_s"] = 0.0
    data["sim"]["joint_noise_rad"] = 0.0
    data["sim"]["publish_object"] = True
    data["sim"]["publish_forces"] = True
    return parse_config(data, base_dir)


@dataclass
class EdgeResult:
    """Outcome of one closed-loop edge.

    ``states[i]`` is the plant state after ``i`` ticks (``states[0]`` the start);
    ``ticks = len(states) − 1``; ``reached`` when the controller reported ``AT_GOAL``.
    """

    states: list[Equilibrium]
    reached: bool
    reason: str
    min_clearance_m: float
    max_force_n: float
    forces_ok: bool = True
    statuses: list[str] = field(default_factory=list)
    #: Clearance of each kept state [m] (``clearances[i]`` of ``states[i]``), so that
    #: a caller that logs them need not ask coal again.
    clearances: list[float] = field(default_factory=list)

    @property
    def ticks(self) -> int:
        return len(self.states) - 1

    @property
    def end(self) -> Equilibrium:
        return self.states[-1]


class EdgeRunner:
    """Runs closed-loop edges on one planning model (robot, plant, validity checker)."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel, checker: StateChecker,
                 no_progress_s: float = 0.1, *, bisection_depth: int | None = None,
                 stall_window_s: float | None = None, stall_progress: float = 0.1,
                 prototype: Controller | None = None,
                 newton_iterations: int | None = None) -> None:
        self.cfg = cfg
        self.robot = robot
        self.checker = checker
        self.sim = QuasiStaticSim(cfg, robot=robot)
        if bisection_depth is not None:  # PlannerOptions.plant_bisection_depth
            self.sim.max_depth = int(bisection_depth)
        if newton_iterations is not None:  # PlannerOptions.plant_newton_iterations
            self.sim.solver.max_iterations = int(newton_iterations)
        self.dt_s = cfg.dt_s
        self.no_progress_ticks = max(1, round(no_progress_s / self.dt_s))
        #: Object-progress stop (module docstring, step 4): window [ticks], None = off.
        self.stall_ticks = None if stall_window_s is None \
            else max(1, round(stall_window_s / self.dt_s))
        self.stall_progress = float(stall_progress)
        self.spatial = int(cfg.dimension) == 3
        self.rollouts = 0
        self.ticks = 0
        # A pristine controller, never stepped; edges start from deep copies of it
        # (30× cheaper than constructing one, and just as fresh: no QP warm start).
        # ``prototype``: another runner's, for the same ``cfg`` (never stepped either).
        self._prototype = Controller(cfg, robot=robot) if prototype is None else prototype

    def fresh_controller(self) -> Controller:
        """A never-stepped controller sharing the robot model."""
        proto = self._prototype
        return copy.deepcopy(proto, memo={id(proto.robot): proto.robot, id(proto.cfg): proto.cfg})

    def run(self, start: Equilibrium, goal: Goal, max_ticks: int,
            controller: Controller | None = None) -> EdgeResult:
        """Track ``goal`` from ``start`` for at most ``max_ticks`` (module docstring).

        ``controller``: continue with this one (daemon-style execution) instead of a
        fresh controller reset at ``start``.
        """
        sim = self.sim
        sim.state = start
        sim.stop_joints()
        if controller is None:
            ctrl = self.fresh_controller()
            ctrl.reset(sim.measure(0.0))
        else:
            ctrl = controller
        ctrl.set_goal(goal)
        self.rollouts += 1
        states = [start]
        statuses: list[str] = []
        streak = 0
        clearances = [self.checker.clearance_of(start).min_m]
        max_f = float(start.forces_n[:, 0].max())
        reason = "horizon"
        reached = False
        best_err, best_i = self.goal_error(start, goal), 0
        for i in range(max_ticks):
            cmd = ctrl.step(sim.measure(i * self.dt_s, i))
            d = cmd.diagnostics
            statuses.append(d.status.value)
            self.ticks += 1
            if d.status is TickStatus.AT_GOAL:
                reached, reason = True, "at goal"
                break
            if d.status is not TickStatus.OK:
                reason = d.status.value
                break
            streak = streak + 1 if d.lyapunov_slack > self.cfg.controller.stall_slack_rad_s \
                else 0
            if streak >= self.no_progress_ticks:
                reason = "no progress"
                # the stalled ticks are valid but useless: end where progress stopped
                del states[len(states) - (streak - 1):]
                del clearances[len(states):]
                break
            new = sim.step(cmd.dq_rad_s, self.dt_s)
            verdict = self.checker.check(new)
            if not verdict.ok:
                reason = verdict.reason
                break
            states.append(new)
            clearances.append(verdict.clearance.min_m)
            max_f = max(max_f, verdict.max_force_n)
            if self.stall_ticks is not None:
                err = self.goal_error(new, goal)
                if err <= best_err - self.stall_progress:
                    best_err, best_i = err, len(states) - 1
                elif len(states) - 1 - best_i >= self.stall_ticks:
                    reason = "no progress"
                    del states[best_i + 1:], clearances[best_i + 1:]
                    break
        return EdgeResult(states, reached, reason, min(clearances), max_f, statuses=statuses,
                          clearances=clearances)

    def goal_error(self, state: Equilibrium, goal: Goal) -> float:
        """Tolerance-normalised object error ``max(‖Δp‖ / tol_pos, |Δθ| / tol_θ)`` of
        ``state`` to ``goal`` (module docstring, step 4); 0 without an object goal."""
        if goal.object_pose is None:
            return 0.0
        pose, g = state.object_pose, np.asarray(goal.object_pose, dtype=float)
        if self.spatial:
            from wamqp.planner.spatial_poses import rotation_angle

            dp, dth = float(np.linalg.norm(pose[:3] - g[:3])), rotation_angle(pose, g)
        else:
            dp = float(np.linalg.norm(pose[:2] - g[:2]))
            dth = abs((pose[2] - g[2] + np.pi) % (2 * np.pi) - np.pi)
        return max(dp / goal.tolerance_pos_m, dth / goal.tolerance_theta_rad)

    def replay(self, start: Equilibrium, goal: Goal, ticks: int) -> Equilibrium:
        """Re-simulate a stored edge: ``ticks`` ticks toward ``goal``, no checks."""
        sim = self.sim
        sim.state = copy.deepcopy(start)
        sim.stop_joints()
        ctrl = Controller(self.cfg, robot=self.robot)  # constructed, not copied: independent
        ctrl.reset(sim.measure(0.0))
        ctrl.set_goal(goal)
        for i in range(ticks):
            cmd = ctrl.step(sim.measure(i * self.dt_s, i))
            sim.step(cmd.dq_rad_s, self.dt_s)
        return sim.state


def pose_distance(a: np.ndarray, b: np.ndarray, radius_m: float,
                  theta_weight: float = 0.25) -> float:
    """Object-pose metric ``√(Δx² + Δy² + (w R Δθ)²)`` [m] (θ mostly follows x by rolling)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    dth = (d[2] + np.pi) % (2 * np.pi) - np.pi
    return float(np.sqrt(d[0] ** 2 + d[1] ** 2 + (theta_weight * radius_m * dth) ** 2))
