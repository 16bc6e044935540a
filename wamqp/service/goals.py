"""The goal life cycle (docs/protocol.md, "Goal life cycle"), without Zenoh.

::

    accepted ──▶ executing ──▶ succeeded            (no obstacles)
    planning ──▶ executing ──▶ succeeded            (obstacles: waypoints planned first)
    any active ──▶ aborted (stalled, grasp lost, solver failure, timeout, force limit,
                            bridge lost, preempted, planning failed, shutdown)
    any active ──▶ canceling ──▶ canceled           (next tick, or at once without a bridge)

:class:`GoalLifecycle` owns the goal records and drives the controller's goal
(``set_goal`` / ``clear_goal``); it is told about each tick (:meth:`GoalLifecycle.advance`)
and announces every transition through an injected ``emit(level, code, message,
goal_id)``. Time comes from an injected monotonic ``clock`` [s]; a goal's timeout is
counted in *bridge* time (``RobotState.stamp_s``), so it holds in lockstep too.
Not locked: the daemon calls it under its locks.
"""

from __future__ import annotations

import logging
import math
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from wamqp.config import SceneConfig, ServiceConfig
from wamqp.control.types import Diagnostics, Goal, RobotState, TickStatus
from wamqp.exceptions import (
    ErrorCode,
    InvalidGoalError,
    InvalidJointsError,
    UnknownGoalError,
    WamqpError,
)
from wamqp.planner.obstacles import SpatialSpec
from wamqp.service import protocol as wire
from wamqp.service.protocol import GoalState, Level

log = logging.getLogger(__name__)

Clock = Callable[[], float]
#: ``emit(level, code, message, goal_id)``: announce an event (log + ``…/events``).
Emit = Callable[[Level, str, str, "str | None"], None]

_ACTIVE = (GoalState.ACCEPTED, GoalState.PLANNING, GoalState.EXECUTING, GoalState.CANCELING)
#: While a goal plans, the controller holds the object at its planning start within
#: these tolerances [m], [rad] (inside them it commands zero, as an idle hold does): a
#: grasp that creeps under gravity (MuJoCo's box, ≈ 0.5 mm per 10 s) would otherwise
#: leave the start the route was planned from by as much as the planning took.
PLANNING_HOLD_TOLERANCE_M = 0.001
PLANNING_HOLD_TOLERANCE_RAD = 0.01
#: Controller-side goal field names → wire names, for error replies.
_GOAL_FIELDS = {"q_rad": "q", "object_pose": "object"}


class GoalController(Protocol):
    """What the life cycle needs of the controller."""

    @property
    def goal(self) -> Goal | None: ...
    def set_goal(self, goal: Goal) -> None: ...
    def clear_goal(self) -> None: ...


@dataclass
class GoalRecord:
    """One goal's life: what was asked, where it is, how it ended (times: monotonic [s])."""

    goal_id: str
    final: Goal
    timeout_s: float
    accepted_mono: float
    obstacles: list[dict[str, Any]] = field(default_factory=list)
    waypoints: list[Goal] = field(default_factory=list)
    index: int = 0
    state: GoalState = GoalState.ACCEPTED
    error_code: ErrorCode = ErrorCode.NONE
    message: str = ""
    start_stamp_s: float | None = None
    end_mono: float | None = None
    solver_failures: int = 0
    bad_input_ticks: int = 0
    distance: float = 0.0
    max_force_n: float = 0.0

    @property
    def active(self) -> bool:
        return self.state in _ACTIVE

    @property
    def n_waypoints(self) -> int:
        return len(self.waypoints)

    def elapsed_s(self, now_mono: float) -> float:
        end = self.end_mono if self.end_mono is not None else now_mono
        return end - self.accepted_mono


@dataclass(frozen=True, slots=True)
class EndedGoal:
    """What status reports of an ended goal once its full record is dropped (≈ 300 B)."""

    goal_id: str
    state: GoalState
    error_code: ErrorCode
    message: str
    elapsed: float
    index: int
    n_waypoints: int
    distance: float
    max_force_n: float

    active = False

    @classmethod
    def of(cls, rec: GoalRecord) -> EndedGoal:
        assert rec.end_mono is not None, "only ended goals are summarised"
        return cls(rec.goal_id, rec.state, rec.error_code, rec.message,
                   rec.elapsed_s(rec.end_mono), rec.index, rec.n_waypoints, rec.distance,
                   rec.max_force_n)

    def elapsed_s(self, now_mono: float) -> float:
        return self.elapsed


