"""Wire protocol: parsing and validation; every malformed message names its field.

Pure unit tests of :mod:`wamqp.service.protocol` (no network, no controller).
"""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wamqp.exceptions import InvalidMessageError
from wamqp.service import protocol as wire

Q6 = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]


def _fields_of(model: type, payload: bytes | str) -> tuple[str | None, str]:
    with pytest.raises(InvalidMessageError) as info:
        wire.decode(model, payload)
    return info.value.field, str(info.value)


# ------------------------------------------------------------------------- round trips


def test_state_round_trip_and_version() -> None:
    msg = wire.StateMsg(seq=3, stamp_s=0.25, q=Q6, dq=[0.0] * 6, object=[0.0, 0.3, 0.1],
                        forces=[[1.0, 0.1]] * 6)
    raw = wire.encode(msg)
    data = json.loads(raw)
    assert data["version"] == wire.PROTOCOL_VERSION
    assert "effort" not in data  # optional fields left out, not sent as null
    assert wire.decode(wire.StateMsg, raw) == msg


@pytest.mark.parametrize("model,kwargs", [
    (wire.CmdMsg, dict(seq=1, stamp_s=1.0, state_seq=0, dq=[0.0], mode="hold")),
    (wire.GoalRequest, dict(object=[0.0, 0.3, 0.0])),
    (wire.GoalReply, dict(goal_id="a", state="accepted")),
    (wire.CancelRequest, dict()),
    (wire.CancelReply, dict(goal_id="a", state="canceling")),
    (wire.ErrorReply, dict(error_code="invalid_goal", message="q: bad", field="q")),
    (wire.StatusRequest, dict(id="a")),
    (wire.StatusMsg, dict(stamp_s=1.0)),
    (wire.EventMsg, dict(stamp_s=1.0, code="x", message="y")),
])
def test_every_message_carries_the_version(model: type, kwargs: dict) -> None:
    raw = wire.encode(model(**kwargs))
    assert json.loads(raw)["version"] == wire.PROTOCOL_VERSION
    assert wire.decode(model, raw) == model(**kwargs)


def test_goal_with_obstacles_round_trip() -> None:
    req = wire.GoalRequest(
        id="g-1", object=[0.01, 0.3, 0.0], tolerance_pos_m=0.002, timeout_s=30.0,
        obstacles=[{"shape": "disc", "center_m": [0.2, 0.4], "radius_m": 0.05},
                   {"shape": "polygon", "vertices_m": [[0, 0], [0.1, 0], [0.1, 0.1]]}],
    )
    again = wire.decode(wire.GoalRequest, wire.encode(req))
    assert again == req
    assert isinstance(again.obstacles[1], wire.PolygonObstacle)


def test_encode_refuses_nan() -> None:
    bad = wire.CmdMsg.model_construct(version=1, seq=0, stamp_s=0.0, state_seq=0,
                                      dq=[math.nan], mode="move")
    with pytest.raises(ValueError):
        wire.encode(bad)


def test_empty_payload_is_an_empty_object() -> None:
    assert wire.decode(wire.CancelRequest, None).id is None
    assert wire.decode(wire.StatusRequest, b"").id is None


# ------------------------------------------------------------------------- malformed

