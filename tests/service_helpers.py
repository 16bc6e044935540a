"""Shared helpers of the service tests: waits for events, and a daemon/bridge rig.

Every process is started by a test on a fresh TCP port on 127.0.0.1 (multicast
scouting off, :mod:`wamqp.service.launch`) and stopped by its own handle. Every wait is
for the event the test needs (:func:`wait_for`), with a generous timeout that only
bounds a failure — never a guessed sleep — so a slow or loaded machine changes how
long the suite takes, not its verdict.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import zenoh

from wamqp import scenarios
from wamqp.config import data_dir, default_config_path, load_config
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.launch import (
    DAEMON_LISTEN_WAIT_S,
    Child,
    connect_when_listening,
    free_loopback_port,
)

CFG = load_config(default_config_path())
KEYS = wire.Keys(CFG.robot.name)
#: The spatial default scene (protocol version 2) and its keys.
SPATIAL_SCENE = data_dir() / "spatial" / "baxter_box.toml"
PY = sys.executable
#: Freshness limit of the rig's daemon [s]: long, so that a bridge starved of CPU for a
#: moment on a loaded machine is not a spurious bridge loss (with 0.5 s, a loaded run of
#: test_plan_query lost its bridge). Tests of a loss wait for its event, however long.
STATE_TIMEOUT_S = 5.0
#: Default bound of a wait for an event [s]: long enough for a loaded 2-core machine,
#: only reached when the event does not come (then the test fails saying what it awaited).
WAIT_S = 60.0

# The rig's names for the launch helpers (other test modules import them from here).
free_port = free_loopback_port
Proc = Child

T = TypeVar("T")


def wait_for(predicate: Callable[[], T], *, timeout_s: float = WAIT_S, what: str,
             poll_s: float = 0.02, on_retry: Callable[[], None] | None = None) -> T:
    """Poll ``predicate()`` until it returns something truthy; return that value.

    ``what`` names the awaited event in the ``AssertionError`` raised after
    ``timeout_s`` (a bound for failures, not a guess of how long success takes).
    ``on_retry`` runs before every poll (e.g. re-send a sample a late subscription or
    a superseding stream may have missed).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        if on_retry is not None:
            on_retry()
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


class Rig:
    """Daemon + bridge + a client session of one test; ``config`` (default: the default
    scene) is passed to both processes, and goals are sent in its protocol version."""

    def __init__(self, log_dir: Path, config: Path | None = None) -> None:
        self.log_dir = log_dir
        self.config = config
        self.cfg = CFG if config is None else load_config(config)
        self.keys = wire.Keys(self.cfg.robot.name)
        self.msgs = wire.messages(self.cfg.dimension)
        self._config_args = [] if config is None else ["--config", str(config)]
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.procs: list[Child] = []
        self.session: zenoh.Session | None = None
        self.daemon: Child | None = None
        self.bridge: Child | None = None

    # processes
    def start_daemon(self, *extra: str) -> Child:
        self.daemon = self._start("daemon", [
            "daemon", *self._config_args, "--listen", self.endpoint,
            "--state-timeout", str(STATE_TIMEOUT_S), *extra])
        return self.daemon

    def serve(self, *daemon_args: str) -> wire.StatusMsg:
        """Daemon (with ``daemon_args``) + lockstep bridge + session; the first ready
        status."""
        self.start_daemon(*daemon_args)
        self.start_bridge()
        self.connect()
        return self.wait_ready()

    def start_bridge(self, *extra: str, lockstep: bool = True, program: str = "sim") -> Child:
        """``wamqp <program>`` (``sim`` or ``mujoco``) on the rig's scene and endpoint."""
        args = [program, *self._config_args, "--connect", self.endpoint, *extra]
        if lockstep:
            args.append("--lockstep")
        self.bridge = self._start("bridge", args)
        return self.bridge

    def _start(self, name: str, args: list[str]) -> Child:
        p = Child(args, self.log_dir / f"{name}-{time.monotonic_ns()}.log", name)
        self.procs.append(p)
        return p

    def connect(self) -> zenoh.Session:
        """A client session, once the daemon listens (after its first compile, which
        can take minutes); fails at once, with its log, if the daemon has died."""
        if self.daemon is None:  # a daemon the test started itself
            self.session = zs.open_session(zs.SessionOptions(
                mode="client", connect=[self.endpoint],
                connect_timeout_s=DAEMON_LISTEN_WAIT_S))
        else:
            self.session = connect_when_listening(self.endpoint, self.daemon)
        return self.session

    def close(self) -> None:
        zs.close_session(self.session)
        for p in reversed(self.procs):
            p.stop()

    # queries
    def query(self, key: str, payload: bytes | None, timeout_s: float = 30.0) -> tuple[bool, dict]:
        assert self.session is not None
        kw: dict = {"timeout": timeout_s}
        if payload is not None:
            kw.update(payload=payload, encoding=wire.ENCODING)
        for reply in self.session.get(key, **kw):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            return False, json.loads(reply.err.payload.to_bytes())
        raise AssertionError(f"no reply on {key}")

    def goal(self, **fields: object) -> tuple[bool, dict]:
        if self.msgs.version != wire.PROTOCOL_VERSION:
            fields = {"version": self.msgs.version, **fields}
        return self.query(self.keys.goal, json.dumps(fields).encode())

    def status(self, goal_id: str | None = None) -> wire.StatusMsg:
        payload = json.dumps({"id": goal_id}).encode() if goal_id else None
        ok, data = self.query(self.keys.status, payload)
        assert ok, data
        return self.msgs.status.model_validate(data)

    def wait_status(self, pred: Callable[[wire.StatusMsg], bool], timeout_s: float = WAIT_S,
                    goal_id: str | None = None, what: str = "") -> wire.StatusMsg:
        last: list[wire.StatusMsg] = []

        def poll() -> wire.StatusMsg | None:
            with contextlib.suppress(AssertionError):
                st = self.status(goal_id)
                last[:] = [st]
                return st if pred(st) else None
            return None

        try:
            return wait_for(poll, timeout_s=timeout_s, what=what, poll_s=0.1)
        except AssertionError as err:
            raise AssertionError(f"{err}: last status {last[0] if last else None}") from None

    def wait_ready(self, timeout_s: float = WAIT_S) -> wire.StatusMsg:
        return self.wait_status(lambda s: s.bridge is wire.BridgeHealth.ALIVE, timeout_s,
                                what="daemon up and bridge alive")

    def wait_terminal(self, goal_id: str, timeout_s: float = WAIT_S) -> wire.StatusMsg:
        return self.wait_status(lambda s: s.state.terminal, timeout_s, goal_id,
                                what=f"goal {goal_id} to end")