def goal_from_request(req: wire.GoalRequest | wire.GoalRequestV2, *, n_joints: int,
                      service: ServiceConfig) -> Goal:
    """The controller :class:`Goal` of a request (tolerances default to ``service``'s).

    A version 2 pose is turned into wamqp's order here (``object_pose()``); its
    ``tolerance_angle_rad`` is the goal's angle tolerance (``tolerance_theta_rad``)."""
    if req.q is not None and len(req.q) != n_joints:
        raise InvalidJointsError(
            f"has {len(req.q)} entries, the robot has {n_joints} joints", field="q")
    pose = req.object_pose()
    return Goal(
        q_rad=None if req.q is None else np.asarray(req.q, dtype=float),
        object_pose=None if pose is None else np.asarray(pose, dtype=float),
        tolerance_q_rad=req.tolerance_q_rad or service.goal_tolerance_q_rad,
        tolerance_pos_m=req.tolerance_pos_m or service.goal_tolerance_pos_m,
        tolerance_theta_rad=req.tolerance_angle or service.goal_tolerance_theta_rad,
    )


class ObjectClearance:
    """Refuses spatial obstacles that overlap the held object (the goal would have the
    planner start, or end, inside one): coal's distance between the object's shape
    (``object`` of the scene) and each obstacle, at the given poses."""

    def __init__(self, cfg: SceneConfig) -> None:
        from wamqp.model.primitives import primitive_from_config

        self.primitive = primitive_from_config(cfg.object)

    def check(self, obstacles: Sequence[SpatialSpec],
              poses: Sequence[tuple[str, np.ndarray | None]]) -> None:
        """Raise :class:`InvalidGoalError` naming ``obstacles.<i>`` for the first
        obstacle within 0 m of the object at a named pose ``(what, (x, y, z, qx, qy,
        qz, qw))``; poses that are None are skipped."""
        from wamqp.planner.spatial_obstacles import SpatialDistance, SpatialObstacle

        # the planner's coal queries, the object only (no link capsules)
        dist = SpatialDistance([SpatialObstacle.from_spec(ob) for ob in obstacles],
                               np.zeros(0), np.zeros(0), self.primitive)
        for i, ob in enumerate(obstacles):
            for what, pose in poses:
                if pose is None:
                    continue
                d = dist.object_to_obstacle(np.asarray(pose, dtype=float), i)
                if d <= 0.0:
                    raise InvalidGoalError(
                        f"the {ob.shape} overlaps the object at its {what} pose "
                        f"(distance {d * 1e3:.1f} mm)", field=f"obstacles.{i}")


def _as_goal_error(err: WamqpError) -> InvalidGoalError:
    """A controller's verdict on a goal as the reply's error, fields in wire names.

    The controller names its own fields (``q_rad``, ``q.3``, ``object``): they are
    translated to the request's; the class (a joint goal's :class:`InvalidJointsError`)
    is the controller's own.
    """
    head, _, rest = (err.field or "").partition(".")
    wname = (_GOAL_FIELDS.get(head, head) + (f".{rest}" if rest else "")) or "<goal>"
    cls = InvalidJointsError if isinstance(err, InvalidJointsError) else InvalidGoalError
    return cls(err.message, field=wname)


def validate_goals(controller: GoalController, goals: list[Goal]) -> None:
    """Let the controller judge each goal (sizes, limits, workspace); change nothing.

    Uses the controller's side-effect-free ``validate_goal`` when it has one, else
    ``set_goal`` and restores the previous goal. Raises :class:`InvalidGoalError`
    (:class:`InvalidJointsError` for the joint goal) naming the wire field.
    """
    validate = getattr(controller, "validate_goal", None)
    previous = controller.goal
    try:
        for g in goals:
            if validate is not None:
                validate(g)
            else:
                controller.set_goal(g)
    except WamqpError as err:
        raise _as_goal_error(err) from None
    finally:
        if validate is None:
            if previous is not None:
                controller.set_goal(previous)
            else:
                controller.clear_goal()


