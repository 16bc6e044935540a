"""``wamqp bench latency``: state-publish → command-receive latency over Zenoh.

Starts the daemon and the quasi-static bridge as two processes on a free loopback
port, the bridge in real time at ``--rate`` (default 1 kHz) for ``--seconds``
(default 30 s), optionally sends a goal so the controller runs its QP, and reports:

* latency [ms] from the bridge publishing a state to it receiving the command that
  answers it (``state_seq``): median, p99, max — measured in the bridge process
  with one monotonic clock;
* lost commands (a state never answered) and late ones (answered after the next
  state was due, i.e. latency > 1/rate);
* bridge loop overruns and daemon tick overruns (tick longer than the controller
  period), the daemon's tick time statistics, and the states it skipped because a
  newer one had arrived (latest value wins).

``--controller fast`` runs the compiled tick (:mod:`wamqp.control.fast_tick`),
``--controller hold`` a controller that always holds, to measure the service alone.
Exit status 0 when p99 ≤ ``--target-p99-ms`` and nothing was lost.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.types import Command, Diagnostics, Goal, Mode, RobotState, TickStatus
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.client import NoAnswerError, request, wait_bridge_alive
from wamqp.service.launch import Child, loopback_endpoint

#: ``--controller`` choices → ``wamqp daemon --controller-factory``.
CONTROLLERS = {
    "qp": "wamqp.control.factory:make_controller",
    "numpy": "wamqp.control.controller:Controller",
    "fast": "wamqp.control.fast_tick:FastController",
    "hold": "wamqp.benchmarks.latency:HoldController",
}


class HoldController:
    """A controller that always holds (no goal, no math): isolates the service cost."""

    def __init__(self, cfg: SceneConfig) -> None:
        self.link_names = list(cfg.contacts.links)
        self.n_joints = len(cfg.grasp.q_init_rad)
        self.goal: Goal | None = None

    def set_goal(self, goal: Goal) -> None:
        self.goal = goal

    def clear_goal(self) -> None:
        self.goal = None

    def reset(self, state: RobotState | None = None) -> None:
        pass

    def step(self, state: RobotState) -> Command:
        return Command(np.zeros(self.n_joints), Mode.HOLD,
                       Diagnostics(status=TickStatus.NO_GOAL), state.seq)


class KinematicPlant:
    """A plant without contacts: ``q += dq·dt``; isolates the transport from the
    quasi-static solve (≈ 1.3 ms a step, too slow for 1 kHz on its own)."""

    def __init__(self, cfg: SceneConfig) -> None:
        self.cfg = cfg
        self.link_names = list(cfg.contacts.links)
        self.reset()

    @property
    def n_joints(self) -> int:
        return len(self.cfg.grasp.q_init_rad)

    def reset(self) -> None:
        self.q = np.asarray(self.cfg.grasp.q_init_rad, dtype=float).copy()
        self.dq = np.zeros_like(self.q)

    def step(self, dq_cmd_rad_s: np.ndarray, dt_s: float) -> None:
        dq = np.asarray(dq_cmd_rad_s, dtype=float)
        self.dq = dq if np.all(np.isfinite(dq)) and dq.shape == self.q.shape else 0.0 * self.q
        self.q = self.q + dt_s * self.dq

    def stop_joints(self) -> None:
        self.dq = np.zeros_like(self.q)

    def measure(self, stamp_s: float, seq: int = 0) -> RobotState:
        return RobotState(stamp_s=stamp_s, q_rad=self.q.copy(), dq_rad_s=self.dq.copy(),
                          seq=seq)


def run(cfg_path: str, seconds: float, rate_hz: float, controller: str, goal: str,
        workdir: Path, plant: str = "quasistatic") -> dict[str, Any]:
    """Run one benchmark; return the figures (latencies in ms)."""
    cfg = load_config(cfg_path)
    load_start = os.getloadavg()[0]
    keys = wire.Keys(cfg.robot.name)
    endpoint = loopback_endpoint()
    stats_path = workdir / "bridge-stats.json"
    factory = CONTROLLERS[controller]
    daemon = bridge = None
    session = None
    try:
        daemon = Child(["daemon", "--config", cfg_path, "--listen", endpoint,
                        "--controller-factory", factory], workdir / "daemon.log")
        session = zs.open_session(zs.SessionOptions(mode="client", connect=[endpoint],
                                                    connect_timeout_s=60.0))
        bridge = Child(["sim", "--config", cfg_path, "--connect", endpoint, "--rate",
                        str(rate_hz), "--duration", str(seconds), "--stats-json",
                        str(stats_path)]
                       + (["--plant-factory", "wamqp.benchmarks.latency:KinematicPlant"]
                          if plant == "kinematic" else []), workdir / "bridge.log")
        wait_bridge_alive(session, keys, 60.0, poll_s=0.1)
        goal_id = None
        if goal != "none":
            from wamqp import scenarios

            g = (scenarios.reachable_object_goal(cfg) if goal == "reachable"
                 else scenarios.squeeze_goal(cfg))
            req = wire.GoalRequest(
                id=f"bench-{goal}", timeout_s=max(seconds, 1.0),
                q=None if g.q_rad is None else [float(v) for v in g.q_rad],
                object=None if g.object_pose is None else [float(v) for v in g.object_pose])
            goal_id = wire.decode(wire.GoalReply, request(session, keys.goal,
                                                          wire.encode(req))).goal_id
        t_end = time.monotonic() + seconds + 60
        last_status = None
        while bridge.poll() is None and time.monotonic() < t_end:
            with contextlib.suppress(Exception):
                last_status = wire.decode(wire.StatusMsg,
                                          request(session, keys.status, None, 2.0))
            time.sleep(0.5)
        bridge.stop()
        goal_status = None
        if goal_id is not None:
            with contextlib.suppress(Exception):
                goal_status = wire.decode(wire.StatusMsg, request(
                    session, keys.status, wire.encode(wire.StatusRequest(id=goal_id)), 2.0))
        bstats = json.loads(stats_path.read_text())
    finally:
        zs.close_session(session)
        for child in (bridge, daemon):
            if child is not None:
                child.stop()
    ms = 1e3
    tick = last_status.tick if last_status else wire.TickStats()
    return {
        "rate_hz": rate_hz, "seconds": seconds, "controller": controller, "goal": goal,
        "plant": plant,
        "goal_state": (goal_status.state.value + (f" ({goal_status.error_code.value})"
                       if goal_status.error_code.value else "")) if goal_status else None,
        "states": bstats["states"], "answered": bstats["answered"],
        "latency_median_ms": bstats["latency_median_s"] * ms,
        "latency_p99_ms": bstats["latency_p99_s"] * ms,
        "latency_max_ms": bstats["latency_max_s"] * ms,
        "lost_commands": bstats["lost"], "late_commands": bstats["late"],
        "bridge_loop_overruns": bstats["loop_overruns"],
        "daemon_ticks": tick.count, "daemon_tick_mean_ms": tick.mean_s * ms,
        "daemon_tick_p99_ms": tick.p99_s * ms, "daemon_tick_max_ms": tick.max_s * ms,
        "daemon_tick_overruns": tick.overruns,
        "daemon_states_skipped": last_status.states_skipped if last_status else None,
        "daemon_state_gaps": last_status.state_gaps if last_status else None,
        "cpu_count": os.cpu_count(),
        # other processes on the machine skew the figures: report the load around the run
        "loadavg_1min_start": load_start, "loadavg_1min_end": os.getloadavg()[0],
    }


def _report(r: dict[str, Any]) -> str:
    return "\n".join([
        f"wamqp latency benchmark: {r['rate_hz']:g} Hz real time for {r['seconds']:g} s, "
        f"plant={r['plant']}, controller={r['controller']}, goal={r['goal']}"
        + (f" → {r['goal_state']}" if r["goal_state"] else ""),
        f"  state→command latency: median {r['latency_median_ms']:.3f} ms, "
        f"p99 {r['latency_p99_ms']:.3f} ms, max {r['latency_max_ms']:.3f} ms",
        f"  states {r['states']}, answered {r['answered']}, lost {r['lost_commands']}, "
        f"late (> 1/rate) {r['late_commands']}, bridge loop overruns {r['bridge_loop_overruns']}",
        f"  daemon: {r['daemon_ticks']} ticks, mean {r['daemon_tick_mean_ms']:.3f} ms, "
        f"p99 {r['daemon_tick_p99_ms']:.3f} ms, max {r['daemon_tick_max_ms']:.3f} ms, "
        f"overruns {r['daemon_tick_overruns']}, states skipped (latest wins) "
        f"{r['daemon_states_skipped']}, gaps {r['daemon_state_gaps']}",
        f"  machine: {r['cpu_count']} CPUs, load average {r['loadavg_1min_start']:.2f} → "
        f"{r['loadavg_1min_end']:.2f} (1 min; includes this benchmark's two processes)",
    ])


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wamqp bench latency", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(default_config_path()))
    p.add_argument("--seconds", type=float, default=30.0, help="run length [s] (default 30)")
    p.add_argument("--rate", type=float, default=1000.0, help="bridge rate [Hz] (default 1000)")
    p.add_argument("--controller", choices=list(CONTROLLERS), default="qp",
                   help="qp: the daemon's configured controller (controller.backend); "
                        "numpy / fast: the numpy or compiled tick; hold: a no-op one "
                        "(service cost alone)")
    p.add_argument("--goal", choices=["none", "reachable", "squeeze"], default="reachable",
                   help="goal sent at the start (default: reachable)")
    p.add_argument("--plant", choices=["quasistatic", "kinematic"], default="quasistatic",
                   help="bridge plant: the quasi-static sim, or q += dq·dt (transport only)")
    p.add_argument("--target-p99-ms", type=float, default=1.0)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--keep-logs", type=Path, default=None, metavar="DIR",
                   help="keep the daemon/bridge logs here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="wamqp-bench-") as tmp:
        work = args.keep_logs or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        try:
            r = run(args.config, args.seconds, args.rate, args.controller, args.goal, work,
                    args.plant)
        except NoAnswerError as err:
            print(f"wamqp bench latency: {err} (logs: {work})", file=sys.stderr)
            return 1
    r["target_p99_ms"] = args.target_p99_ms
    r["pass"] = bool(r["latency_p99_ms"] <= args.target_p99_ms and r["lost_commands"] == 0)
    print(json.dumps(r, indent=2) if args.json else _report(r))
    return 0 if r["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
