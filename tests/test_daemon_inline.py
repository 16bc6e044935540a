"""Where the daemon ticks: in the Zenoh callback once ticks proved short, else in its
tick thread; every state answered once, in order, either way."""

from __future__ import annotations

import threading

from service_helpers import CFG, KEYS, free_port

from wamqp.benchmarks.latency import HoldController
from wamqp.control.types import Command, RobotState
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.daemon import INLINE_AFTER_TICKS, Daemon, DaemonOptions


class _RecordingController(HoldController):
    """Holds; records which thread ran each step."""

    def __init__(self) -> None:
        super().__init__(CFG)
        self.threads: list[str] = []
        self.seqs: list[int] = []

    def step(self, state: RobotState) -> Command:
        self.threads.append(threading.current_thread().name)
        self.seqs.append(state.seq)
        return super().step(state)


def _run(budget_s: float, states: int) -> _RecordingController:
    """Publish ``states`` states one at a time, each after the previous one's answer."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    ctrl = _RecordingController()
    dsess = zs.open_session(zs.SessionOptions(mode="peer", listen=[ep]))
    daemon = Daemon(CFG, ctrl, dsess, DaemonOptions.from_config(  # type: ignore[arg-type]
        CFG, state_timeout_s=30.0, max_rate_hz=0.0, inline_tick_budget_s=budget_s))
    psess = None
    answered: dict[int, threading.Event] = {i: threading.Event() for i in range(states)}

    def on_cmd(sample: object) -> None:
        cmd = wire.decode(wire.CmdMsg, sample.payload.to_bytes())  # type: ignore[attr-defined]
        if cmd.state_seq in answered:
            answered[cmd.state_seq].set()

    try:
        daemon.start()
        psess = zs.open_session(zs.SessionOptions(mode="client", connect=[ep]))
        sub = psess.declare_subscriber(KEYS.cmd, on_cmd)
        pub = psess.declare_publisher(KEYS.state, encoding=wire.ENCODING)
        q = [float(v) for v in CFG.grasp.q_init_rad]
        for seq in range(states):
            pub.put(wire.encode(wire.StateMsg(seq=seq, stamp_s=seq * 1e-3, q=q)))
            assert answered[seq].wait(30.0), f"state {seq} not answered"
        sub.undeclare()
        pub.undeclare()
    finally:
        daemon.stop()
        zs.close_session(psess)
        zs.close_session(dsess)
    return ctrl


def test_short_ticks_move_into_the_zenoh_callback() -> None:
    n = INLINE_AFTER_TICKS + 150
    ctrl = _run(budget_s=60.0, states=n)  # every tick is "short"
    assert ctrl.seqs == list(range(n))  # each state once, in order
    # the first INLINE_AFTER_TICKS prove the ticks short in the tick thread ...
    assert set(ctrl.threads[:INLINE_AFTER_TICKS]) == {"wamqp-tick"}
    # ... then the callback ticks (unless the tick thread held the lock for its bridge
    # check just then: that state went the old way)
    inline = [t for t in ctrl.threads[INLINE_AFTER_TICKS:] if t != "wamqp-tick"]
    assert len(inline) >= 1


def test_ticks_stay_in_the_tick_thread_when_not_short() -> None:
    n = INLINE_AFTER_TICKS + 50
    ctrl = _run(budget_s=0.0, states=n)  # no tick is "short"
    assert ctrl.seqs == list(range(n))
    assert set(ctrl.threads) == {"wamqp-tick"}