def describe(rec: GoalRecord) -> str:
    """One line for the ``goal_accepted`` event."""
    parts = []
    if rec.final.q_rad is not None:
        parts.append(f"q={np.round(rec.final.q_rad, 4).tolist()}")
    if rec.final.object_pose is not None:
        parts.append(f"object={np.round(rec.final.object_pose, 4).tolist()}")
    if rec.obstacles:
        parts.append(f"{len(rec.obstacles)} obstacles")
    return f"goal {rec.goal_id}: " + ", ".join(parts) + f", timeout {rec.timeout_s:g} s"


class GoalLifecycle:
    """The goal records and their transitions (see the module docstring).

    ``force_limit_n`` [N]: a measured normal force above it aborts the goal
    (``path_tolerance_violated``); ``solver_failure_ticks`` consecutive failed solves
    abort it (``solver_failure``). The last ``history`` goals are kept in full, the
    last ``ended_history`` ended ones as an :class:`EndedGoal` summary.
    """

    def __init__(self, controller: GoalController, emit: Emit, *, force_limit_n: float,
                 solver_failure_ticks: int, history: int, ended_history: int,
                 clock: Clock = time.monotonic) -> None:
        self.controller = controller
        self.emit = emit
        self.force_limit_n = force_limit_n
        self.solver_failure_ticks = solver_failure_ticks
        self.history = history
        self.ended_history = ended_history
        self.clock = clock
        self.records: OrderedDict[str, GoalRecord] = OrderedDict()
        self.ended: OrderedDict[str, EndedGoal] = OrderedDict()
        self.current: GoalRecord | None = None
        self._last_tick_status: TickStatus | None = None

    # ---------------------------------------------------------------- queries

    def find(self, goal_id: str) -> GoalRecord | EndedGoal | None:
        return self.records.get(goal_id) or self.ended.get(goal_id)

    def lookup(self, goal_id: str) -> GoalRecord | EndedGoal:
        """Goal ``goal_id``, in full or in summary; :class:`UnknownGoalError` if forgotten
        or never known."""
        found = self.find(goal_id)
        if found is None:
            raise UnknownGoalError(f"no goal {goal_id!r}", field="id")
        return found

    def new_record(self, goal_id: str, final: Goal, *, timeout_s: float,
                   obstacles: list[dict[str, Any]] | None = None) -> GoalRecord:
        """A record for a new goal (not yet accepted); the id must be new."""
        if self.find(goal_id) is not None:
            raise InvalidGoalError("goal id already used", field="id")
        return GoalRecord(goal_id=goal_id, final=final, timeout_s=timeout_s,
                          obstacles=list(obstacles or []), accepted_mono=self.clock())

    # ---------------------------------------------------------------- transitions

    def accept(self, rec: GoalRecord, *, planning_start_pose: np.ndarray | None = None) -> None:
        """Make ``rec`` the current goal (preempting the running one): ``planning`` when
        it has obstacles (the caller starts the planner), else tracked at once.

        While it plans, the controller holds the object at ``planning_start_pose`` (the
        measured pose the planner starts from; None: an idle hold) within
        :data:`PLANNING_HOLD_TOLERANCE_M` / ``_RAD``."""
        prev = self.current
        if prev is not None and prev.active:
            self.finish(prev, GoalState.ABORTED, ErrorCode.PREEMPTED,
                        f"preempted by goal {rec.goal_id}")
        self._remember(rec)
        if rec.obstacles:
            self.controller.clear_goal()
            if planning_start_pose is not None:
                hold = Goal(object_pose=np.array(planning_start_pose, dtype=float),
                            tolerance_pos_m=PLANNING_HOLD_TOLERANCE_M,
                            tolerance_theta_rad=PLANNING_HOLD_TOLERANCE_RAD)
                try:
                    self.controller.set_goal(hold)
                except WamqpError as err:  # e.g. beyond the object goal radius: idle hold
                    log.info("goal %s: holding still while planning (%s)", rec.goal_id, err)
            rec.state = GoalState.PLANNING
        else:
            rec.waypoints = [rec.final]
            self.controller.set_goal(rec.final)
        self.emit(Level.INFO, "goal_accepted", describe(rec), rec.goal_id)

    def planned(self, rec: GoalRecord, waypoints: list[Goal]) -> bool:
        """The planner's route for ``rec``: tracked from the first waypoint; False (and
        nothing done) when ``rec`` was canceled or preempted meanwhile."""
        if rec is not self.current or rec.state is not GoalState.PLANNING:
            return False
        rec.waypoints = list(waypoints)
        self.controller.set_goal(rec.waypoints[0])
        return True

    def planning_failed(self, rec: GoalRecord, message: str) -> None:
        self.finish(rec, GoalState.ABORTED, ErrorCode.PLANNING_FAILED, message)

    def cancel(self, goal_id: str | None, *, bridge_alive: bool) -> tuple[str, GoalState]:
        """Cancel goal ``goal_id`` (None: the running one); ``(id, state)`` for the reply.

        An active goal goes ``canceling`` and ends ``canceled`` at the next tick, at once
        when no bridge ticks; an ended goal is answered with its terminal state.
        """
        if goal_id is None:
            rec = self.current
            if rec is None or not rec.active:
                raise UnknownGoalError("no active goal to cancel", field="id")
        else:
            found = self.lookup(goal_id)
            if isinstance(found, EndedGoal):
                return found.goal_id, found.state
            rec = found
        if rec.active and rec.state is not GoalState.CANCELING:
            self.controller.clear_goal()
            rec.state = GoalState.CANCELING
            self.emit(Level.INFO, "goal_canceling", "cancel requested", rec.goal_id)
            if not bridge_alive:
                self.finish(rec, GoalState.CANCELED, ErrorCode.NONE, "canceled")
        return rec.goal_id, rec.state

    def bridge_lost(self, reason: str) -> None:
        """No bridge: the running goal ends (``canceled`` if it was canceling)."""
        rec = self.current
        if rec is None or not rec.active:
            return
        if rec.state is GoalState.CANCELING:
            self.finish(rec, GoalState.CANCELED, ErrorCode.NONE, "canceled")
        else:
            self.finish(rec, GoalState.ABORTED, ErrorCode.BRIDGE_LOST, reason)

    def shutdown(self) -> None:
        rec = self.current
        if rec is not None and rec.active:
            self.finish(rec, GoalState.ABORTED, ErrorCode.SHUTDOWN, "daemon shutting down")

    def finish(self, rec: GoalRecord, state: GoalState, code: ErrorCode, message: str) -> None:
        """Move ``rec`` to the terminal ``state`` (once: an ended goal stays ended)."""
        if not rec.active:
            return
        rec.state, rec.error_code, rec.message = state, code, message
        rec.end_mono = self.clock()
        if rec is self.current:
            self.controller.clear_goal()
        level = Level.INFO if state is not GoalState.ABORTED else Level.WARNING
        self.emit(level, f"goal_{state.value}",
                  f"{state.value}" + (f" ({code.value}): {message}" if code.value else
                                      f": {message}" if message else "")
                  + f" after {rec.elapsed_s(rec.end_mono):.2f} s", rec.goal_id)

    # ---------------------------------------------------------------- ticks

    def advance(self, state: RobotState, diag: Diagnostics) -> None:
        """The life cycle after one controller tick on ``state`` that gave ``diag``."""
        st = diag.status
        rec = self.current
        active = rec is not None and rec.active
        if st is TickStatus.GRASP_UNSETTLED and self._last_tick_status is not st:
            # once on entering, not every tick; a goal is aborted only if it lasts
            self.emit(Level.WARNING, "grasp_unsettled",
                      diag.reason or "grasp rank deficient; holding until it settles",
                      rec.goal_id if rec is not None and active else None)
        self._last_tick_status = st
        if rec is None or not active:
            return
        if rec.state is GoalState.CANCELING:
            self.finish(rec, GoalState.CANCELED, ErrorCode.NONE, "canceled")
            return
        if not rec.waypoints:
            return  # still planning
        if rec.state in (GoalState.ACCEPTED, GoalState.PLANNING):
            rec.state = GoalState.EXECUTING
            rec.start_stamp_s = state.stamp_s
            self.emit(Level.INFO, "goal_executing",
                      f"executing ({len(rec.waypoints)} waypoint(s))", rec.goal_id)
        if (st is not TickStatus.AT_GOAL and rec.start_stamp_s is not None
                and state.stamp_s - rec.start_stamp_s > rec.timeout_s):
            self.finish(rec, GoalState.ABORTED, ErrorCode.GOAL_TOLERANCE_VIOLATED,
                        f"not within tolerance after {rec.timeout_s:g} s "
                        f"(distance {rec.distance:.4g})")
            return
        if st is TickStatus.SOLVER_FAILURE:
            rec.solver_failures += 1
            if rec.solver_failures == 1:
                self.emit(Level.WARNING, "solver_failure", diag.reason or "QP failed; holding",
                          rec.goal_id)
            if rec.solver_failures >= self.solver_failure_ticks:
                self.finish(rec, GoalState.ABORTED, ErrorCode.SOLVER_FAILURE,
                            f"{rec.solver_failures} consecutive failed solves: {diag.reason}")
            return
        rec.solver_failures = 0
        if st is not TickStatus.BAD_INPUT:
            rec.bad_input_ticks = 0
        if math.isfinite(diag.distance_to_goal):
            rec.distance = float(diag.distance_to_goal)
        if self._force_exceeded(rec, state, diag):
            return
        if st is TickStatus.AT_GOAL:
            if rec.index + 1 < len(rec.waypoints):
                rec.index += 1
                self.controller.set_goal(rec.waypoints[rec.index])
                self.emit(Level.INFO, "waypoint_reached",
                          f"waypoint {rec.index}/{len(rec.waypoints)} reached", rec.goal_id)
            else:
                self.finish(rec, GoalState.SUCCEEDED, ErrorCode.NONE,
                            f"within tolerance (distance {diag.distance_to_goal:.4g})")
        elif st is TickStatus.STALLED:
            self.finish(rec, GoalState.ABORTED, ErrorCode.JAM_AVOIDED_NO_PROGRESS,
                        diag.reason or "no jamming-free progress; holding")
        elif st is TickStatus.GRASP_RANK:
            self.finish(rec, GoalState.ABORTED, ErrorCode.GRASP_LOST,
                        diag.reason or "grasp rank deficient; holding")
        elif st is TickStatus.NO_GOAL:
            self.finish(rec, GoalState.ABORTED, ErrorCode.INTERNAL_ERROR,
                        "controller has no goal")
        elif st is TickStatus.BAD_INPUT:
            rec.bad_input_ticks += 1
            if rec.bad_input_ticks == 1:  # once per episode, not once per tick
                self.emit(Level.WARNING, "bad_input",
                          diag.reason or "controller rejected the state; holding", rec.goal_id)

    def _force_exceeded(self, rec: GoalRecord, state: RobotState, diag: Diagnostics) -> bool:
        """Track the goal's largest normal force; abort above ``force_limit_n``."""
        measured = state.contact_forces_n if state.contact_forces_n is not None else diag.forces_n
        if measured is None or not np.size(measured):
            return False
        f_now = float(np.max(np.asarray(measured)[:, 0]))
        if math.isfinite(f_now):
            rec.max_force_n = max(rec.max_force_n, f_now)
        if f_now > self.force_limit_n:
            self.finish(rec, GoalState.ABORTED, ErrorCode.PATH_TOLERANCE_VIOLATED,
                        f"normal force {f_now:.1f} N above {self.force_limit_n:.1f} N")
            return True
        return False

    # ---------------------------------------------------------------- history

    def _remember(self, rec: GoalRecord) -> None:
        self.records[rec.goal_id] = rec
        self.current = rec
        while len(self.records) > self.history:
            old_id, old = next(iter(self.records.items()))
            if old.active:
                break
            del self.records[old_id]
            self.ended[old_id] = EndedGoal.of(old)  # still answered by id, in summary
        while len(self.ended) > self.ended_history:
            old_id, _ = self.ended.popitem(last=False)
            log.info("goal %s forgotten (more than %d ended goals)", old_id, self.ended_history)