MALFORMED_GOALS = [
    (b"{", "<payload>"),
    (b"[1, 2]", "<payload>"),
    (b"\xff\xfe", "<payload>"),
    (b"{}", "q"),  # neither q nor object
    (b'{"q": [1, NaN, 0, 0, 0, 0]}', "q.1"),
    (b'{"q": [1, Infinity]}', "q.1"),
    (b'{"q": [1e999]}', "q.0"),
    (b'{"q": "abc"}', "q"),
    (b'{"q": [1, "x"]}', "q.1"),
    (b'{"object": [0, 0.3]}', "object"),
    (b'{"object": [0, 0.3, 0, 1]}', "object"),
    (b'{"object": [0, 0.3, NaN]}', "object.2"),
    (b'{"object": [0, 0.3, 0], "colour": "red"}', "colour"),
    (b'{"object": [0, 0.3, 0], "version": 7}', "version"),
    (b'{"object": [0, 0.3, 0], "tolerance_pos_m": -1}', "tolerance_pos_m"),
    (b'{"object": [0, 0.3, 0], "tolerance_q_rad": NaN}', "tolerance_q_rad"),
    (b'{"object": [0, 0.3, 0], "timeout_s": 0}', "timeout_s"),
    (b'{"object": [0, 0.3, 0], "id": "has space"}', "id"),
    (b'{"object": [0, 0.3, 0], "id": ""}', "id"),
    (b'{"object": [0, 0.3, 0], "obstacles": {}}', "obstacles"),
    (b'{"object": [0, 0.3, 0], "obstacles": [{"shape": "star"}]}', "obstacles.0"),
    (b'{"object": [0, 0.3, 0], "obstacles": [{"shape": "disc", "center_m": [0, 0]}]}',
     "obstacles.0.radius_m"),
    (b'{"object": [0, 0.3, 0], "obstacles": [{"shape": "disc", "center_m": [0, 0], '
     b'"radius_m": -0.1}]}', "obstacles.0.radius_m"),
    (b'{"object": [0, 0.3, 0], "obstacles": [{"shape": "disc", "center_m": [0, NaN], '
     b'"radius_m": 0.1}]}', "obstacles.0.center_m.1"),
    (b'{"object": [0, 0.3, 0], "obstacles": [{"shape": "disc", "center_m": [0, 0], '
     b'"radius_m": 0.1, "height": 2}]}', "obstacles.0.height"),
    (b'{"object": [0, 0.3, 0], "obstacles": [{"shape": "polygon", "vertices_m": [[0, 0]]}]}',
     "obstacles.0.vertices_m"),
]


@pytest.mark.parametrize("payload,field", MALFORMED_GOALS)
def test_malformed_goal_names_its_field(payload: bytes, field: str) -> None:
    got, text = _fields_of(wire.GoalRequest, payload)
    assert got == field
    assert text.startswith(f"{field}: ")  # the message names it too


def test_version_mismatch_has_its_own_code() -> None:
    with pytest.raises(InvalidMessageError) as info:
        wire.decode(wire.GoalRequest, b'{"object": [0, 0.3, 0], "version": 2}')
    assert info.value.code == "unsupported_version"


MALFORMED_STATES = [
    (b'{"stamp_s": 0, "q": [0]}', "seq"),
    (b'{"seq": -1, "stamp_s": 0, "q": [0]}', "seq"),
    (b'{"seq": 1.5, "stamp_s": 0, "q": [0]}', "seq"),
    (b'{"seq": 0, "q": [0]}', "stamp_s"),
    (b'{"seq": 0, "stamp_s": NaN, "q": [0]}', "stamp_s"),
    (b'{"seq": 0, "stamp_s": 0}', "q"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0, NaN]}', "q.1"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0], "dq": [Infinity]}', "dq.0"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0], "effort": [null]}', "effort.0"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0], "object": [0, 0]}', "object"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0], "forces": [[1, 2, 3]]}', "forces.0"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0], "forces": [[1, NaN]]}', "forces.0.1"),
    (b'{"seq": 0, "stamp_s": 0, "q": [0], "temperature": 3}', "temperature"),
]


@pytest.mark.parametrize("payload,field", MALFORMED_STATES)
def test_malformed_state_names_its_field(payload: bytes, field: str) -> None:
    assert _fields_of(wire.StateMsg, payload)[0] == field


MALFORMED_CMDS = [
    (b'{"seq": 0, "stamp_s": 0, "state_seq": 0, "dq": [0], "mode": "fast"}', "mode"),
    (b'{"seq": 0, "stamp_s": 0, "state_seq": 0, "dq": [NaN], "mode": "move"}', "dq.0"),
    (b'{"seq": 0, "stamp_s": 0, "dq": [0], "mode": "move"}', "state_seq"),
]


