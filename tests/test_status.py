"""Tick statistics and status assembly without Zenoh: numbers in, finite status out."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.control.types import Diagnostics, Goal, RobotState, TickStatus
from wamqp.service import protocol as wire
from wamqp.service.goals import EndedGoal, GoalRecord
from wamqp.service.intake import StateIntake
from wamqp.service.protocol import ErrorCode, GoalState
from wamqp.service.stats import P99_REFRESH_S, RING, WARMUP_TICKS, TickStatistics
from wamqp.service.status import status_msg


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


def test_tick_statistics_count_overruns_and_refresh_p99_by_the_clock() -> None:
    clock = Clock()
    ticks = TickStatistics(period_s=0.002, clock=clock)
    for i in range(WARMUP_TICKS):
        ticks.record(0.001 if i % 10 else 0.003)
    s = ticks.snapshot()
    assert s.count == WARMUP_TICKS and s.overruns == WARMUP_TICKS // 10
    assert s.max_s == 0.003 and s.mean_s == pytest.approx(0.0012)
    assert s.p99_s == pytest.approx(0.003)
    for _ in range(RING):  # the ring now holds only these
        ticks.record(0.0005)
    assert ticks.snapshot().p99_s == pytest.approx(0.003)  # cached within the period
    clock.t += P99_REFRESH_S + 0.01
    assert ticks.snapshot().p99_s == pytest.approx(0.0005)


def _status(rec: GoalRecord | EndedGoal | None, current: GoalRecord | None,
            diag: Diagnostics | None, intake: StateIntake, now: float) -> wire.StatusMsg:
    return status_msg(rec, current=current, diag=diag, intake=intake,
                      tick=wire.TickStats(), link_names=["a", "b"], now_mono=now,
                      stamp_s=1.0, seq=4)


def test_idle_status() -> None:
    intake = StateIntake(state_timeout_s=0.1, clock=Clock())
    msg = _status(None, None, None, intake, 0.0)
    assert msg.state is GoalState.IDLE and msg.state_seq == -1 and msg.q is None
    wire.encode(msg)


def test_status_is_finite_and_live_for_the_current_goal() -> None:
    clock = Clock()
    intake = StateIntake(state_timeout_s=0.1, clock=clock)
    intake.admit(RobotState(stamp_s=0.0, q_rad=np.array([np.nan, 1.0]), seq=9,
                            contact_forces_n=np.array([[5.0, 1.0], [np.inf, 0.0]])), clock(), 0)
    intake.revive()
    rec = GoalRecord("g", Goal(q_rad=np.zeros(2)), timeout_s=5.0, accepted_mono=8.0,
                     state=GoalState.EXECUTING, distance=0.5, max_force_n=7.0)
    diag = Diagnostics(status=TickStatus.OK, distance_to_goal=0.25, rho=np.nan,
                       forces_n=np.array([[4.0, 0.5], [np.nan, 0.0]]))
    msg = _status(None, rec, diag, intake, clock())
    assert msg.goal_id == "g" and msg.elapsed_s == pytest.approx(2.0)
    assert msg.distance_to_goal == 0.25  # the controller's, live
    assert msg.forces == [[4.0, 0.5], [0.0, 0.0]] and msg.max_normal_force_n == 4.0
    assert msg.q == [0.0, 1.0] and msg.rho == 0.0 and msg.state_seq == 9
    assert msg.bridge is wire.BridgeHealth.ALIVE and msg.tick_status == "ok"
    wire.encode(msg)  # no NaN reaches the wire


def test_status_of_another_goal_reports_its_own_distance() -> None:
    intake = StateIntake(state_timeout_s=0.1, clock=Clock())
    ended = EndedGoal("old", GoalState.ABORTED, ErrorCode.PREEMPTED, "preempted by goal g",
                      3.0, 0, 1, 0.125, 9.0)
    cur = GoalRecord("g", Goal(q_rad=np.zeros(2)), timeout_s=5.0, accepted_mono=0.0)
    diag = Diagnostics(status=TickStatus.OK, distance_to_goal=0.25)
    msg = _status(ended, cur, diag, intake, 99.0)
    assert msg.goal_id == "old" and msg.distance_to_goal == 0.125
    assert msg.elapsed_s == 3.0 and msg.error_code is ErrorCode.PREEMPTED
