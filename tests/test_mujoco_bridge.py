"""The MuJoCo bridge (``wamqp mujoco``) as a separate process, on loopback only.

- its published state is MuJoCo's own data (joint order, units, force signs): a local
  :class:`~wamqp.sim.mujoco_plant.MujocoPlant` fed the same commands (MuJoCo is
  deterministic) gives the same numbers, and the joints are read back by *name* from
  the local ``MjData``;
- its watchdog stops the joints when commands stop;
- a short lockstep run of a reachable goal through ``wamqp daemon`` succeeds with every
  measured force inside the window.

Each test starts its processes on a fresh TCP port of 127.0.0.1 (Zenoh scouting is off
by default) and stops them by their own handle (:mod:`wamqp.service.launch`). Waits are
for events (``wait_for``) and durations are counted in bridge steps, not wall seconds,
so a loaded machine changes how long the tests take, not what they find. Preload: the
settled default grasp (≈ 2–3.4 N per contact), up to ≈ 22 N during the reach.
"""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import mujoco
import numpy as np
import pytest
import zenoh
from service_helpers import WAIT_S, wait_for

from wamqp import scenarios
from wamqp.config import default_config_path, load_config
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.launch import Child, loopback_endpoint
from wamqp.sim.mujoco_plant import MujocoPlant

pytestmark = pytest.mark.timeout(300)

CFG = load_config(default_config_path())
KEYS = wire.Keys(CFG.robot.name)
DT = 1.0 / CFG.sim.rate_hz


@pytest.fixture
def endpoint() -> str:
    return loopback_endpoint()


@pytest.fixture
def children(tmp_path: Path) -> Iterator[list[Child]]:
    procs: list[Child] = []
    try:
        yield procs
    finally:
        for p in reversed(procs):
            p.stop()


def _start(children: list[Child], tmp_path: Path, name: str, args: list[str]) -> Child:
    c = Child(args, tmp_path / f"{name}.log", name)
    children.append(c)
    return c


@contextlib.contextmanager
def _listener(endpoint: str) -> Iterator[zenoh.Session]:
    """The test's own peer session, listening where the bridge connects (no daemon)."""
    s = zs.open_session(zs.SessionOptions(mode="peer", listen=[endpoint]))
    try:
        yield s
    finally:
        zs.close_session(s)


def _cmd(seq: int, state_seq: int, dq: np.ndarray) -> bytes:
    return wire.encode(wire.CmdMsg(seq=seq, stamp_s=time.time(), state_seq=state_seq,
                                   dq=[float(v) for v in dq], mode="move"))


def test_published_state_is_mujocos_own_data(endpoint: str, children: list[Child],
                                             tmp_path: Path) -> None:
    dq_cmd = np.array([0.05, -0.1, 0.08, -0.05, 0.1, -0.08])  # joint-distinct, rad/s
    states: queue.Queue[wire.StateMsg] = queue.Queue()
    n_steps = 40
    with _listener(endpoint) as s:
        sub = s.declare_subscriber(
            KEYS.state, lambda smp: states.put(wire.decode(wire.StateMsg, smp.payload.to_bytes())))
        pub = s.declare_publisher(KEYS.cmd, encoding=wire.ENCODING)
        bridge = _start(children, tmp_path, "bridge",
                        ["mujoco", "--connect", endpoint, "--lockstep", "--watchdog", "5"])
        by_stamp: dict[int, wire.StateMsg] = {}
        seq = 0
        deadline = time.monotonic() + WAIT_S  # a bound for failures only
        while len(by_stamp) <= n_steps and time.monotonic() < deadline:
            try:
                msg = states.get(timeout=1.0)
            except queue.Empty:
                continue
            by_stamp.setdefault(round(msg.stamp_s / DT), msg)
            pub.put(_cmd(seq, msg.seq, dq_cmd))  # answer every state: lockstep steps
            seq += 1
        sub.undeclare()
        pub.undeclare()
    assert len(by_stamp) > n_steps, bridge.log()
    local = MujocoPlant(CFG)
    m, d = local.model, local.data
    for k in range(n_steps + 1):
        msg, ref = by_stamp[k], local.measure(k * DT)
        assert msg.stamp_s == pytest.approx(k * DT)
        # joint order and units: the wire's q[i] is MuJoCo's joint named joint_names[i]
        by_name = [d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]]
                   for n in local.joint_names]
        np.testing.assert_allclose(msg.q, by_name, rtol=0, atol=1e-12)
        np.testing.assert_allclose(msg.dq, ref.dq_rad_s, rtol=0, atol=1e-12)
        np.testing.assert_allclose(msg.effort, d.actuator_force, rtol=0, atol=1e-9)
        np.testing.assert_allclose(msg.object, ref.object_pose, rtol=0, atol=1e-12)
        f = np.asarray(msg.forces)
        np.testing.assert_allclose(f, ref.contact_forces_n, rtol=0, atol=1e-9)
        assert f.shape == (len(CFG.contacts.links), 2) and np.all(f[:, 0] >= 0.0)
        local.step(dq_cmd, DT)
    # rad and rad/s: after the 20 ms command ramp the joints follow the command
    assert np.asarray(by_stamp[n_steps].dq) @ dq_cmd > 0.5 * dq_cmd @ dq_cmd
    # force signs: compressive f_n on the touching links (2, 3 of each arm), zero on
    # the links 1 (the sign conventions themselves are checked against MuJoCo's frames
    # and the grasp balance in tests/test_mujoco_plant.py)
    f0 = np.asarray(by_stamp[0].forces)
    assert np.all(f0[[1, 2, 4, 5], 0] > 1.0) and np.all(f0[[0, 3], 0] == 0.0)