@pytest.mark.parametrize("payload,field", MALFORMED_CMDS)
def test_malformed_command_names_its_field(payload: bytes, field: str) -> None:
    assert _fields_of(wire.CmdMsg, payload)[0] == field


def test_cancel_unknown_key() -> None:
    assert _fields_of(wire.CancelRequest, b'{"goal": "x"}')[0] == "goal"


# ------------------------------------------------------------------------- errors


def test_error_reply_names_the_field_in_message() -> None:
    raw = wire.error_reply(wire.ErrorCode.INVALID_JOINTS, "has 2 entries", "q")
    rep = wire.decode(wire.ErrorReply, raw)
    assert rep.error_code is wire.ErrorCode.INVALID_JOINTS
    assert rep.field == "q"
    assert rep.message == "q: has 2 entries"
    # not prefixed twice
    assert wire.decode(wire.ErrorReply, wire.error_reply("invalid_goal", "q: x", "q")).message \
        == "q: x"


def test_decode_error_tolerates_foreign_payloads() -> None:
    rep = wire.decode_error(b"zenoh: timeout")
    assert rep.error_code is wire.ErrorCode.INTERNAL_ERROR
    assert "timeout" in rep.message


def test_required_error_codes_exist() -> None:
    codes = {c.value for c in wire.ErrorCode}
    for c in ("invalid_goal", "invalid_joints", "path_tolerance_violated",
              "goal_tolerance_violated", "jam_avoided_no_progress", "grasp_lost",
              "bridge_lost", "solver_failure", "planning_unavailable"):
        assert c in codes
    assert {s.value for s in wire.GoalState} == {
        "idle", "accepted", "planning", "executing", "canceling", "succeeded", "canceled",
        "aborted"}
    assert {s for s in wire.GoalState if s.terminal} == {
        wire.GoalState.SUCCEEDED, wire.GoalState.CANCELED, wire.GoalState.ABORTED}


def test_keys_live_under_the_robot_prefix() -> None:
    k = wire.Keys("wam")
    assert k.state == "wamqp/wam/state"
    assert k.alive_bridge == "wamqp/wam/alive/bridge"
    assert k.plan == "wamqp/wam/plan"
    assert all(v.startswith("wamqp/wam") for v in vars(k).values())


# ------------------------------------------------------------------------- fuzz


FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=200))
def test_arbitrary_bytes_never_escape_as_other_errors(data: bytes) -> None:
    for model in (wire.GoalRequest, wire.StateMsg, wire.CmdMsg, wire.CancelRequest,
                  wire.GoalRequestV2, wire.StateMsgV2):
        try:
            wire.decode(model, data)
        except InvalidMessageError as err:
            assert err.field


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                max_size=4),
    max_leaves=12,
)


@pytest.mark.parametrize("model", [wire.GoalRequest, wire.GoalRequestV2])
@FUZZ
@given(data=st.dictionaries(st.sampled_from(["q", "object", "id", "obstacles", "timeout_s",
                                             "tolerance_q_rad", "tolerance_angle_rad",
                                             "version", "junk"]),
                            json_values, max_size=5),
       version=st.sampled_from([None, 1, 2]))
def test_arbitrary_goal_objects_are_accepted_or_name_a_field(model: type, data: dict,
                                                             version: int | None) -> None:
    if version is not None:
        data = {**data, "version": version}
    raw = json.dumps(data).encode()
    try:
        req = wire.decode(model, raw)
    except InvalidMessageError as err:
        assert err.field and str(err).startswith(f"{err.field}: ")
        head = err.field.split(".")[0]
        # a version 2 goal must say its version: a missing one is named too
        assert head in data or head in ("q", "<payload>", "version")
    else:
        assert req.q is not None or req.object is not None
        if req.object is not None and model is wire.GoalRequestV2:
            assert abs(math.hypot(*req.object[3:]) - 1.0) < 1e-12  # renormalised
        wire.encode(req)  # whatever is accepted can be re-encoded (finite)
