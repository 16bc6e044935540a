"""The wire's fast paths give the same bytes, the same messages and the same errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from wamqp.exceptions import InvalidMessageError
from wamqp.service import protocol as wire


def test_encode_cmd_writes_the_bytes_of_the_model() -> None:
    rng = np.random.default_rng(0)
    for i in range(500):
        dq = (rng.uniform(-3, 3, 6) * 10.0 ** rng.integers(-20, 20, 6)).tolist()
        if i % 7 == 0:
            dq = [0.0, -0.0, 1.0, 1e-300, 5e300, 0.1]
        kw = {"seq": int(rng.integers(0, 10**12)), "stamp_s": float(rng.uniform(0, 2e9)),
              "state_seq": int(rng.integers(0, 10**9)), "dq": dq,
              "mode": "hold" if i % 3 else "move"}
        assert wire.encode_cmd(**kw) == wire.encode(wire.CmdMsg(**kw))


@pytest.mark.parametrize("bad", [{"dq": [math.nan] * 6}, {"stamp_s": math.inf},
                                 {"mode": "run"}])
def test_encode_cmd_refuses_what_the_model_refuses(bad: dict) -> None:
    kw = {"seq": 1, "stamp_s": 2.0, "state_seq": 3, "dq": [0.0] * 6, "mode": "move", **bad}
    with pytest.raises(ValueError):
        wire.encode_cmd(**kw)


def test_state_and_cmd_encode_like_model_dump() -> None:
    msgs = [wire.StateMsg(seq=4, stamp_s=0.5, q=[0.1, 0.2], dq=[0.0, 1.0],
                          forces=[[1.0, 0.5], [0.0, 0.0]]),
            wire.StateMsg(seq=0, stamp_s=0.0, q=[], object=[0.0, 0.3, -0.1], effort=[1.5]),
            wire.CmdMsg(seq=9, stamp_s=1.25, state_seq=8, dq=[0.5], mode="move")]
    for m in msgs:
        ref = json.dumps(m.model_dump(mode="json", exclude_none=True), allow_nan=False,
                         separators=(",", ":")).encode()
        assert wire.encode(m) == ref


PAYLOADS = [
    b'{"seq": 3, "stamp_s": 0.25, "q": [0, 1.5, 2], "forces": [[1, 0.5]]}',
    b'{"seq": 3, "stamp_s": "0.25", "q": ["1.5"]}',  # pydantic's lax coercions
    b'{"seq": 3.0, "stamp_s": 1, "q": [], "object": [0, 0, 0]}',
    b'{"seq": -1, "stamp_s": 0.0, "q": []}',
    b'{"seq": 1, "stamp_s": NaN, "q": []}',
    b'{"seq": 1, "stamp_s": 0.0, "q": [Infinity]}',
    b'{"seq": 1, "stamp_s": 0.0, "q": [], "extra": 1}',
    b'{"seq": 1, "stamp_s": 0.0}',
    b'{"seq": 1, "stamp_s": 0.0, "q": [], "version": 2}',
    b'{"seq": 1, "stamp_s": 0.0, "q": [], "object": [0, 0]}',
    b'{"seq": 1, "stamp_s": 0.0, "q": [], "forces": [[1, 2, 3]]}',
    b'{"seq": true, "stamp_s": 0.0, "q": []}',
    b'[1, 2]', b'not json', b'{"seq": 1, "stamp_s": 0.0, "q": [1,]}', b'\xff\xfe',
    b'{"seq": 1, "seq": 2, "stamp_s": 0.0, "q": []}',
]


@pytest.mark.parametrize("payload", PAYLOADS)
@pytest.mark.parametrize("model", [wire.StateMsg, wire.CmdMsg, wire.GoalRequest])
def test_decode_accepts_and_refuses_as_before(model: type, payload: bytes) -> None:
    try:
        expected = wire.decode_loaded(model, payload)
    except InvalidMessageError as err:
        with pytest.raises(InvalidMessageError) as got:
            wire.decode(model, payload)
        assert (type(got.value), got.value.message, got.value.field, got.value.code) == (
            type(err), err.message, err.field, err.code)
    else:
        assert wire.decode(model, payload) == expected
