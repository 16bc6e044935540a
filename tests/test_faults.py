"""Fault injection against the real daemon process (docs/hardening.md).

Every test starts its own ``wamqp daemon`` on a fresh TCP port on 127.0.0.1 (scouting
off), and stops every process it started by its own handle. Every wait is for the event
it needs, with a generous bound (``wait_for``); what a test asserts does not depend on
the machine's speed — detection delays and rates are measured and logged, not asserted
(the benchmarks report them, with the machine).

* a bridge in this process (the quasi-static plant) that drops, duplicates, delays,
  reorders states and sends stale timestamps: the daemon never acts on a state older
  than one it used, answers a state at most once, commands stay finite, the goal ends;
* a frozen bridge (SIGSTOP) is noticed through the liveliness lease (not the state
  timeout), and the delay is logged;
* the daemon restarted under a running bridge: the bridge's watchdog holds, the new
  daemon comes up idle and completes a goal;
* a goal flood (600 requests sent without waiting for replies, with bad goals): one
  reply each, status and ticks go on during it, the last goal wins, every accepted
  goal ends in a terminal state status reports;
* a daemon told to listen beyond loopback without TLS warns (log + event).
"""

from __future__ import annotations

import itertools
import json
import logging
import random
import re
import signal
import threading
import time
from collections import Counter
from datetime import datetime
from typing import ClassVar

import numpy as np
import pytest
import zenoh
from service_helpers import (
    CFG,
    KEYS,
    Rig,
    lift,
    object_goal,
    reachable,
    serve_hold_after_thaw,
    wait_for,
)

from wamqp.config import SceneConfig
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.launch import loopback_endpoint
from wamqp.sim.quasistatic import QuasiStaticSim

pytestmark = pytest.mark.timeout(300)

log = logging.getLogger(__name__)


