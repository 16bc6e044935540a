"""One exception hierarchy: every wamqp error carries a wire code from the one list."""

from __future__ import annotations

import importlib
import pkgutil

import pytest

import wamqp
from wamqp import exceptions as ex
from wamqp.service import protocol as wire


def _all_subclasses(cls: type) -> set[type]:
    out: set[type] = set()
    for sub in cls.__subclasses__():
        out |= {sub} | _all_subclasses(sub)
    return out


def _import_all() -> None:
    for mod in pkgutil.walk_packages(wamqp.__path__, "wamqp."):
        if mod.name.startswith(("wamqp.planner", "wamqp.benchmarks")):
            continue  # optional heavy dependencies; none defines an error class
        importlib.import_module(mod.name)


def test_protocol_error_codes_are_the_exceptions_list() -> None:
    assert wire.ErrorCode is ex.ErrorCode


def test_every_error_class_carries_a_listed_code() -> None:
    _import_all()
    classes = _all_subclasses(ex.WamqpError) | {ex.WamqpError}
    for cls in classes:
        assert isinstance(cls.code, ex.ErrorCode), cls
        assert cls.code is not ex.ErrorCode.NONE, cls


@pytest.mark.parametrize("cls,code", [
    (ex.InvalidGoalError, "invalid_goal"), (ex.InvalidJointsError, "invalid_joints"),
    (ex.InvalidMessageError, "invalid_message"),
    (ex.UnsupportedVersionError, "unsupported_version"), (ex.UnknownGoalError, "unknown_goal"),
    (ex.BridgeLostError, "bridge_lost"), (ex.PlanningError, "planning_failed"),
    (ex.PlanningUnavailableError, "planning_unavailable"), (ex.SolverError, "solver_failure"),
    (ex.GraspRankError, "grasp_lost"), (ex.NoAnswerError, "no_answer"),
])
def test_codes(cls: type[ex.WamqpError], code: str) -> None:
    err = cls("what is wrong", field="q.2")
    assert err.code == code and err.field == "q.2" and err.message == "what is wrong"
    assert str(err) == "q.2: what is wrong"
    assert isinstance(err, ex.WamqpError)


def test_subclasses_are_caught_by_their_parents() -> None:
    assert issubclass(ex.InvalidJointsError, ex.InvalidGoalError)
    assert issubclass(ex.UnsupportedVersionError, ex.InvalidMessageError)
    assert issubclass(ex.DaemonUnreachableError, ex.NoAnswerError)
    assert issubclass(ex.GoalRejectedError, ex.RequestError)
    for cls in (ex.NoAnswerError, ex.RequestError):
        assert issubclass(cls, ex.ClientError) and issubclass(cls, ex.WamqpError)


def test_request_error_carries_the_reply() -> None:
    err = ex.GoalRejectedError(ex.ErrorCode.INVALID_JOINTS, "q: has 2 entries", "q")
    assert err.code is ex.ErrorCode.INVALID_JOINTS and err.field == "q"
    assert str(err) == "invalid_joints: q: has 2 entries"
    assert wire.decode_error(wire.error_reply_for(err)).message == "q: has 2 entries"


def test_decode_errors_carry_the_code_of_what_is_wrong() -> None:
    def code(model: type, raw: bytes) -> str:
        with pytest.raises(ex.InvalidMessageError) as info:
            wire.decode(model, raw)
        return info.value.code

    assert code(wire.GoalRequest, b'{"q": [1, "x"]}') == "invalid_joints"
    assert code(wire.GoalRequest, b'{"object": [0, 0]}') == "invalid_goal"
    assert code(wire.GoalRequest, b'{"object": [0, 0.3, 0], "version": 2}') == (
        "unsupported_version")
    assert code(wire.GoalRequest, b"[1]") == "invalid_message"
    assert code(wire.CancelRequest, b'{"junk": 1}') == "invalid_message"


def test_error_reply_of_an_error_round_trips() -> None:
    err = ex.PlanningUnavailableError("no planner", field="obstacles")
    rep = wire.decode_error(wire.error_reply_for(err))
    assert rep.error_code is wire.ErrorCode.PLANNING_UNAVAILABLE
    assert rep.field == "obstacles" and rep.message == "obstacles: no planner"
