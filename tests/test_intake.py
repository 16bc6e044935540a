"""The state intake without Zenoh: feed states and time in; assert verdicts, counters and
bridge health."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wamqp.control.types import RobotState
from wamqp.exceptions import InvalidMessageError
from wamqp.service.intake import (
    INVALID_EVENT_PERIOD_S,
    REORDER_WINDOW,
    LatestState,
    StateIntake,
    Verdict,
    parse_state,
)
from wamqp.service.protocol import BridgeHealth

TIMEOUT_S = 0.25


class Clock:
    def __init__(self) -> None:
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def st(seq: int, stamp_s: float | None = None) -> RobotState:
    return RobotState(stamp_s=float(seq) * 0.01 if stamp_s is None else stamp_s,
                      q_rad=np.zeros(6), seq=seq)


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def intake(clock: Clock) -> StateIntake:
    return StateIntake(state_timeout_s=TIMEOUT_S, clock=clock)


def feed(intake: StateIntake, state: RobotState, clock: Clock, superseded: int = 0) -> Verdict:
    """What the daemon does with each state: admit, then revive the bridge on use."""
    adm = intake.admit(state, clock(), superseded)
    if adm.verdict is Verdict.USE:
        intake.revive()
        intake.answered()
    return adm.verdict


def test_latest_value_wins_and_counts_superseded(clock: Clock) -> None:
    box = LatestState(clock)
    assert box.take() is None and box.pending_since() is None
    box.put(b"1")
    clock.t += 0.5
    box.put(b"2")
    box.put(b"3")
    assert box.wait(0.0)
    assert box.pending_since() == clock.t
    assert box.take() == (b"3", clock.t, 2)
    assert not box.wait(0.0) and box.take() is None


def test_first_state_is_a_new_stream_and_revives(intake: StateIntake, clock: Clock) -> None:
    adm = intake.admit(st(0), clock(), 0)
    assert adm.verdict is Verdict.USE and adm.new_stream
    assert intake.bridge is BridgeHealth.STALE
    assert intake.revive() and intake.alive and not intake.revive()


def test_duplicates_and_late_copies_are_skipped(intake: StateIntake, clock: Clock) -> None:
    for seq in (5, 6, 7):
        assert feed(intake, st(seq), clock) is Verdict.USE
    assert feed(intake, st(7), clock) is Verdict.SKIP  # duplicate
    assert feed(intake, st(6), clock) is Verdict.SKIP  # late copy
    assert intake.last_seq == 7 and intake.states_skipped == 2


def test_gaps_count_lost_states_not_superseded_ones(intake: StateIntake, clock: Clock) -> None:
    feed(intake, st(1), clock)
    feed(intake, st(10), clock, superseded=3)  # 8 missing, 3 of them superseded here
    assert intake.state_gaps == 5 and intake.states_skipped == 3


def test_far_backward_jump_is_a_new_stream(intake: StateIntake, clock: Clock) -> None:
    feed(intake, st(REORDER_WINDOW + 10), clock)
    adm = intake.admit(st(0), clock(), 0)
    assert adm.verdict is Verdict.USE and adm.new_stream


def test_a_new_token_or_a_stale_bridge_accepts_a_restart(intake: StateIntake,
                                                         clock: Clock) -> None:
    for seq in range(50, 53):
        feed(intake, st(seq), clock)
    intake.token_present()  # a (new) bridge came up: its seq starts over
    adm = intake.admit(st(0, stamp_s=0.0), clock(), 0)
    assert adm.verdict is Verdict.USE and adm.new_stream
    feed(intake, st(3), clock)
    intake.mark_stale()
    assert intake.admit(st(1), clock(), 0).new_stream


def test_newer_seq_with_an_older_stamp_is_refused_once(intake: StateIntake,
                                                       clock: Clock) -> None:
    feed(intake, st(1, stamp_s=5.0), clock)
    adm = intake.admit(st(2, stamp_s=4.0), clock(), 0)
    assert adm.verdict is Verdict.STALE_STAMP
    assert isinstance(adm.error, InvalidMessageError) and adm.error.field == "stamp_s"
    assert intake.admit(st(2, stamp_s=4.0), clock(), 0).verdict is Verdict.SKIP  # once only
    assert intake.last_state is not None and intake.last_state.stamp_s == 5.0


def test_staleness_counts_from_the_later_of_state_and_answer(intake: StateIntake,
                                                             clock: Clock) -> None:
    assert intake.stale_reason() is None  # stale already: nothing to declare
    intake.admit(st(1), clock(), 0)
    intake.revive()
    clock.t += 0.2
    intake.answered()  # a slow tick answered late: the bridge waited for us
    clock.t += 0.2
    assert intake.stale_reason() is None  # 0.2 s since the answer
    assert intake.stale_reason(pending_since=clock.t) is None
    clock.t += 0.1
    reason = intake.stale_reason()
    assert reason is not None and "no fresh state for 0.300 s" in reason
    assert intake.stale_reason(pending_since=clock.t - 0.01) is None  # one waits: fresh
    intake.mark_stale()
    assert intake.bridge is BridgeHealth.STALE and intake.stale_reason() is None


def test_token_gone_is_lost_at_once_and_blocks_revival(intake: StateIntake,
                                                       clock: Clock) -> None:
    feed(intake, st(1), clock)
    intake.token_gone()
    assert intake.stale_reason() == "bridge liveliness token went away"
    intake.mark_stale()
    assert intake.admit(st(2), clock(), 0).verdict is Verdict.USE
    assert not intake.revive()  # states alone do not revive a bridge whose token went
    intake.token_present()
    assert intake.revive()


def test_invalid_state_events_are_rate_limited(intake: StateIntake, clock: Clock) -> None:
    assert intake.invalid()
    assert not intake.invalid()
    clock.t += INVALID_EVENT_PERIOD_S + 0.01
    assert intake.invalid()
    assert intake.invalid_states == 3


def test_age(intake: StateIntake, clock: Clock) -> None:
    assert intake.age_s() is None
    feed(intake, st(1), clock)
    clock.t += 0.125
    assert intake.age_s() == pytest.approx(0.125)


def _raw(**kw: object) -> bytes:
    return json.dumps({"version": 1, "seq": 3, "stamp_s": 1.5, "q": [0.0] * 6, **kw}).encode()


def test_parse_state_checks_sizes_against_the_robot() -> None:
    s = parse_state(_raw(forces=[[1.0, 0.0]] * 4), n_joints=6, n_links=4)
    assert s.seq == 3 and s.contact_forces_n.shape == (4, 2)
    for kw, field in (({"dq": [0.0] * 5}, "dq"), ({"forces": [[1.0, 0.0]]}, "forces")):
        with pytest.raises(InvalidMessageError) as info:
            parse_state(_raw(**kw), n_joints=6, n_links=4)
        assert info.value.field == field