class CmdRecorder:
    """Every command on ``…/cmd`` with its arrival time (monotonic [s])."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys = KEYS) -> None:
        self.cmds: list[tuple[float, wire.CmdMsg]] = []
        self.errors: list[str] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(keys.cmd, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        try:
            cmd = wire.decode(wire.CmdMsg, sample.payload.to_bytes())  # strict: finite
        except Exception as err:
            with self._lock:
                self.errors.append(str(err))
            return
        with self._lock:
            self.cmds.append((now, cmd))

    def snapshot(self) -> list[tuple[float, wire.CmdMsg]]:
        with self._lock:
            return list(self.cmds)

    def close(self) -> None:
        self.sub.undeclare()


class EventRecorder:
    """Every ``…/events`` message with its arrival time (monotonic [s])."""

    def __init__(self, session: zenoh.Session, keys: wire.Keys = KEYS) -> None:
        self.events: list[tuple[float, dict]] = []
        self.sub = session.declare_subscriber(
            keys.events,
            lambda s: self.events.append((time.monotonic(), json.loads(s.payload.to_bytes()))))

    def first(self, code: str, after: float = 0.0) -> float | None:
        return next((t for t, e in list(self.events) if e["code"] == code and t >= after), None)

    def close(self) -> None:
        self.sub.undeclare()


# ------------------------------------------------------------------------- faulty bridge


class FaultyBridge:
    """A bridge in the test process: the quasi-static plant at ``rate_hz`` real time,
    applying the latest command, its states published with injected faults.

    Per state (seeded): dropped, duplicated (sent twice), delayed (sent ≈ 6 states
    later), reordered (sent after the next one), or given a stale timestamp (0.5 s
    old); the rest are sent as they are. ``sent`` maps seq → stamp_s of what was sent.
    """

    P: ClassVar[dict[str, float]] = {
        "drop": 0.06, "duplicate": 0.06, "delay": 0.06, "reorder": 0.06, "stale": 0.04}

    def __init__(self, session: zenoh.Session, rate_hz: float = 200.0, seed: int = 1,
                 cfg: SceneConfig = CFG) -> None:
        self.plant = QuasiStaticSim(cfg)
        self.msgs = wire.messages(cfg.dimension)  # the scene's protocol version
        keys = wire.Keys(cfg.robot.name)
        self.dt_s = 1.0 / rate_hz
        self.rng = random.Random(seed)
        self.pub = session.declare_publisher(keys.state, encoding=wire.ENCODING)
        self.token = session.liveliness().declare_token(keys.alive_bridge)
        self.cmd_sub = session.declare_subscriber(keys.cmd, self._on_cmd)
        self.faults: dict[str, list[int]] = {k: [] for k in self.P}
        self.sent: dict[int, float] = {}
        self._dq = np.zeros(self.plant.n_joints)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faulty-bridge", daemon=True)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        try:
            cmd = wire.decode(wire.CmdMsg, sample.payload.to_bytes())
        except Exception:
            return  # CmdRecorder counts these
        with self._lock:
            self._dq = np.asarray(cmd.dq, dtype=float)

    def _payload(self, seq: int, stamp_s: float) -> bytes:
        st = self.plant.measure(stamp_s, seq)
        return wire.encode(self.msgs.state(
            version=self.msgs.version, seq=seq, stamp_s=stamp_s, q=st.q_rad.tolist(),
            dq=st.dq_rad_s.tolist(), effort=st.effort_nm.tolist(),
            object=self.msgs.pose_to_wire(st.object_pose),
            forces=st.contact_forces_n.tolist()))

    def _put(self, seq: int, stamp_s: float, payload: bytes) -> None:
        self.sent.setdefault(seq, stamp_s)
        self.pub.put(payload)

    def _run(self) -> None:
        t0 = time.monotonic()
        delayed: list[tuple[int, int, float, bytes]] = []  # (release at seq, seq, stamp, raw)
        held: tuple[int, float, bytes] | None = None  # reordered: sent after the next one
        seq = 0
        while not self._stop.is_set():
            stamp = time.monotonic() - t0
            kind = "normal"
            r = self.rng.random()
            if seq > 20:  # a clean start, so the daemon has used a state
                acc = 0.0
                for k, p in self.P.items():
                    acc += p
                    if r < acc:
                        kind = k
                        break
            if kind == "stale":
                raw = self._payload(seq, stamp - 0.5)
                self._put(seq, stamp - 0.5, raw)
            else:
                raw = self._payload(seq, stamp)
            if kind != "normal":
                self.faults[kind].append(seq)
            if kind in ("normal", "duplicate"):
                self._put(seq, stamp, raw)
                if kind == "duplicate":
                    self.pub.put(raw)
            elif kind == "delay":
                delayed.append((seq + 6, seq, stamp, raw))
            elif kind == "reorder" and held is None:
                held = (seq, stamp, raw)
            elif kind == "reorder":
                self._put(seq, stamp, raw)
            if held is not None and held[0] != seq:
                self._put(*held)
                held = None
            for item in [d for d in delayed if d[0] <= seq]:
                delayed.remove(item)
                self._put(item[1], item[2], item[3])
            seq += 1
            with self._lock:
                dq = self._dq.copy()
            self.plant.step(dq, self.dt_s)
            self._stop.wait(max(0.0, t0 + seq * self.dt_s - time.monotonic()))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.cmd_sub.undeclare()
        self.token.undeclare()
        self.pub.undeclare()


def test_faulty_state_stream(scene_rig: Rig) -> None:
    """Drops, duplicates, delays, reorders, stale stamps: the daemon never acts on an
    older state than one it used, answers each state at most once, every command is
    finite, a stale stamp is only ever answered with a hold, and the goal ends. (State
    timeout 2 s: a stall of this process's bridge thread on a loaded machine is not the
    fault under test.) The spatial scene (protocol version 2) streams at 100 Hz (its
    plant step takes ≈ 5 ms) toward a lift of 1 cm."""
    _faulty_state_stream(scene_rig)


def _faulty_state_stream(rig: Rig) -> None:
    rig.start_daemon("--state-timeout", "2", "--no-planner")
    session = rig.connect()
    cmds = CmdRecorder(session, rig.keys)
    spatial = rig.cfg.dimension == 3
    bridge = FaultyBridge(session, rate_hz=100.0 if spatial else 200.0, cfg=rig.cfg)
    bridge.start()
    try:
        rig.wait_ready()
        target = reachable() if not spatial else lift(rig.status().object)
        # the lift is done to ≈ 1 mm, the box drifts ≈ 3 mm fore-aft (test_spatial_tick)
        tol = {"tolerance_pos_m": 0.004} if spatial else {}
        ok, rep = rig.goal(id="through-faults", object=target, timeout_s=40, **tol)
        assert ok, rep
        end = rig.wait_terminal("through-faults", 120)
        # the stream goes on after a short goal (the spatial lift: ≈ 80 ticks), so that
        # every kind of fault, and the daemon's answers to it, are in the record
        # (and 200 answers: a loaded daemon answers the latest state and skips the
        # superseded ones, so how many states that takes depends on the machine)
        wait_for(lambda: len(bridge.sent) >= 300 and len(cmds.snapshot()) > 200,
                 what="300 states through the faults and 200 commands back")
        status = rig.status()
        # before the bridge stops: its token going away makes the daemon publish a
        # safety hold naming the last state, which may be a duplicated one
        got = cmds.snapshot()
    finally:
        bridge.stop()
        cmds.close()
    assert not cmds.errors, cmds.errors[:3]
    assert len(got) > 200
    assert all(f for f in bridge.faults.values()), {k: len(v) for k, v in bridge.faults.items()}
    state_seqs = [c.state_seq for _, c in got]
    back = [(a, b) for a, b in itertools.pairwise(state_seqs) if b < a]
    assert not back, f"commands answered an older state after a newer one: {back[:5]}"
    # acted on at most once; a duplicated state answered at most once at all (a safety
    # hold on bridge loss may name the last state again: holds are not answers)
    moves = Counter(c.state_seq for _, c in got if c.mode == "move")
    twice = {s: n for s, n in moves.items() if n > 1}
    assert not twice, f"states acted on more than once: {dict(list(twice.items())[:5])}"
    per_seq = Counter(state_seqs)
    dup_twice = {s: per_seq[s] for s in bridge.faults["duplicate"] if per_seq[s] > 1}
    assert not dup_twice, f"duplicated states answered more than once: {dup_twice}"
    # the states acted on (move commands) go forward in time, too
    moved = [bridge.sent[c.state_seq] for _, c in got if c.mode == "move"]
    assert moved and all(b >= a for a, b in itertools.pairwise(moved))
    stale = set(bridge.faults["stale"])
    for _, c in got:
        assert np.all(np.isfinite(c.dq))
        if c.state_seq in stale:
            assert c.mode == "hold" and not any(c.dq), c
    assert end.state.terminal, end
    assert status.state_gaps > 0 and status.states_skipped > 0, status
    assert 1 <= status.invalid_states <= len(stale), (status.invalid_states, len(stale))
    assert rig.daemon is not None and rig.daemon.alive()
    log.info("faulty stream: %s faults, %d commands, goal %s (%s), gaps %d, skipped %d, "
             "stale-stamp holds %d", {k: len(v) for k, v in bridge.faults.items()}, len(got),
             end.state.value, end.error_code.value, status.state_gaps, status.states_skipped,
             status.invalid_states)


# ------------------------------------------------------------------------- frozen bridge


def test_frozen_bridge_detected_through_liveliness(scene_rig: Rig) -> None:
    """SIGSTOP the bridge while a goal runs; the daemon's state timeout is 30 s, so the
    liveliness lease (wamqp sets 0.5 s) notices: the goal is aborted ``bridge_lost``
    with the liveliness reason, status says ``stale``, a hold is published and nothing
    moves after the event; after each thaw a goal is served. Three freezes; the
    detection delays are logged (≈ the lease on an idle machine), not asserted: they
    measure the machine's load."""
    _frozen_bridge(scene_rig)


