"""Closed-loop RRT over full system states (DESIGN §6).

The tree's nodes are plant states (joints, servo references, object pose, tangential
spring stretches, contact forces: an :class:`~wamqp.model.equilibrium.Equilibrium`),
its edges closed-loop controller runs (:mod:`wamqp.planner.rollout`). One iteration:

1. **sample** a target object pose ``x_s``: with probability ``goal_bias`` the goal,
   else uniform in the sampling box (position) and, for the angle, either uniform over
   the start–goal span (``theta_mode = "box"``: grasps whose squeeze-free motions span
   (x, y, θ)) or slaved to the rolling of the grasp (``"rolling"``),
   ``θ_s = θ_0 + c (x_s − x_0) + N(0, σ_θ²)``, ``c = ω/v_x`` of the squeeze-free
   direction at the start (in a hyperstatic cradle the disc turns with its
   translation, so independent angles would mostly be unreachable);
2. **nearest** node in the pose metric ``√(Δx² + Δy² + (w R Δθ)²)`` — for a goal
   sample, the nearest node that has not tried the goal yet (an extension is a
   deterministic rollout, so repeating one from the same node would only repeat its
   outcome);
3. **steer**: the target is moved to at most ``step_m`` from the nearest node's pose
   (unless it is the goal within reach; with ``goal_connect`` a goal sample always
   targets the goal itself, however far — the rollout stops at the first invalid
   state anyway, and its truncated prefix is kept as below —, and the first
   iteration is a goal sample: the straight run is tried first);
4. **extend**: track the target from the node with a reset controller for at most
   ``edge_horizon_s``. Reached → new node. Otherwise the run was truncated at the
   last valid state (collision, joint limit, force window, grasp lost, no progress);
   its pose (then the pose halfway along) becomes the target of a second run, kept
   if the controller reaches it — so **every stored edge is "track this waypoint
   until ``AT_GOAL``"**, exactly what the daemon executes, and it re-simulates
   identically from its node.

**Spatial scenes** (``dimension = 3``) run the same search on poses
``[x, y, z, qx, qy, qz, qw]`` (:mod:`wamqp.planner.spatial_poses`): samples uniform in
the start–goal box ± ``sample_margin_m`` with rotations within
``sample_theta_margin_rad`` of the start–goal slerp, the SE(3) metric
``√(Δp² + (w ℓ ∠)²)``, steering by linear/geodesic interpolation.

The search ends when an edge whose waypoint is the final goal is reached and the
caller's ``accept`` test passes on its path (the planner's shortcut and re-execution
at the daemon's rate; a rejected goal node is dropped and the search goes on), or fails
with :class:`~wamqp.exceptions.PlanningError` when the iteration budget runs out. The
random stream comes from ``numpy.random.default_rng(seed)``, every rollout is
deterministic and the budget counts iterations, not seconds, so the same seed returns
the same tree (or the same failure) on any machine; a wall-time limit is only an outer
guard against a runaway search.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from wamqp.control.types import Goal
from wamqp.exceptions import PlanningError
from wamqp.model.equilibrium import Equilibrium
from wamqp.model.primitives import primitive_from_config
from wamqp.planner.rollout import EdgeResult, EdgeRunner, pose_distance
from wamqp.planner.spatial_poses import interpolate, sample_pose, spatial_pose_distance


@dataclass(frozen=True)
class RRTOptions:
    """Search parameters (lengths in m, angles in rad, times in s)."""

    goal_bias: float = 0.3
    step_m: float = 0.012
    edge_horizon_s: float = 2.0
    theta_noise_rad: float = 0.02
    theta_weight: float = 0.25
    min_progress_m: float = 0.0015
    waypoint_tolerance_pos_m: float = 0.002
    waypoint_tolerance_theta_rad: float = 0.1
    #: Sampling box: the start–goal span in x and y, widened by this on each side [m].
    sample_margin_m: float = 0.015
    #: ``"box"``: θ uniform over the start/goal span ± ``sample_theta_margin_rad``
    #: (grasps whose squeeze-free motions span all of (x, y, θ)); ``"rolling"``: θ
    #: slaved to x by the start's squeeze-free direction (hyperstatic cradles);
    #: ``"auto"``: rolling when ``dim ker F ≤ 1`` at the start, else box.
    theta_mode: str = "auto"
    sample_theta_margin_rad: float = 0.15
    #: Goal samples target the goal itself (not steered to ``step_m``) and the first
    #: iteration is one (module docstring, step 3): an RRT-Connect-style extension.
    goal_connect: bool = False


@dataclass
class Node:
    """A tree node: plant state and the edge that produced it from ``parent``."""

    index: int
    state: Equilibrium
    parent: int | None = None
    goal: Goal | None = None  # waypoint tracked along the edge from the parent
    ticks: int = 0
    #: Object poses along the edge (for plots), (ticks+1, 3).
    trace: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    min_clearance_m: float = np.inf
    max_force_n: float = 0.0
    #: A goal-biased extension from this node was tried (it is deterministic: never twice).
    goal_tried: bool = False

    @property
    def pose(self) -> np.ndarray:
        return self.state.object_pose


@dataclass
class Tree:
    """The search tree, plus the failed/truncated extension attempts (for plots)."""

    nodes: list[Node]
    attempts: int = 0
    iterations: int = 0
    goal_index: int | None = None
    #: Goal-reaching paths the caller's ``accept`` test refused (re-execution failed).
    rejected: int = 0
    #: Why the last one was refused (set by the ``accept`` test; "" when none was).
    rejected_reason: str = ""

    def path(self, index: int) -> list[Node]:
        """Nodes from the root to ``index``."""
        out = []
        i: int | None = index
        while i is not None:
            out.append(self.nodes[i])
            i = self.nodes[i].parent
        return out[::-1]


def _trace(states: list[Equilibrium]) -> np.ndarray:
    return np.array([s.object_pose for s in states])


class ClosedLoopRRT:
    """Closed-loop RRT (module docstring) on one :class:`EdgeRunner`."""

    def __init__(self, runner: EdgeRunner, options: RRTOptions, rolling_slope: float) -> None:
        self.runner = runner
        self.opt = options
        self.slope = float(rolling_slope)
        self.spatial = int(runner.cfg.dimension) == 3
        # the metric's length: the disc's radius, or the 3-D primitive's ℓ
        self.radius_m = (primitive_from_config(runner.cfg.object).characteristic_length_m
                         if self.spatial else runner.cfg.object.radius_m)
        self.max_ticks = max(1, round(options.edge_horizon_s / runner.dt_s))

    def _waypoint(self, pose: np.ndarray) -> Goal:
        o = self.opt
        return Goal(object_pose=np.array(pose, dtype=float),
                    tolerance_pos_m=o.waypoint_tolerance_pos_m,
                    tolerance_theta_rad=o.waypoint_tolerance_theta_rad)

    def _dist(self, a: np.ndarray, b: np.ndarray) -> float:
        if self.spatial:
            return spatial_pose_distance(a, b, self.radius_m, self.opt.theta_weight)
        return pose_distance(a, b, self.radius_m, self.opt.theta_weight)

    def _sample(self, rng: np.random.Generator, x0: np.ndarray, goal_pose: np.ndarray
                ) -> np.ndarray:
        o = self.opt
        if self.spatial:
            return sample_pose(rng, x0, goal_pose, margin_m=o.sample_margin_m,
                               margin_rad=o.sample_theta_margin_rad)
        lo = np.minimum(x0[:2], goal_pose[:2]) - o.sample_margin_m
        hi = np.maximum(x0[:2], goal_pose[:2]) + o.sample_margin_m
        x, y = rng.uniform(lo, hi)
        if o.theta_mode == "rolling":
            th = x0[2] + self.slope * (x - x0[0]) + o.theta_noise_rad * rng.standard_normal()
        else:
            m = o.sample_theta_margin_rad
            th = rng.uniform(min(x0[2], goal_pose[2]) - m, max(x0[2], goal_pose[2]) + m)
        return np.array([x, y, th])

    def _extend(self, node: Node, target: Goal) -> tuple[EdgeResult | None, Goal]:
        """Reach ``target`` from ``node``, or the truncated run's last valid pose."""
        res = self.runner.run(node.state, target, self.max_ticks)
        if res.reached:
            return res, target
        if res.ticks == 0:
            return None, target
        for frac in (1.0, 0.5):
            k = max(1, round(frac * res.ticks))
            pose = res.states[k].object_pose
            if self._dist(pose, node.pose) < self.opt.min_progress_m:
                return None, target
            wp = self._waypoint(pose)
            res2 = self.runner.run(node.state, wp, self.max_ticks)
            if res2.reached:
                return res2, wp
        return None, target

    def search(self, start: Equilibrium, goal: Goal, *, budget_iterations: int, seed: int,
               wall_limit_s: float, t_start: float | None = None,
               accept: Callable[[Tree, Node], bool] | None = None) -> Tree:
        """Grow the tree from ``start`` until ``goal`` is reached (module docstring).

        The budget is ``budget_iterations`` iterations (one sample, one extension of at
        most three rollouts of ``edge_horizon_s`` each, plus the ``accept`` test when
        the extension reaches the goal): the same seed gives the same tree on a fast or
        a slow machine. ``wall_limit_s`` is only an outer guard against a runaway
        search; hitting it is reported as such. ``accept(tree, node)``: whether the
        path to a new goal node will do (None: any); refused nodes are dropped.
        """
        t0 = time.perf_counter() if t_start is None else t_start
        rng = np.random.default_rng(seed)
        o = self.opt
        assert goal.object_pose is not None
        goal_pose = np.asarray(goal.object_pose, dtype=float)
        tree = Tree([Node(0, start, trace=_trace([start]),
                          min_clearance_m=self.runner.checker.clearance_of(start).min_m,
                          max_force_n=float(start.forces_n[:, 0].max()))])
        x0 = start.object_pose.copy()
        stopped_by = f"iteration budget {budget_iterations} used up"
        for it in range(budget_iterations):
            if time.perf_counter() - t0 > wall_limit_s:
                stopped_by = f"wall-time guard {wall_limit_s:g} s reached"
                break
            tree.iterations = it + 1
            to_goal = rng.random() < o.goal_bias or (o.goal_connect and it == 0)
            free_sample = self._sample(rng, x0, goal_pose)  # drawn always: same stream
            candidates = [n for n in tree.nodes if not (to_goal and n.goal_tried)]
            if not candidates:
                to_goal, candidates = False, tree.nodes
            sample = goal_pose if to_goal else free_sample
            dists = [self._dist(n.pose, sample) for n in candidates]
            near = candidates[int(np.argmin(dists))]
            d = min(dists)
            if to_goal:
                near.goal_tried = True
            if to_goal and (d <= o.step_m or o.goal_connect):
                target = goal
            else:
                frac = min(1.0, o.step_m / max(d, 1e-12))
                pose = (interpolate(near.pose, sample, frac) if self.spatial
                        else near.pose + frac * (sample - near.pose))
                if o.theta_mode == "rolling" and not self.spatial:
                    pose[2] = near.pose[2] + self.slope * (pose[0] - near.pose[0]) \
                        + (o.theta_noise_rad * rng.standard_normal() if not to_goal else 0.0)
                target = self._waypoint(pose)
            tree.attempts += 1
            res, wp = self._extend(near, target)
            if res is None:
                continue
            end = res.end
            if wp is not goal and self._dist(end.object_pose, near.pose) < o.min_progress_m:
                continue
            node = Node(len(tree.nodes), end, near.index, wp, res.ticks, _trace(res.states),
                        res.min_clearance_m, res.max_force_n)
            tree.nodes.append(node)
            if wp is goal:
                if accept is None or accept(tree, node):
                    tree.goal_index = node.index
                    return tree
                tree.nodes.pop()
                tree.rejected += 1
        err = PlanningError(
            f"no jamming-free collision-free path found in {tree.iterations} iterations: "
            f"{stopped_by} ({len(tree.nodes)} nodes, {self.runner.rollouts} rollouts"
            + (f", {tree.rejected} goal paths refused by re-execution, the last: "
               f"{tree.rejected_reason}" if tree.rejected else "")
            + ", "
            f"wall {time.perf_counter() - t0:.1f} s)")
        err.tree = tree  # type: ignore[attr-defined]  # for plots of failed searches
        raise err