def test_watchdog_stops_the_joints(endpoint: str, children: list[Child],
                                   tmp_path: Path) -> None:
    """Commands, then none: the bridge's watchdog stops the joints and it keeps
    publishing. "After the stop" is counted in bridge steps (one state per plant step
    of ``DT``), so the settling checked is simulated time, whatever the machine."""
    dq_cmd = np.zeros(6)
    dq_cmd[[0, 3]] = [-0.1, 0.1]  # base joints, mirrored [rad/s]
    states: list[wire.StateMsg] = []
    events: list[tuple[int, dict]] = []  # (states received before it, event)
    lock = threading.Lock()
    settle_steps = round(0.4 / DT)  # the servos and the contacts settle (≈ 0.1 s)

    def on_state(smp: zenoh.Sample) -> None:
        with lock:
            states.append(wire.decode(wire.StateMsg, smp.payload.to_bytes()))

    def on_event(smp: zenoh.Sample) -> None:
        with lock:
            events.append((len(states), json.loads(smp.payload.to_bytes())))

    def count() -> int:
        with lock:
            return len(states)

    def stop_after(n: int) -> int | None:
        with lock:
            return next((i for i, e in events if i >= n and e["code"] == "watchdog_stop"
                         and e["source"] == "bridge"), None)

    with _listener(endpoint) as s:
        sub = s.declare_subscriber(KEYS.state, on_state)
        sub_ev = s.declare_subscriber(KEYS.events, on_event)
        pub = s.declare_publisher(KEYS.cmd, encoding=wire.ENCODING)
        bridge = _start(children, tmp_path, "bridge",
                        ["mujoco", "--connect", endpoint, "--watchdog", "0.5"])
        wait_for(count, what=f"a first state from the bridge (log {bridge.log_path})")
        for i in range(40):  # ≈ 0.4 s of commands at 100 Hz (the stimulus, not a wait)
            pub.put(_cmd(i, 0, dq_cmd))
            time.sleep(0.01)
        n_last = count()
        i_stop = wait_for(lambda: stop_after(n_last), what="the bridge's watchdog_stop event")
        wait_for(lambda: count() >= i_stop + settle_steps + 60,
                 what="states after the stop has settled")
        for ent in (sub, sub_ev, pub):
            ent.undeclare()
    with lock:
        moving = states[:n_last]
        after = states[i_stop + settle_steps:]
    assert max(np.asarray(m.dq) @ dq_cmd for m in moving) > 0.5 * dq_cmd @ dq_cmd
    dq_after = np.array([m.dq for m in after])
    assert np.abs(dq_after).max() < 5e-3, np.abs(dq_after).max()
    q_after = np.array([m.q for m in after])
    moved = np.abs(np.asarray(moving[-1].q) - np.asarray(moving[0].q)).max()
    assert moved > 0.01, moved  # ≈ 0.04 rad commanded
    # stopped: what is left is the servo deflection settling against the contacts
    assert np.abs(q_after - q_after[0]).max() < 1e-3


def test_reachable_goal_through_the_daemon(endpoint: str, children: list[Child],
                                           tmp_path: Path) -> None:
    """Lockstep MuJoCo bridge with link skins (see docs/results.md: on stock MuJoCo
    friction a contact opens during the reach) + the daemon, 1 cm along the free
    direction."""
    _start(children, tmp_path, "daemon",
           ["daemon", "--listen", endpoint, "--state-timeout", "0.5"])
    _start(children, tmp_path, "bridge",
           ["mujoco", "--connect", endpoint, "--lockstep", "--skin"])
    goal = [float(v) for v in scenarios.reachable_object_goal(CFG, 0.01).object_pose]
    session = zs.open_session(zs.SessionOptions(mode="client", connect=[endpoint],
                                                connect_timeout_s=30.0))
    forces: list[np.ndarray] = []
    sub = session.declare_subscriber(KEYS.state, lambda smp: forces.append(
        np.asarray(wire.decode(wire.StateMsg, smp.payload.to_bytes()).forces)))

    def query(key: str, payload: dict | None) -> tuple[bool, dict]:
        kw: dict = {"timeout": 30.0}
        if payload is not None:
            kw.update(payload=json.dumps(payload).encode(), encoding=wire.ENCODING)
        for reply in session.get(key, **kw):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            return False, json.loads(reply.err.payload.to_bytes())
        return False, {}

    def status(goal_id: str | None = None) -> wire.StatusMsg | None:
        ok, data = query(KEYS.status, {"id": goal_id} if goal_id else None)
        return wire.StatusMsg.model_validate(data) if ok else None

    def status_if(pred: object, goal_id: str | None = None) -> wire.StatusMsg | None:
        st = status(goal_id)
        return st if st is not None and pred(st) else None  # type: ignore[operator]

    try:
        wait_for(lambda: status_if(lambda s: s.bridge is wire.BridgeHealth.ALIVE),
                 what="daemon up and bridge alive", poll_s=0.1)
        ok, rep = query(KEYS.goal, {"id": "mj-reach", "object": goal, "timeout_s": 30})
        assert ok, rep
        st = wait_for(lambda: status_if(lambda s: s.state.terminal, "mj-reach"),
                      timeout_s=240, what="goal mj-reach to end", poll_s=0.2)
    finally:
        sub.undeclare()
        zs.close_session(session)
    assert st is not None and st.state is wire.GoalState.SUCCEEDED, st
    f = np.asarray(forces)[:, :, 0]
    touching = f[0] > 0
    assert touching.sum() == 4
    assert f.max() <= CFG.grasp.force_max_n, f.max()
    assert f[:, touching].min() >= CFG.grasp.force_min_n, f[:, touching].min()
    assert CFG.grasp.force_min_n <= st.goal_max_normal_force_n <= CFG.grasp.force_max_n