def _frozen_bridge(rig: Rig) -> None:
    rig.start_daemon("--state-timeout", "30")
    rig.start_bridge()
    session = rig.connect()
    rig.wait_ready()
    events = EventRecorder(session, rig.keys)
    cmds = CmdRecorder(session, rig.keys)
    detections: list[float] = []
    try:
        for k in range(3):
            gid = f"frozen-{k}"
            ok, rep = rig.goal(id=gid, timeout_s=300, **object_goal(rig, far=True))
            assert ok, rep
            rig.wait_status(lambda s: s.state is wire.GoalState.EXECUTING, goal_id=gid,
                            what=f"{gid} executing")
            assert rig.bridge is not None
            t_stop = time.monotonic()
            rig.bridge.popen.send_signal(signal.SIGSTOP)
            try:
                t_lost = wait_for(lambda t=t_stop: events.first("bridge_lost", t),
                                  what="a bridge_lost event", poll_s=0.005)
                detections.append(t_lost - t_stop)
                st = rig.status(gid)
                assert st.state is wire.GoalState.ABORTED, st
                assert st.error_code is wire.ErrorCode.BRIDGE_LOST, st
                assert st.error_message == "bridge liveliness token went away", st
                assert rig.status().bridge is wire.BridgeHealth.STALE
                # the hold goes out just before the event (it may arrive here after it);
                # nothing moves after it
                wait_for(lambda t=t_stop: any(c.mode == "hold" and not any(c.dq)
                                              for tc, c in cmds.snapshot() if tc >= t),
                         what="the safety hold")
                since = [(t, c) for t, c in cmds.snapshot() if t >= t_stop]
                assert since[-1][1].mode == "hold" and not any(since[-1][1].dq), since
                assert all(c.mode == "hold" for t, c in since if t >= t_lost), since
            finally:
                rig.bridge.popen.send_signal(signal.SIGCONT)
            serve_hold_after_thaw(rig, f"thawed-{k}")
    finally:
        events.close()
        cmds.close()
    log.info("SIGSTOP → bridge_lost: %s s", [round(d, 3) for d in detections])