def serve_hold_after_thaw(rig: Rig, prefix: str) -> list[str]:
    """After SIGCONT of a stopped bridge, send hold goals (the measured ``q``) until one
    succeeds; return the goal ids tried.

    A thawed bridge may still be running on a link whose lease the daemon already let
    lapse: it then drops the link and reconnects, so the daemon can see ``alive``,
    ``stale`` (token gone), ``alive`` — before a goal is accepted or while it runs.
    Every goal refused or aborted on the way must say ``bridge_lost``.
    """
    attempts: list[str] = []

    def served() -> bool:
        st = rig.wait_ready()
        goal_id = f"{prefix}-{len(attempts)}"
        attempts.append(goal_id)
        ok, rep = rig.goal(id=goal_id, q=st.q)
        if not ok:
            assert rep["error_code"] == "bridge_lost", rep
            return False
        end = rig.wait_terminal(goal_id)
        if end.state is wire.GoalState.SUCCEEDED:
            return True
        assert end.error_code is wire.ErrorCode.BRIDGE_LOST, end
        return False

    wait_for(served, what=f"a goal ({prefix}) served after SIGCONT", poll_s=0.2)
    return attempts


def reachable() -> list[float]:
    return [float(v) for v in scenarios.reachable_object_goal(CFG).object_pose]


def squeeze() -> list[float]:
    return [float(v) for v in scenarios.squeeze_goal(CFG).q_rad]


def lift(wire_pose: list[float] | None, dz_m: float = 0.01) -> list[float]:
    """A spatial goal ``dz_m`` [m] above the measured wire pose ``[x, y, z, qw, qx, qy,
    qz]`` (same orientation): the spatial counterpart of :func:`reachable`."""
    assert wire_pose is not None and len(wire_pose) == 7, wire_pose
    return [wire_pose[0], wire_pose[1], wire_pose[2] + dz_m, *wire_pose[3:]]


def object_goal(rig: Rig, *, far: bool = False) -> dict:
    """An object goal the rig's scene reaches (keys of a goal request): planar, the
    reachable one; spatial, a lift from the measured pose (4 cm when ``far``: a goal
    that runs a while; 4 mm tolerance, the box drifting ≈ 3 mm fore-aft in the lift)."""
    if rig.cfg.dimension == 2:
        return {"object": reachable()}
    return {"object": lift(rig.status().object, 0.04 if far else 0.01),
            "tolerance_pos_m": 0.004}
