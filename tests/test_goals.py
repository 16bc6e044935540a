"""The goal life cycle without Zenoh: feed goals, ticks and time in; assert transitions,
replies and events."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import SceneConfig
from wamqp.control.types import Diagnostics, Goal, RobotState, TickStatus
from wamqp.exceptions import (
    ErrorCode,
    InvalidGoalError,
    InvalidJointsError,
    PlanningError,
    UnknownGoalError,
)
from wamqp.service import protocol as wire
from wamqp.service.goals import (
    PLANNING_HOLD_TOLERANCE_M,
    EndedGoal,
    GoalLifecycle,
    GoalRecord,
    goal_from_request,
    validate_goals,
)
from wamqp.service.planning import GoalPlanning, plan_waypoints
from wamqp.service.protocol import GoalState, Level

FORCE_LIMIT_N = 30.0
GOAL = Goal(object_pose=np.array([0.0, 0.3, 0.0]))


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class FakeController:
    """Records the goal the life cycle gives it."""

    def __init__(self) -> None:
        self.goal: Goal | None = None
        self.set_calls: list[Goal] = []

    def set_goal(self, goal: Goal) -> None:
        self.goal = goal
        self.set_calls.append(goal)

    def clear_goal(self) -> None:
        self.goal = None


class Rig:
    def __init__(self, history: int = 256, ended_history: int = 16384) -> None:
        self.clock = Clock()
        self.ctrl = FakeController()
        self.events: list[tuple[Level, str, str, str | None]] = []
        self.life = GoalLifecycle(
            self.ctrl, lambda lv, code, msg, gid=None: self.events.append((lv, code, msg, gid)),
            force_limit_n=FORCE_LIMIT_N, solver_failure_ticks=3, history=history,
            ended_history=ended_history, clock=self.clock)

    def codes(self) -> list[str]:
        return [e[1] for e in self.events]

    def goal(self, goal_id: str, *, obstacles: list | None = None,
             timeout_s: float = 5.0) -> GoalRecord:
        rec = self.life.new_record(goal_id, GOAL, timeout_s=timeout_s, obstacles=obstacles)
        self.life.accept(rec)
        return rec

    def tick(self, status: TickStatus, *, stamp_s: float = 0.0, distance: float = 0.1,
             forces: list[list[float]] | None = None, reason: str = "") -> None:
        state = RobotState(stamp_s=stamp_s, q_rad=np.zeros(6),
                           contact_forces_n=None if forces is None else np.asarray(forces))
        self.life.advance(state, Diagnostics(status=status, reason=reason,
                                             distance_to_goal=distance))


def test_accepted_executing_succeeded() -> None:
    r = Rig()
    rec = r.goal("g1")
    assert rec.state is GoalState.ACCEPTED and r.ctrl.goal is GOAL
    r.tick(TickStatus.OK, stamp_s=1.0, distance=0.2)
    assert rec.state is GoalState.EXECUTING and rec.start_stamp_s == 1.0
    r.clock.t += 2.5
    r.tick(TickStatus.AT_GOAL, stamp_s=2.0, distance=0.001)
    assert rec.state is GoalState.SUCCEEDED and rec.error_code is ErrorCode.NONE
    assert r.ctrl.goal is None  # holds afterwards
    assert rec.elapsed_s(r.clock.t + 99) == pytest.approx(2.5)  # frozen at the end
    assert r.codes() == ["goal_accepted", "goal_executing", "goal_succeeded"]


def test_waypoints_are_switched_then_the_last_succeeds() -> None:
    r = Rig()
    rec = r.goal("g1", obstacles=[{"shape": "disc", "center_m": [0, 0], "radius_m": 0.1}])
    assert rec.state is GoalState.PLANNING and r.ctrl.goal is None
    r.tick(TickStatus.NO_GOAL)  # planning: a tick changes nothing
    assert rec.state is GoalState.PLANNING
    wps = [Goal(q_rad=np.full(6, 0.1 * i)) for i in range(3)]
    assert r.life.planned(rec, wps)
    assert r.ctrl.goal is wps[0]
    r.tick(TickStatus.AT_GOAL)
    assert rec.state is GoalState.EXECUTING and rec.index == 1 and r.ctrl.goal is wps[1]
    r.tick(TickStatus.AT_GOAL)
    assert rec.index == 2 and r.ctrl.goal is wps[2]
    r.tick(TickStatus.AT_GOAL)
    assert rec.state is GoalState.SUCCEEDED
    assert r.codes().count("waypoint_reached") == 2


def test_while_planning_the_controller_holds_the_object_at_the_planning_start() -> None:
    r = Rig()
    start = np.array([0.01, 0.31, 0.02])
    rec = r.life.new_record("g1", GOAL, timeout_s=5.0, obstacles=[{"shape": "disc"}])
    r.life.accept(rec, planning_start_pose=start)
    assert rec.state is GoalState.PLANNING
    hold = r.ctrl.goal
    assert hold is not None and hold.q_rad is None and hold is not GOAL
    np.testing.assert_array_equal(hold.object_pose, start)
    assert hold.tolerance_pos_m == PLANNING_HOLD_TOLERANCE_M
    r.tick(TickStatus.STALLED)  # a stalled hold does not end a goal that plans
    assert rec.state is GoalState.PLANNING
    wps = [Goal(q_rad=np.full(6, 0.1))]
    assert r.life.planned(rec, wps) and r.ctrl.goal is wps[0]


def test_a_hold_the_controller_refuses_is_an_idle_hold() -> None:
    r = Rig()

    def refuse(goal: Goal) -> None:
        raise InvalidGoalError("beyond the object goal radius", field="object")

    r.ctrl.set_goal = refuse  # type: ignore[method-assign]
    rec = r.life.new_record("g1", GOAL, timeout_s=5.0, obstacles=[{"shape": "disc"}])
    r.life.accept(rec, planning_start_pose=np.array([0.5, 0.5, 0.0]))
    assert rec.state is GoalState.PLANNING and r.ctrl.goal is None


def test_timeout_counts_bridge_time_from_the_first_tick() -> None:
    r = Rig()
    rec = r.goal("g1", timeout_s=5.0)
    r.tick(TickStatus.OK, stamp_s=10.0)
    r.clock.t += 1000.0  # daemon time does not matter
    r.tick(TickStatus.OK, stamp_s=15.0)
    assert rec.active
    r.tick(TickStatus.OK, stamp_s=15.01)
    assert rec.state is GoalState.ABORTED
    assert rec.error_code is ErrorCode.GOAL_TOLERANCE_VIOLATED


@pytest.mark.parametrize("status,code", [
    (TickStatus.STALLED, ErrorCode.JAM_AVOIDED_NO_PROGRESS),
    (TickStatus.GRASP_RANK, ErrorCode.GRASP_LOST),
    (TickStatus.NO_GOAL, ErrorCode.INTERNAL_ERROR),
])
def test_holding_statuses_abort_with_their_code(status: TickStatus, code: ErrorCode) -> None:
    r = Rig()
    rec = r.goal("g1")
    r.tick(status, reason="because")
    assert rec.state is GoalState.ABORTED and rec.error_code is code
    assert r.events[-1][:2] == (Level.WARNING, "goal_aborted")


@pytest.mark.parametrize("tangential", [[0.0], [0.0, 0.0]], ids=["planar", "spatial"])
def test_force_above_the_limit_aborts_and_the_largest_is_kept(tangential: list[float]) -> None:
    # spatial forces are [f_n, f_t1, f_t2]: the limit is on f_n alone, as planar
    r = Rig()
    rec = r.goal("g1")
    r.tick(TickStatus.OK, forces=[[10.0, *tangential], [20.0, *tangential[:-1], 25.0]])
    assert rec.max_force_n == 20.0 and rec.active
    r.tick(TickStatus.OK, forces=[[FORCE_LIMIT_N + 0.5, *tangential]])
    assert rec.error_code is ErrorCode.PATH_TOLERANCE_VIOLATED


def test_solver_failures_abort_only_when_consecutive() -> None:
    r = Rig()
    rec = r.goal("g1")
    for _ in range(2):
        r.tick(TickStatus.SOLVER_FAILURE)
    r.tick(TickStatus.OK)  # resets the count
    for _ in range(2):
        r.tick(TickStatus.SOLVER_FAILURE)
    assert rec.active
    r.tick(TickStatus.SOLVER_FAILURE)
    assert rec.error_code is ErrorCode.SOLVER_FAILURE
    assert r.codes().count("solver_failure") == 2  # once per episode


def test_grasp_unsettled_has_one_event_on_entering() -> None:
    r = Rig()
    rec = r.goal("g1")
    for _ in range(5):
        r.tick(TickStatus.GRASP_UNSETTLED, reason="rank deficient")
    assert r.codes().count("grasp_unsettled") == 1
    ev = next(e for e in r.events if e[1] == "grasp_unsettled")
    assert ev[0] is Level.WARNING and ev[3] == "g1" and "rank deficient" in ev[2]
    assert rec.active  # unsettled is a hold, not an abort
    r.tick(TickStatus.OK)
    r.tick(TickStatus.GRASP_UNSETTLED)
    assert r.codes().count("grasp_unsettled") == 2  # a new episode


def test_grasp_unsettled_without_a_goal_is_announced_too() -> None:
    r = Rig()
    r.tick(TickStatus.GRASP_UNSETTLED)
    r.tick(TickStatus.GRASP_UNSETTLED)
    assert next(e for e in r.events if e[1] == "grasp_unsettled")[3] is None
    assert r.codes() == ["grasp_unsettled"]


def test_bad_input_holds_with_one_event() -> None:
    r = Rig()
    rec = r.goal("g1")
    for _ in range(4):
        r.tick(TickStatus.BAD_INPUT)
    assert rec.active and r.codes().count("bad_input") == 1


def test_preemption_aborts_the_previous_goal() -> None:
    r = Rig()
    first = r.goal("a")
    second = r.goal("b")
    assert first.error_code is ErrorCode.PREEMPTED and "b" in first.message
    assert r.life.current is second and r.ctrl.goal is GOAL


def test_cancel_ends_at_the_next_tick_or_at_once_without_bridge() -> None:
    r = Rig()
    rec = r.goal("a")
    assert r.life.cancel(None, bridge_alive=True) == ("a", GoalState.CANCELING)
    assert r.ctrl.goal is None
    r.tick(TickStatus.NO_GOAL)
    assert rec.state is GoalState.CANCELED
    # canceling an ended goal answers its terminal state
    assert r.life.cancel("a", bridge_alive=True) == ("a", GoalState.CANCELED)
    rec2 = r.goal("b")
    assert r.life.cancel("b", bridge_alive=False) == ("b", GoalState.CANCELED)
    assert rec2.state is GoalState.CANCELED


def test_cancel_of_nothing_or_unknown_is_unknown_goal() -> None:
    r = Rig()
    with pytest.raises(UnknownGoalError) as info:
        r.life.cancel(None, bridge_alive=True)
    assert info.value.code is ErrorCode.UNKNOWN_GOAL and info.value.field == "id"
    with pytest.raises(UnknownGoalError):
        r.life.cancel("nope", bridge_alive=True)


def test_bridge_lost_aborts_or_completes_a_cancel() -> None:
    r = Rig()
    rec = r.goal("a")
    r.life.bridge_lost("token went away")
    assert rec.error_code is ErrorCode.BRIDGE_LOST and rec.message == "token went away"
    rec2 = r.goal("b")
    r.life.cancel(None, bridge_alive=True)
    r.life.bridge_lost("timeout")
    assert rec2.state is GoalState.CANCELED


def test_every_goal_ends_once() -> None:
    r = Rig()
    rec = r.goal("a")
    r.life.shutdown()
    r.life.bridge_lost("later")
    r.tick(TickStatus.AT_GOAL)
    assert rec.error_code is ErrorCode.SHUTDOWN
    assert sum(c.startswith("goal_") and c not in ("goal_accepted",) for c in r.codes()) == 1


def test_goal_ids_are_unique_and_history_is_summarised() -> None:
    r = Rig(history=2, ended_history=2)
    for i in range(5):
        r.goal(f"g{i}")
        r.life.shutdown()
    assert list(r.life.records) == ["g3", "g4"]
    assert list(r.life.ended) == ["g1", "g2"]  # g0 forgotten
    assert isinstance(r.life.lookup("g2"), EndedGoal) and r.life.find("g0") is None
    with pytest.raises(UnknownGoalError):
        r.life.lookup("g0")  # forgotten
    with pytest.raises(InvalidGoalError) as info:
        r.life.new_record("g4", GOAL, timeout_s=1.0)
    assert info.value.field == "id"


def test_planning_outcomes() -> None:
    r = Rig()
    rec = r.goal("a", obstacles=[{"shape": "disc"}])
    r.life.planning_failed(rec, "no route")
    assert rec.error_code is ErrorCode.PLANNING_FAILED
    # a route for a goal canceled meanwhile is dropped
    rec2 = r.goal("b", obstacles=[{"shape": "disc"}])
    r.life.cancel("b", bridge_alive=True)
    assert not r.life.planned(rec2, [GOAL])
    assert r.ctrl.goal is None


def test_goal_planning_hands_route_or_error_to_done() -> None:
    got: list = []
    inline = GoalPlanning(lambda s, g, o: [g, g], lambda *a: got.append(a),
                          spawn=lambda run, name: run())
    inline.start("key", "n", None, GOAL, [])
    assert got == [("key", [GOAL, GOAL], None)]

    def refuse(s: object, g: Goal, o: list) -> list[Goal]:
        raise InvalidGoalError("boxed in", field="obstacles.0")

    with pytest.raises(PlanningError) as info:
        plan_waypoints(refuse, None, GOAL, [])
    assert info.value.code is ErrorCode.PLANNING_FAILED and info.value.field == "obstacles.0"
    with pytest.raises(PlanningError, match="no waypoints"):
        plan_waypoints(lambda s, g, o: [], None, GOAL, [])


def test_goal_requests_become_goals_with_default_tolerances(cfg: SceneConfig) -> None:
    req = wire.GoalRequest(object=[0.0, 0.3, 0.1])
    g = goal_from_request(req, n_joints=6, service=cfg.service)
    assert g.tolerance_pos_m == cfg.service.goal_tolerance_pos_m
    with pytest.raises(InvalidJointsError) as info:
        goal_from_request(wire.GoalRequest(q=[0.0, 0.1]), n_joints=6, service=cfg.service)
    assert info.value.code is ErrorCode.INVALID_JOINTS and info.value.field == "q"


class Judge(FakeController):
    def validate_goal(self, goal: Goal) -> None:
        if goal.q_rad is not None and goal.q_rad[0] > 1:
            raise InvalidJointsError("outside the limits", field="q.0")
        if goal.object_pose is not None and goal.object_pose[0] > 1:
            raise InvalidGoalError("outside the workspace", field="object")


def test_controller_verdicts_carry_wire_codes_and_names() -> None:
    judge = Judge()
    with pytest.raises(InvalidJointsError) as info:
        validate_goals(judge, [Goal(q_rad=np.full(6, 2.0))])
    assert info.value.code is ErrorCode.INVALID_JOINTS and info.value.field == "q.0"
    with pytest.raises(InvalidGoalError) as info2:
        validate_goals(judge, [Goal(object_pose=np.array([2.0, 0, 0]))])
    assert info2.value.code is ErrorCode.INVALID_GOAL and info2.value.field == "object"
    assert info2.value.message == "outside the workspace"
    assert judge.goal is None and not judge.set_calls  # judged without side effects


class Strict(FakeController):
    """A controller without ``validate_goal``: judges in ``set_goal``, in its own names."""

    def set_goal(self, goal: Goal) -> None:
        if goal.q_rad is not None and goal.q_rad.size != 6:
            raise InvalidJointsError("wrong size", field="q_rad")
        super().set_goal(goal)


def test_set_goal_fallback_restores_the_previous_goal_and_renames_fields() -> None:
    ctrl = Strict()
    ctrl.set_goal(GOAL)
    validate_goals(ctrl, [Goal(q_rad=np.zeros(6))])
    assert ctrl.goal is GOAL
    with pytest.raises(InvalidJointsError) as info:
        validate_goals(ctrl, [Goal(q_rad=np.zeros(2))])
    assert info.value.field == "q"
    assert ctrl.goal is GOAL