# ------------------------------------------------------------------------- daemon restart

_WATCHDOG_RE = re.compile(r"^(\S+ \S+) .*watchdog_stop: no fresh command", re.MULTILINE)


def test_daemon_restarted_under_a_running_bridge(scene_rig: Rig) -> None:
    """Kill the daemon mid-goal: the real-time bridge's watchdog stops the joints and
    it keeps publishing; a new daemon on the same endpoint comes up idle (the old goal
    is unknown to it), sees the joints held, accepts a goal and completes it."""
    _daemon_restarted(scene_rig)


def _daemon_restarted(rig: Rig) -> None:
    rig.start_daemon()
    rig.start_bridge("--rate", "100", lockstep=False)
    rig.connect()
    rig.wait_ready()
    ok, rep = rig.goal(id="before-restart", timeout_s=300, **object_goal(rig, far=True))
    assert ok, rep
    rig.wait_status(lambda s: s.state is wire.GoalState.EXECUTING and s.elapsed_s > 0.5,
                    goal_id="before-restart", what="moving")
    assert rig.daemon is not None and rig.bridge is not None
    t_kill = time.time()
    rig.daemon.kill()
    bridge = rig.bridge

    def stop_after_kill() -> float | None:
        # a loaded daemon can have missed the watchdog before the kill too (a stop the
        # bridge recovers from): the stop wanted is the first one after the kill
        for m in _WATCHDOG_RE.finditer(bridge.log()):
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            if t > t_kill:
                return t
        return None

    # its delay is the bridge's watchdog plus this machine's scheduling: logged, not
    # asserted
    t_watchdog = wait_for(stop_after_kill, what="the bridge's watchdog_stop line after "
                          f"the kill (log: {bridge.log_path})")
    log.info("daemon killed → bridge watchdog_stop after %.3f s (watchdog %g s)",
             t_watchdog - t_kill, CFG.sim.watchdog_s)
    assert rig.bridge.alive()
    rig.start_daemon()
    st = rig.wait_ready()
    assert st.state is wire.GoalState.IDLE and st.goal_id == "", st
    ok, rep = rig.query(rig.keys.status, json.dumps({"id": "before-restart"}).encode())
    assert not ok and rep["error_code"] == "unknown_goal", rep
    # held: the states the new daemon sees do not move
    states: list[wire.StateMsg | wire.StateMsgV2] = []
    assert rig.session is not None
    sub = rig.session.declare_subscriber(
        rig.keys.state,
        lambda s: states.append(wire.decode(rig.msgs.state, s.payload.to_bytes())))
    wait_for(lambda: len(states) > 10, what="a dozen states from the held bridge")
    sub.undeclare()
    q = np.asarray([s.q for s in states])
    assert np.abs(q - q[0]).max() < 1e-9 and all(not any(s.dq or []) for s in states)
    ok, rep = rig.goal(id="after-restart", timeout_s=300, **object_goal(rig))
    assert ok, rep
    end = rig.wait_terminal("after-restart", 240)
    assert end.state is wire.GoalState.SUCCEEDED, end
    assert rig.bridge.alive()


