"""End to end: the real daemon and the real simulated bridge as separate processes.

Every test starts its own ``wamqp daemon`` (Zenoh peer listening on a fresh TCP port
on 127.0.0.1, multicast scouting off) and ``wamqp sim`` (client, lockstep unless the
test needs real time), talks to them from a Zenoh client session in the test
process, and stops every process it started by its own handle. Every wait is for the
event the test needs (``wait_for``, ``Rig.wait_status``) with a generous bound; no
verdict depends on how fast the machine is (issue 13).

Runtime on 2 cores: dominated by the controller tick (a few ms) in lockstep; see the
module's ``pytest --durations`` figures in the report of issue 3.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import threading
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest
import zenoh
from service_helpers import (
    CFG,
    KEYS,
    PY,
    STATE_TIMEOUT_S,
    WAIT_S,
    Rig,
    lift,
    object_goal,
    reachable,
    serve_hold_after_thaw,
    squeeze,
    wait_for,
)

from wamqp import scenarios
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.launch import loopback_endpoint

pytestmark = pytest.mark.timeout(300)


@pytest.fixture
def running(rig: Rig) -> Rig:
    """Daemon + lockstep bridge, ready."""
    rig.serve()
    return rig


@pytest.fixture
def served(scene_rig: Rig) -> Rig:
    """Daemon + lockstep bridge, ready, on the planar default scene (protocol v1) or
    the spatial Baxter scene (v2)."""
    scene_rig.serve()
    return scene_rig


class StateRecorder:
    """Subscribes to the bridge's ``…/state`` and keeps the true contact forces."""

    def __init__(self, session: zenoh.Session) -> None:
        self.forces: list[np.ndarray] = []
        self.dq: list[np.ndarray] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(KEYS.state, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        msg = wire.decode(wire.StateMsg, sample.payload.to_bytes())
        with self._lock:
            if msg.forces is not None:
                self.forces.append(np.asarray(msg.forces))
            if msg.dq is not None:
                self.dq.append(np.asarray(msg.dq))

    def close(self) -> None:
        self.sub.undeclare()


# ------------------------------------------------------------------------- goals


def test_reachable_goal_succeeds_via_cli(running: Rig) -> None:
    x, y, th = reachable()
    out = subprocess.run(
        [PY, "-m", "wamqp.cli", "goal", "--object", str(x), str(y), str(th), "--wait",
         "--no-progress", "--connect", running.endpoint, "--id", "reach-1"],
        capture_output=True, text=True, timeout=240,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "succeeded" in out.stdout
    st = running.status("reach-1")
    assert st.state is wire.GoalState.SUCCEEDED and st.error_code is wire.ErrorCode.NONE
    assert CFG.grasp.force_min_n <= st.goal_max_normal_force_n <= CFG.grasp.force_max_n


def test_squeeze_goal_aborts_without_jamming(running: Rig) -> None:
    rec = StateRecorder(running.session)
    try:
        ok, rep = running.goal(id="squeeze-1", q=squeeze(), timeout_s=120)
        assert ok, rep
        st = running.wait_terminal("squeeze-1", 240)
    finally:
        rec.close()
    assert st.state is wire.GoalState.ABORTED, st
    assert st.error_code is wire.ErrorCode.JAM_AVOIDED_NO_PROGRESS, st
    f = np.asarray(rec.forces)[:, :, 0]  # (T, links) true normal forces from the bridge
    touching = f[0] > 0
    assert touching.sum() >= 2
    assert f.max() <= CFG.grasp.force_max_n, f"max normal force {f.max():.2f} N"
    assert f[:, touching].min() >= CFG.grasp.force_min_n, f"min {f[:, touching].min():.2f} N"
    assert running.daemon is not None and running.daemon.alive()


def test_cancel_and_preemption(served: Rig) -> None:
    running = served
    far = object_goal(running, far=True)
    ok, rep = running.goal(id="first", timeout_s=300, **far)
    assert ok and rep["state"] == "accepted", rep
    running.wait_status(lambda s: s.state is wire.GoalState.EXECUTING, goal_id="first",
                        what="first executing")
    # preemption: the running goal ends aborted/preempted, the new one runs
    ok, rep = running.goal(id="second", timeout_s=300, **far)
    assert ok, rep
    first = running.status("first")
    assert first.state is wire.GoalState.ABORTED
    assert first.error_code is wire.ErrorCode.PREEMPTED
    running.wait_status(lambda s: s.state is wire.GoalState.EXECUTING, goal_id="second",
                        what="second executing")
    # cancel the running goal
    ok, rep = running.query(running.keys.cancel, b"{}")
    assert ok and rep["goal_id"] == "second", rep
    assert rep["state"] in ("canceling", "canceled")
    st = running.wait_terminal("second")
    assert st.state is wire.GoalState.CANCELED
    # nothing left to cancel: an error reply naming the field
    ok, rep = running.query(running.keys.cancel, b"{}")
    assert not ok and rep["error_code"] == "unknown_goal" and rep["field"] == "id"
    ok, rep = running.query(running.keys.cancel, b'{"id": "nope"}')
    assert not ok and rep["error_code"] == "unknown_goal"
    # a goal that cannot make it in time ends goal_tolerance_violated
    ok, rep = running.goal(id="hurried", timeout_s=0.2, **far)
    assert ok, rep
    st = running.wait_terminal("hurried")
    assert st.state is wire.GoalState.ABORTED
    assert st.error_code is wire.ErrorCode.GOAL_TOLERANCE_VIOLATED, st
    # every accepted goal is accounted for, in a terminal state
    for gid in ("first", "second", "hurried"):
        assert running.status(gid).state.terminal
    assert running.status().bridge is wire.BridgeHealth.ALIVE


BAD_GOALS = [
    (b'{"object": [0.0, 0.3', "invalid_message", "<payload>"),
    (b'{"q": [0.5, NaN, 0, 0, 0, 0]}', "invalid_joints", "q.1"),
    (b'{"object": [0.0, 0.3, NaN]}', "invalid_goal", "object.2"),
    (b'{"q": [0.5, 1.0]}', "invalid_joints", "q"),
    (b'{"object": [0.0, 0.3]}', "invalid_goal", "object"),
    (b'{"object": [0.0, 0.3, 0.0], "speed": 2}', "invalid_goal", "speed"),
    (b'{"object": [0.5, 0.9, 0.0]}', "invalid_goal", "object"),  # out of the workspace
    (b'{"q": [9, 9, 9, 9, 9, 9]}', "invalid_joints", "q.0"),  # outside the joint limits
    (b'{"object": [0.0, 0.3, 0.0], "version": 99}', "unsupported_version", "version"),
    (b'{"object": [0.0, 0.3, 0.0], "obstacles": [{"shape": "disc", "center_m": [0.3, 0.3], '
     b'"radius_m": 0.05}]}', "planning_unavailable", "obstacles"),
]


def test_bad_goals_get_error_replies_and_the_daemon_serves_the_next(rig: Rig) -> None:
    rig.start_daemon("--no-planner")  # so that a goal with obstacles is refused
    rig.start_bridge()
    rig.connect()
    rig.wait_ready()
    running = rig
    events: list[dict] = []
    sub = running.session.declare_subscriber(
        KEYS.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
    try:
        for payload, code, field in BAD_GOALS:
            ok, rep = running.query(KEYS.goal, payload)
            assert not ok, (payload, rep)
            assert rep["error_code"] == code, (payload, rep)
            assert rep["field"] == field, (payload, rep)
            assert rep["message"].startswith(f"{field}: "), rep
        # Bad states (garbage, NaN) are rejected with an event naming the field, no crash.
        # The daemon's intake is "latest value wins": a state is parsed only if no newer
        # sample on …/state replaced it before the tick thread took it, and the lockstep
        # bridge keeps publishing on that key. So a single put can be superseded unseen
        # (on a loaded machine, often: the missed event of issue 13); put the bad states
        # again until the event shows they were taken.
        def put_bad_states() -> None:
            running.session.put(KEYS.state, b"not json")
            running.session.put(KEYS.state, b'{"seq": 999999, "stamp_s": 0, "q": [0, NaN]}')

        wait_for(lambda: any(e["code"] == "invalid_state" for e in events),
                 what="an invalid_state event", poll_s=0.2, on_retry=put_bad_states)
    finally:
        sub.undeclare()
    assert running.daemon is not None and running.daemon.alive()
    # the next, valid goal is served: hold where we are → succeeds at once
    st = running.wait_ready()
    assert st.q is not None
    ok, rep = running.goal(id="after-bad", q=st.q)
    assert ok, rep
    end = running.wait_terminal("after-bad")
    assert end.state is wire.GoalState.SUCCEEDED, end
    assert running.status().invalid_states >= 1


# ------------------------------------------------------------------------- failures


def test_bridge_killed_mid_goal_then_restarted(served: Rig) -> None:
    running = served
    ok, rep = running.goal(id="doomed", timeout_s=300, **object_goal(running, far=True))
    assert ok, rep
    running.wait_status(lambda s: s.state is wire.GoalState.EXECUTING, goal_id="doomed",
                        what="executing")
    assert running.bridge is not None
    running.bridge.kill()
    st = running.wait_terminal("doomed")
    assert st.state is wire.GoalState.ABORTED
    assert st.error_code is wire.ErrorCode.BRIDGE_LOST, st
    assert running.status().bridge is wire.BridgeHealth.STALE
    assert running.daemon is not None and running.daemon.alive()
    # no bridge: a goal is refused, not queued
    ok, rep = running.goal(object=reachable() if running.cfg.dimension == 2
                           else lift(st.object))
    assert not ok and rep["error_code"] == "bridge_lost"
    # a new bridge (fresh plant at the initial grasp): the daemon recovers
    running.start_bridge()
    running.wait_ready()
    ok, rep = running.goal(id="after-restart", timeout_s=300, **object_goal(running))
    assert ok, rep
    end = running.wait_terminal("after-restart", 240)
    assert end.state is wire.GoalState.SUCCEEDED, end


def test_frozen_bridge_is_stale_then_recovers(rig: Rig) -> None:
    """State freshness, not only liveliness: a bridge that stops publishing (SIGSTOP —
    its token stays: this bridge announces a 30 s transport lease, so only freshness
    can notice) is ``stale``, the goal ends ``bridge_lost``; after SIGCONT it is
    ``alive`` again and goals are served. (The liveliness path, with wamqp's 0.5 s
    lease, is tests/test_faults.py's.)"""
    long_lease = rig.log_dir / "long-lease.json5"
    long_lease.write_text('{mode: "client", scouting: {multicast: {enabled: false}, '
                          'gossip: {enabled: false}}, '
                          'transport: {link: {tx: {lease: 30000, keep_alive: 4}}}}')
    rig.start_daemon()
    rig.start_bridge("--zenoh-config", str(long_lease))
    rig.connect()
    rig.wait_ready()
    running = rig
    ok, rep = running.goal(id="frozen", object=reachable(), timeout_s=300)
    assert ok, rep
    running.wait_status(lambda s: s.state is wire.GoalState.EXECUTING, goal_id="frozen",
                        what="executing")
    assert running.bridge is not None
    running.bridge.popen.send_signal(signal.SIGSTOP)
    try:
        st = running.wait_terminal("frozen")
        assert st.error_code is wire.ErrorCode.BRIDGE_LOST, st
        assert "no fresh state" in st.error_message
        assert running.status().bridge is wire.BridgeHealth.STALE
    finally:
        running.bridge.popen.send_signal(signal.SIGCONT)
    serve_hold_after_thaw(running, "thawed")


_WATCHDOG_RE = re.compile(
    r"^(\S+ \S+) .*watchdog_stop: no fresh command for ([0-9.]+) s", re.MULTILINE)


def test_daemon_killed_mid_goal_bridge_stops_joints(rig: Rig) -> None:
    rate_hz, watchdog_s = 100.0, CFG.sim.watchdog_s
    rig.start_daemon()
    rig.start_bridge("--rate", str(rate_hz), lockstep=False)
    rig.connect()
    rig.wait_ready()
    rec = StateRecorder(rig.session)
    try:
        ok, rep = rig.goal(id="moving", object=reachable(), timeout_s=300)
        assert ok, rep
        wait_for(lambda: rec.dq and np.abs(rec.dq[-1]).max() > 1e-4,
                 what="the joints to move under the goal")
    finally:
        rec.close()
    assert rig.daemon is not None and rig.bridge is not None
    t_kill = time.time()
    rig.daemon.kill()
    bridge = rig.bridge
    m = wait_for(lambda: _WATCHDOG_RE.search(bridge.log()),
                 what=f"the bridge's watchdog_stop line (log: {bridge.log_path})")
    t_stop = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
    silent_s = float(m.group(2))
    # It stopped the joints because the watchdog expired (never before), and it did
    # stop them. How promptly after expiry is a real-time figure of this machine
    # (one bridge period when idle): the latency benchmark reports it, a test cannot.
    assert silent_s >= watchdog_s
    assert t_stop > t_kill  # the line is this stop, not an earlier one
    assert rig.bridge.alive()  # the bridge keeps running, holding
    assert rig.bridge.stop() == 0


def test_daemon_shuts_down_cleanly_on_sigint(running: Rig) -> None:
    assert running.daemon is not None
    # 0 = it exited by itself on SIGINT (a kill after the grace period would give -9)
    assert running.daemon.stop() == 0
    log = running.daemon.log()
    assert "daemon stopped" in log


# ------------------------------------------------------------------------- planner hook


def test_planner_hook_tracks_waypoints_in_turn(tmp_path: Path) -> None:
    """A daemon built with a planner callable executes its waypoints one after another.

    The daemon runs in this process (to plug in a stand-in planner); the bridge is a
    real ``wamqp sim --lockstep`` process.
    """
    from wamqp.control.controller import Controller
    from wamqp.control.types import Goal
    from wamqp.exceptions import PlanningError
    from wamqp.service.daemon import Daemon, DaemonOptions

    calls: list[tuple[object, Goal, list[dict]]] = []

    def planner(start: object, goal: Goal, obstacles: list[dict]) -> list[Goal]:
        calls.append((start, goal, obstacles))
        if obstacles[0]["radius_m"] > 1.0:
            raise PlanningError("no route around a 1 m disc")
        mid = scenarios.reachable_object_goal(CFG, distance_m=0.0125)
        return [mid, goal]

    r = Rig(tmp_path)
    session = zs.open_session(zs.SessionOptions(mode="peer", listen=[r.endpoint]))
    daemon = Daemon(CFG, Controller(CFG), session,
                    DaemonOptions.from_config(CFG, state_timeout_s=STATE_TIMEOUT_S), planner)
    events: list[dict] = []
    try:
        daemon.start()
        r.start_bridge()
        r.connect()
        sub = r.session.declare_subscriber(
            KEYS.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
        r.wait_ready()
        disc = {"shape": "disc", "center_m": [0.4, 0.4], "radius_m": 0.05}
        ok, rep = r.goal(id="planned", object=reachable(), obstacles=[disc], timeout_s=300)
        assert ok, rep
        end = r.wait_terminal("planned", 240)
        assert end.state is wire.GoalState.SUCCEEDED, end
        assert end.waypoints == 2 and end.waypoint == 1
        assert calls and calls[0][2] == [disc] and calls[0][0] is not None
        assert any(e["code"] == "waypoint_reached" and e.get("goal_id") == "planned"
                   for e in events), events
        ok, rep = r.goal(id="unplannable", object=reachable(),
                         obstacles=[{**disc, "radius_m": 2.0}])
        assert ok, rep
        end = r.wait_terminal("unplannable")
        assert end.state is wire.GoalState.ABORTED
        assert end.error_code is wire.ErrorCode.PLANNING_FAILED
        sub.undeclare()
    finally:
        daemon.stop()
        r.close()
        zs.close_session(session)


def test_goal_with_obstacles_through_the_real_planner(running: Rig) -> None:
    """The daemon's default planner hook (``wamqp.planner``, in a worker process): the
    goal is accepted at once, planned, and ends in a terminal state; the daemon keeps
    ticking meanwhile. (The plan's quality is the planner's own tests' business.)"""
    disc = {"shape": "disc", "center_m": [0.3, 0.3], "radius_m": 0.05}
    ok, rep = running.goal(id="around", object=reachable(), obstacles=[disc], timeout_s=300)
    assert ok and rep["state"] == "planning", rep  # accepted, and the planner is running
    ticks0 = running.status().tick.count
    end = running.wait_terminal("around", 240)
    assert end.state is wire.GoalState.SUCCEEDED or end.error_code in (
        wire.ErrorCode.PLANNING_FAILED, wire.ErrorCode.JAM_AVOIDED_NO_PROGRESS), end
    if end.state is wire.GoalState.SUCCEEDED:
        assert end.waypoints >= 1
    assert running.status().tick.count > ticks0
    assert running.daemon is not None and running.daemon.alive()


# ------------------------------------------------------------------------- intake


class _GatedController:
    """Holds; each step waits until the test opens ``gate``; records every state's seq."""

    def __init__(self) -> None:
        self.n_joints = len(CFG.grasp.q_init_rad)
        self.link_names = list(CFG.contacts.links)
        self.goal = None
        self.seen: list[int] = []
        self.entered = threading.Event()
        self.gate = threading.Event()

    def set_goal(self, goal: object) -> None:
        self.goal = goal

    def clear_goal(self) -> None:
        self.goal = None

    def reset(self, state: object = None) -> None:
        pass

    def step(self, state: object) -> object:
        from wamqp.control.types import Command, Diagnostics, Mode, TickStatus

        self.seen.append(state.seq)  # type: ignore[attr-defined]
        self.entered.set()
        self.gate.wait(WAIT_S)
        return Command(np.zeros(self.n_joints), Mode.HOLD,
                       Diagnostics(status=TickStatus.NO_GOAL), state.seq)  # type: ignore[attr-defined]


def test_slow_tick_never_queues_stale_states() -> None:
    """Latest value wins: states that arrive while a tick is busy are superseded, never
    queued — the next tick takes the newest — and status keeps flowing meanwhile.

    Event-driven, so it holds on any machine: the tick is held inside the controller
    until the test releases it, a burst of states is published meanwhile, and an
    observer subscribed in the daemon's own session tells when the burst has arrived
    (samples reach a session's subscribers in order, so once the observer has the last
    one the daemon's intake has had every earlier one).
    """
    from wamqp.service.daemon import Daemon, DaemonOptions

    ep = loopback_endpoint()
    ctrl = _GatedController()
    dsess = zs.open_session(zs.SessionOptions(mode="peer", listen=[ep]))
    daemon = Daemon(CFG, ctrl, dsess, DaemonOptions.from_config(CFG, state_timeout_s=WAIT_S))
    psess = None
    statuses: list[float] = []
    arrived: list[int] = []
    burst = 200
    try:
        daemon.start()
        observer = dsess.declare_subscriber(
            KEYS.state, lambda s: arrived.append(wire.decode(wire.StateMsg,
                                                             s.payload.to_bytes()).seq))
        psess = zs.open_session(zs.SessionOptions(mode="client", connect=[ep]))
        sub = psess.declare_subscriber(KEYS.status, lambda s: statuses.append(time.monotonic()))
        pub = psess.declare_publisher(KEYS.state, encoding=wire.ENCODING)
        q = [float(v) for v in CFG.grasp.q_init_rad]

        def put(seq: int) -> None:
            pub.put(wire.encode(wire.StateMsg(seq=seq, stamp_s=seq * 1e-3, q=q)))

        # seq 0 (re-sent until the route is up) starts a tick, which the gate holds
        wait_for(ctrl.entered.is_set, what="the first tick", poll_s=0.1,
                 on_retry=lambda: put(0))
        for seq in range(1, burst + 1):
            put(seq)
        wait_for(lambda: arrived and arrived[-1] == burst, what="the burst to arrive")
        # the status thread does not wait for the tick
        n0 = len(statuses)
        wait_for(lambda: len(statuses) >= n0 + 3, what="status while a tick is held")
        ctrl.gate.set()
        wait_for(lambda: ctrl.seen[-1] == burst, what="a tick on the newest state")

        def skipped_counted() -> wire.StatusMsg | None:
            reply = next(iter(psess.get(KEYS.status, timeout=WAIT_S)))
            m = wire.StatusMsg.model_validate_json(reply.ok.payload.to_bytes())
            return m if m.states_skipped >= burst - 2 else None

        st = wait_for(skipped_counted, what="the superseded states counted as skipped")
        sub.undeclare()
        pub.undeclare()
        observer.undeclare()
    finally:
        ctrl.gate.set()
        daemon.stop()
        zs.close_session(psess)
        zs.close_session(dsess)
    # after the held tick: the newest state (and at most the one before it, if the
    # tick thread took it while the last sample was being delivered), never the backlog
    assert ctrl.seen[0] == 0 and ctrl.seen[-1] == burst, ctrl.seen
    assert ctrl.seen[1:] in ([burst], [burst - 1, burst]), ctrl.seen
    assert st.state_gaps == 0


def test_realtime_bridge_stops_promptly_on_sigint(rig: Rig) -> None:
    """SIGINT mid-loop ends a real-time bridge cleanly, every time (regression: a lock
    taken in the signal handler could deadlock the loop)."""
    rig.start_daemon()
    for _ in range(3):
        bridge = rig.start_bridge("--rate", "1000",
                                  "--plant-factory", "wamqp.benchmarks.latency:KinematicPlant",
                                  lockstep=False)
        if rig.session is None:
            rig.connect()
        ticks0 = rig.wait_ready().tick.count
        rig.wait_status(lambda s, t0=ticks0: s.tick.count >= t0 + 100,
                        what="the bridge mid-loop")
        # 0: it ended by itself on SIGINT (a deadlocked loop would be killed: -9)
        assert bridge.stop(timeout_s=WAIT_S) == 0
        assert "bridge stopped" in bridge.log()
