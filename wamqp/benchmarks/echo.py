"""The latency floor: a raw zenoh-python echo of the daemon's real-time topics.

It stands where the daemon stands (a ``peer`` session listening on the endpoint the
bridge connects to) and answers every ``…/state`` sample from the Zenoh callback
thread with a command-shaped ``…/cmd`` sample (``mode`` ``hold``, zero ``dq``,
``state_seq`` = the state's ``seq``), published with the daemon's publisher options
(express, real-time priority, congestion control drop). No validation, no controller,
no thread hand-off: only ``json.loads`` to read ``seq`` and ``json.dumps`` to write the
reply, the least a JSON service can do. ``wamqp bench latency`` runs it beside the
daemon so that the daemon's figures come with the floor of the same minute.

Run as ``wamqp bench echo --listen tcp/127.0.0.1:PORT --robot wam
--joints 6`` (until SIGINT/SIGTERM).
"""

from __future__ import annotations

import argparse
import itertools
import json
import signal
import sys
import time
from collections.abc import Sequence
from types import FrameType

import zenoh

from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs


class Echo:
    """Answer ``keys.state`` on ``keys.cmd`` (see the module docstring)."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys, *, n_joints: int) -> None:
        self._zeros = [0.0] * n_joints
        self._seq = itertools.count()
        self._pub = session.declare_publisher(
            keys.cmd, encoding=wire.ENCODING, express=True, priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP)
        self._sub = session.declare_subscriber(keys.state, self._on_state)
        self._token = session.liveliness().declare_token(keys.alive_daemon)

    def _on_state(self, sample: zenoh.Sample) -> None:
        state_seq = json.loads(sample.payload.to_bytes())["seq"]
        self._pub.put(json.dumps({
            "version": wire.PROTOCOL_VERSION, "seq": next(self._seq), "stamp_s": time.time(),
            "state_seq": state_seq, "dq": self._zeros, "mode": "hold"}))

    def close(self) -> None:
        for ent in (self._token, self._sub, self._pub):
            ent.undeclare()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wamqp bench echo",
                                description=__doc__.splitlines()[0])
    p.add_argument("--listen", required=True, metavar="ENDPOINT")
    p.add_argument("--robot", default="wam", help="robot name (key prefix wamqp/<robot>)")
    p.add_argument("--joints", type=int, required=True, help="joints in the reply's dq")
    args = p.parse_args(argv)
    # a plain flag polled by the main thread (no lock taken in a signal handler)
    stop = {"signal": 0}

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        stop["signal"] = signum

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _on_signal)
    session = zs.open_session(zs.SessionOptions(mode="peer", listen=[args.listen]))
    echo = Echo(session, wire.Keys(args.robot), n_joints=args.joints)
    try:
        while not stop["signal"]:
            time.sleep(0.1)
    finally:
        echo.close()
        zs.close_session(session)
    return 0


if __name__ == "__main__":
    sys.exit(main())