# ------------------------------------------------------------------------- goal flood

#: Goal requests sent, and the pace they are sent at (best effort) [Hz].
FLOOD_REQUESTS = 600
FLOOD_RATE_HZ = 300.0
FLOOD_BAD = [
    (b'{"q": [0.5, 1.0]}', "invalid_joints"),
    (b'{"object": [0.5, 0.9, 0.0]}', "invalid_goal"),
    (b'{"object": [0.0, 0.3', "invalid_message"),
    (b'{"object": [0.0, 0.3, 0.0], "version": 2}', "unsupported_version"),
]
#: The spatial scene's (protocol version 2): wrong size, out of the workspace, a
#: quaternion that is not unit, malformed JSON, a version 1 goal.
FLOOD_BAD_SPATIAL = [
    (b'{"version": 2, "q": [0.5, 1.0]}', "invalid_joints"),
    (b'{"version": 2, "object": [1.5, 0.0, 0.4, 1, 0, 0, 0]}', "invalid_goal"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.4, 2, 0, 0, 0]}', "invalid_goal"),
    (b'{"version": 2, "object": [0.55', "invalid_message"),
    (b'{"object": [0.0, 0.3, 0.0]}', "unsupported_version"),
]


def test_goal_flood(scene_rig: Rig) -> None:
    """600 goal requests paced at ≈ 300 a second, one in four malformed or impossible,
    sent without waiting for replies: every request gets exactly one reply (counted
    once each query has finished), bad ones the right error, status messages keep
    coming and the controller keeps ticking during the flood, the last goal is the one
    running, and every accepted goal is reported terminal by id. The achieved request
    rate and the status rate are logged (they measure the machine). The spatial scene's
    bridge runs at 100 Hz (its plant step takes ≈ 5 ms); its goals are version 2 lifts."""
    _goal_flood(scene_rig)


