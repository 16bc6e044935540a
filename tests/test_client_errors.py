"""The client's errors are the package's: error replies and silence, without a daemon."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from wamqp import exceptions as ex
from wamqp.service import client
from wamqp.service import protocol as wire


class Payload:
    def __init__(self, raw: bytes) -> None:
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


class FakeSession:
    """``session.get`` answering with the given replies (none: silence)."""

    def __init__(self, *replies: SimpleNamespace) -> None:
        self.replies = list(replies)

    def get(self, key: str, **kwargs: object) -> list[SimpleNamespace]:
        return self.replies


def _err(raw: bytes) -> SimpleNamespace:
    return SimpleNamespace(ok=None, err=SimpleNamespace(payload=Payload(raw)))


def test_silence_is_daemon_unreachable() -> None:
    with pytest.raises(ex.DaemonUnreachableError) as info:
        client.request(FakeSession(), "wamqp/wam/status", None, 0.5)
    assert info.value.code is ex.ErrorCode.NO_ANSWER
    assert isinstance(info.value, ex.NoAnswerError | ex.ClientError)


def test_error_reply_carries_code_and_field() -> None:
    raw = wire.error_reply(wire.ErrorCode.INVALID_JOINTS, "has 2 entries", "q")
    with pytest.raises(ex.GoalRejectedError) as info:
        client.request(FakeSession(_err(raw)), "wamqp/wam/goal", b"{}",
                       rejected=ex.GoalRejectedError)
    err = info.value
    assert err.code is ex.ErrorCode.INVALID_JOINTS and err.field == "q"
    assert str(err) == "invalid_joints: q: has 2 entries"
    with pytest.raises(ex.RequestError) as plain:
        client.request(FakeSession(_err(raw)), "wamqp/wam/cancel", b"{}")
    assert type(plain.value) is ex.RequestError


def test_foreign_error_payload_is_internal_error() -> None:
    with pytest.raises(ex.RequestError) as info:
        client.request(FakeSession(_err(b"zenoh: timeout")), "k", None)
    assert info.value.code is ex.ErrorCode.INTERNAL_ERROR and info.value.field is None


def test_ok_reply_is_returned() -> None:
    ok = SimpleNamespace(ok=SimpleNamespace(payload=Payload(b'{"x": 1}')), err=None)
    assert client.request(FakeSession(ok), "k", None) == b'{"x": 1}'