def _goal_flood(rig: Rig) -> None:
    spatial = rig.cfg.dimension == 3
    keys = rig.keys
    rig.start_daemon()
    rig.start_bridge("--rate", "100" if spatial else "200", lockstep=False)
    session = rig.connect()
    start = rig.wait_ready()
    statuses: list[tuple[float, wire.StatusMsg]] = []
    status_sub = session.declare_subscriber(
        keys.status, lambda s: statuses.append(
            (time.monotonic(), wire.decode_status(s.payload.to_bytes()))))
    replies: dict[int, list[tuple[bool, dict]]] = {}
    finished: set[int] = set()
    lock = threading.Lock()

    def send(i: int, payload: bytes) -> None:
        replies[i] = []

        def on_reply(reply: zenoh.Reply) -> None:
            ok = reply.ok is not None
            body = (reply.ok if ok else reply.err).payload.to_bytes()
            with lock:
                replies[i].append((ok, json.loads(body)))

        def on_done() -> None:  # the query is over: no further reply can come
            with lock:
                finished.add(i)

        session.get(keys.goal, zenoh.handlers.Callback(on_reply, on_done), payload=payload,
                    encoding=wire.ENCODING, timeout=60)

    goal_obj = lift(start.object) if spatial else reachable()
    bad_goals = FLOOD_BAD_SPATIAL if spatial else FLOOD_BAD
    version = {"version": 2} if spatial else {}
    sent: dict[int, tuple[str, str]] = {}  # i → (kind, goal id or expected error)
    period_s = 1.0 / FLOOD_RATE_HZ
    t0 = time.monotonic()
    i = 0
    while i < FLOOD_REQUESTS:
        if i % 4 == 3:
            raw, code = bad_goals[(i // 4) % len(bad_goals)]
            sent[i] = ("bad", code)
            send(i, raw)
        else:
            gid = f"flood-{i}"
            sent[i] = ("goal", gid)
            obj = [goal_obj[0], goal_obj[1], goal_obj[2] + 1e-4 * (i % 7), *goal_obj[3:]]
            send(i, json.dumps({**version, "id": gid, "object": obj,
                                "timeout_s": 60}).encode())
        i += 1
        time.sleep(max(0.0, t0 + i * period_s - time.monotonic()))
    t_flood_end = time.monotonic()
    last_goal = next(v for k, v in sorted(sent.items(), reverse=True) if v[0] == "goal")[1]
    def all_finished() -> bool:
        with lock:
            return len(finished) == len(sent)

    wait_for(all_finished, what="every flood query to finish")
    status_sub.undeclare()
    rate = len(sent) / (t_flood_end - t0)
    with lock:
        missing = [k for k in sent if not replies[k]]
        extra = [k for k in sent if len(replies[k]) > 1]
    assert not missing and not extra, (len(missing), len(extra))
    accepted: list[str] = []
    for k, (kind, what) in sent.items():
        ok, body = replies[k][0]
        if kind == "bad":
            assert not ok and body["error_code"] == what, body
        else:
            assert ok and body["goal_id"] == what and body["state"] == "accepted", body
            accepted.append(what)
    # responsive during the flood: status kept coming and the controller kept ticking
    during = [s for t, s in statuses if t0 <= t <= t_flood_end]
    assert len(during) >= 2, len(during)
    assert during[-1].tick.count > during[0].tick.count, (during[0].tick, during[-1].tick)
    status_hz = len(during) / (t_flood_end - t0)
    # the last goal wins; everything accepted before it ended, and status says how
    cur = rig.status()
    assert cur.goal_id == last_goal, cur
    assert cur.state in (wire.GoalState.ACCEPTED, wire.GoalState.EXECUTING,
                         wire.GoalState.SUCCEEDED), cur
    outcomes: Counter[str] = Counter()
    for gid in accepted:
        st = rig.status(gid)
        assert st.goal_id == gid
        if gid != last_goal:  # preempted by the next, or reached before it came
            assert st.state.terminal, st
        outcomes[st.state.value + (f"/{st.error_code.value}" if st.error_code.value else "")] += 1
    ok, rep = rig.query(keys.cancel, json.dumps({"id": last_goal}).encode())
    assert ok, rep
    end = rig.wait_terminal(last_goal)
    assert end.state in (wire.GoalState.CANCELED, wire.GoalState.SUCCEEDED), end
    assert rig.daemon is not None and rig.daemon.alive()
    log.info("goal flood: %d requests in %.2f s (%.0f/s), status %.1f Hz, %d accepted, %s",
             len(sent), t_flood_end - t0, rate, status_hz, len(accepted), dict(outcomes))
    assert outcomes["aborted/preempted"] >= len(accepted) // 2, outcomes
    assert len(accepted) > 256  # beyond the full-record history: summaries answer


# ------------------------------------------------------------------------- default local


@pytest.mark.parametrize(("endpoint", "insecure"), [
    ("tcp/127.0.0.1:7447", False), ("tcp/127.3.2.1:7447", False), ("tcp/[::1]:7447", False),
    ("tcp/localhost:7447", False), ("unixsock-stream//tmp/wamqp.sock", False),
    ("tcp/0.0.0.0:7447", True), ("tcp/[::]:7447", True), ("tcp/192.168.1.20:7447", True),
    ("tcp/robot-pc.lan:7447", True), ("udp/10.0.0.5:7447", True),
    ("tcp/10.0.0.5:7447#iface=eth0", True), ("ws/0.0.0.0:8000", True),
    ("tls/0.0.0.0:7448", False), ("quic/10.0.0.5:7448", False),
])
def test_insecure_listen_endpoints(endpoint: str, insecure: bool) -> None:
    assert zs.insecure_listen_endpoints([endpoint]) == ([endpoint] if insecure else [])
    # what `wamqp daemon --listen ENDPOINT` computes (the config is built, not opened)
    conf = zs.build_config(zs.SessionOptions(mode="peer", listen=[endpoint]))
    assert zs.insecure_listen_endpoints(zs.listen_endpoints(conf)) == (
        [endpoint] if insecure else [])


def test_insecure_listen_warns_in_log_and_events(caplog: pytest.LogCaptureFixture) -> None:
    """The warning path of the daemon (in process, its session on loopback, told its
    listener is ``tcp/0.0.0.0:7447``): a WARNING log line and an ``insecure_listen``
    event, repeated while it runs."""
    from wamqp.control.controller import Controller
    from wamqp.service.daemon import Daemon, DaemonOptions

    ep = loopback_endpoint()
    dsess = zs.open_session(zs.SessionOptions(mode="peer", listen=[ep]))
    csess = None
    events: list[dict] = []
    daemon = Daemon(CFG, Controller(CFG), dsess, DaemonOptions.from_config(
        CFG, insecure_listen=["tcp/0.0.0.0:7447"], insecure_warning_period_s=0.3))
    try:
        csess = zs.open_session(zs.SessionOptions(mode="client", connect=[ep]))
        sub = csess.declare_subscriber(
            KEYS.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        with caplog.at_level(logging.WARNING, logger="wamqp.service.daemon"):
            daemon.start()
            wait_for(lambda: any(e["code"] == "insecure_listen" for e in events),
                     what="an insecure_listen event")
        sub.undeclare()
    finally:
        daemon.stop()
        zs.close_session(csess)
        zs.close_session(dsess)
    warn = [e for e in events if e["code"] == "insecure_listen"]
    assert warn and warn[0]["level"] == "warning", events
    assert "tcp/0.0.0.0:7447" in warn[0]["message"] and "WITHOUT TLS" in warn[0]["message"]
    assert any(r.levelno == logging.WARNING and "insecure_listen" in r.getMessage()
               for r in caplog.records)


def test_loopback_daemon_does_not_warn(rig: Rig) -> None:
    """``wamqp daemon --listen tcp/127.0.0.1:PORT``: no insecure-listen warning."""
    rig.start_daemon()
    rig.connect()
    rig.wait_status(lambda s: True, what="daemon up")
    assert rig.daemon is not None
    log_text = rig.daemon.log()
    assert "daemon_started" in log_text
    assert "insecure_listen" not in log_text and "WITHOUT TLS" not in log_text
