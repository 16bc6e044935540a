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

``--controller`` takes one or more of: ``qp`` (the daemon's configured controller),
``numpy``, ``fast``, ``hold`` (a controller that always holds: the service alone) and
``echo`` (:mod:`wamqp.benchmarks.echo`: a raw zenoh-python echo in place of the daemon,
no validation, no controller — the floor). The echo always runs too, back to back with
the others in the same invocation (``--rounds`` alternates them), and the report puts
every controller beside it with the ratios median/median and p99/p99 (per round, then
their median over the rounds: the machine's load moves), against the targets:
``hold`` median ≤ 1.5× the echo's; any other controller ≤ 1 % of states lost and p99
≤ 2× the echo's. Exit status 0 when every target is met.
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
#: The floor: :mod:`wamqp.benchmarks.echo` in place of the daemon.
ECHO = "echo"
#: Target ratios against the echo of the same invocation (issue 9).
HOLD_MEDIAN_RATIO_MAX = 1.5
P99_RATIO_MAX = 2.0
LOST_FRACTION_MAX = 0.01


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


def _wait_token(session: Any, key: str, timeout_s: float) -> None:
    """Wait for the liveliness token ``key`` (the echo has no status to ask)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=1.0)):
            return
        time.sleep(0.1)
    raise NoAnswerError(f"no liveliness token {key} within {timeout_s:g} s")


def run(cfg_path: str, seconds: float, rate_hz: float, controller: str, goal: str,
        workdir: Path, plant: str = "quasistatic", tag: str = "") -> dict[str, Any]:
    """Run one benchmark of ``controller`` (a :data:`CONTROLLERS` key or :data:`ECHO`);
    return the figures (latencies in ms). ``tag`` names its log files in ``workdir``."""
    cfg = load_config(cfg_path)
    load_start = os.getloadavg()[0]
    keys = wire.Keys(cfg.robot.name)
    endpoint = loopback_endpoint()
    tag = tag or controller
    stats_path = workdir / f"bridge-stats-{tag}.json"
    echo = controller == ECHO
    # the hold controller never runs a goal (the daemon would abort it: no goal in
    # the controller), the echo has no goals at all
    goal = "none" if controller in (ECHO, "hold") else goal
    daemon = bridge = None
    session = None
    try:
        if echo:
            daemon = Child(["bench", "echo", "--listen", endpoint, "--robot", cfg.robot.name,
                            "--joints", str(len(cfg.grasp.q_init_rad))],
                           workdir / f"{tag}.log")
        else:
            daemon = Child(["daemon", "--config", cfg_path, "--listen", endpoint,
                            "--controller-factory", CONTROLLERS[controller]],
                           workdir / f"{tag}.log")
        session = zs.open_session(zs.SessionOptions(mode="client", connect=[endpoint],
                                                    connect_timeout_s=60.0))
        bridge = Child(["sim", "--config", cfg_path, "--connect", endpoint, "--rate",
                        str(rate_hz), "--duration", str(seconds), "--stats-json",
                        str(stats_path)]
                       + (["--plant-factory", "wamqp.benchmarks.latency:KinematicPlant"]
                          if plant == "kinematic" else []), workdir / f"bridge-{tag}.log")
        if echo:
            _wait_token(session, keys.alive_bridge, 60.0)
        else:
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
            if not echo:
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
    if r["controller"] == ECHO:
        daemon = "  daemon: none (the echo answers from its Zenoh callback)"
    else:
        daemon = (
            f"  daemon: {r['daemon_ticks']} ticks, mean {r['daemon_tick_mean_ms']:.3f} ms, "
            f"p99 {r['daemon_tick_p99_ms']:.3f} ms, max {r['daemon_tick_max_ms']:.3f} ms, "
            f"overruns {r['daemon_tick_overruns']}, states skipped (latest wins) "
            f"{r['daemon_states_skipped']}, gaps {r['daemon_state_gaps']}")
    return "\n".join([
        f"{r['controller']}: {r['rate_hz']:g} Hz real time for {r['seconds']:g} s, "
        f"plant={r['plant']}, goal={r['goal']}"
        + (f" → {r['goal_state']}" if r["goal_state"] else ""),
        f"  state→command latency: median {r['latency_median_ms']:.3f} ms, "
        f"p99 {r['latency_p99_ms']:.3f} ms, max {r['latency_max_ms']:.3f} ms",
        f"  states {r['states']}, answered {r['answered']}, lost {r['lost_commands']} "
        f"({100 * r['lost_fraction']:.2f} %), late (> 1/rate) {r['late_commands']}, "
        f"bridge loop overruns {r['bridge_loop_overruns']}",
        daemon,
        f"  machine: {r['cpu_count']} CPUs, load average {r['loadavg_1min_start']:.2f} → "
        f"{r['loadavg_1min_end']:.2f} (1 min; includes this benchmark's two processes)",
    ])


def merge_rounds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One controller's rounds as one figure set: counts add up, the latency and tick
    figures are the median over the rounds (the machine's load moves between rounds;
    each round's figures stay in ``rounds``)."""
    if len(runs) == 1:
        return {**runs[0], "rounds": runs}
    out = dict(runs[0])
    for key in ("seconds", "states", "answered", "lost_commands", "late_commands",
                "bridge_loop_overruns", "daemon_ticks", "daemon_tick_overruns"):
        out[key] = sum(r[key] or 0 for r in runs)
    for key in ("latency_median_ms", "latency_p99_ms", "latency_max_ms",
                "daemon_tick_mean_ms", "daemon_tick_p99_ms", "daemon_tick_max_ms"):
        out[key] = float(np.median([r[key] for r in runs]))
    out["loadavg_1min_end"] = runs[-1]["loadavg_1min_end"]
    out["lost_fraction"] = out["lost_commands"] / max(out["states"], 1)
    out["rounds"] = runs
    return out


def judge(floor: list[dict[str, Any]], r: dict[str, Any]) -> dict[str, Any]:
    """Ratios of the merged ``r`` to the echo, round by round (``floor``: the echo's
    rounds; a round's controller ran within a minute of its echo), their medians, and
    the issue's target for ``r``."""
    rounds = r["rounds"]
    median_ratio = float(np.median([c["latency_median_ms"] / e["latency_median_ms"]
                                    for c, e in zip(rounds, floor, strict=True)]))
    p99_ratio = float(np.median([c["latency_p99_ms"] / e["latency_p99_ms"]
                                 for c, e in zip(rounds, floor, strict=True)]))
    if r["controller"] == ECHO:
        return {"median_ratio": 1.0, "p99_ratio": 1.0, "target": "floor", "pass": True}
    if r["controller"] == "hold":
        target = f"median ≤ {HOLD_MEDIAN_RATIO_MAX:g}× echo"
        ok = median_ratio <= HOLD_MEDIAN_RATIO_MAX
    else:
        target = f"lost ≤ {100 * LOST_FRACTION_MAX:g} %, p99 ≤ {P99_RATIO_MAX:g}× echo"
        ok = r["lost_fraction"] <= LOST_FRACTION_MAX and p99_ratio <= P99_RATIO_MAX
    return {"median_ratio": median_ratio, "p99_ratio": p99_ratio, "target": target,
            "pass": bool(ok)}


def _table(results: list[dict[str, Any]]) -> str:
    rows = ["| controller | median ms | ×echo | p99 ms | ×echo | max ms | lost % "
            "| daemon tick p99 ms | target | met |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for r in results:
        j = r["vs_echo"]
        tick = "–" if r["controller"] == ECHO else f"{r['daemon_tick_p99_ms']:.3f}"
        rows.append(
            f"| {r['controller']} | {r['latency_median_ms']:.3f} | {j['median_ratio']:.2f} "
            f"| {r['latency_p99_ms']:.3f} | {j['p99_ratio']:.2f} | {r['latency_max_ms']:.3f} "
            f"| {100 * r['lost_fraction']:.2f} | {tick} | {j['target']} "
            f"| {'yes' if j['pass'] else 'NO'} |")
    return "\n".join(rows)


def run_all(cfg_path: str, *, seconds: float, rate_hz: float, controllers: Sequence[str],
            goal: str, plant: str, workdir: Path, rounds: int = 1) -> list[dict[str, Any]]:
    """The echo and ``controllers``, ``rounds`` times in turn (``seconds`` [s] each time);
    one merged result per controller (:func:`merge_rounds`), the echo first, each judged
    against the echo round by round (:func:`judge`)."""
    order = [ECHO, *[c for c in dict.fromkeys(controllers) if c != ECHO]]
    runs: dict[str, list[dict[str, Any]]] = {c: [] for c in order}
    for i in range(rounds):
        for c in order:
            r = run(cfg_path, seconds, rate_hz, c, goal, workdir, plant, tag=f"{c}-{i}")
            r["lost_fraction"] = r["lost_commands"] / max(r["states"], 1)
            runs[c].append(r)
    results = [merge_rounds(runs[c]) for c in order]
    for r in results:
        r["vs_echo"] = judge(runs[ECHO], r)
    return results


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wamqp bench latency", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(default_config_path()))
    p.add_argument("--seconds", type=float, default=30.0,
                   help="run length of each controller per round [s] (default 30)")
    p.add_argument("--rate", type=float, default=1000.0, help="bridge rate [Hz] (default 1000)")
    p.add_argument("--controller", nargs="+", choices=[ECHO, *CONTROLLERS], default=["qp"],
                   help="one or more of: qp: the daemon's configured controller "
                        "(controller.backend); numpy / fast: the numpy or compiled tick; "
                        "hold: a no-op one (service cost alone); echo: a raw Zenoh echo "
                        "instead of the daemon (the floor; always run)")
    p.add_argument("--rounds", type=int, default=1,
                   help="run the echo and the controllers this many times in turn")
    p.add_argument("--goal", choices=["none", "reachable", "squeeze"], default="reachable",
                   help="goal sent at the start (default: reachable)")
    p.add_argument("--plant", choices=["quasistatic", "kinematic"], default="quasistatic",
                   help="bridge plant: the quasi-static sim, or q += dq·dt (transport only)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--keep-logs", type=Path, default=None, metavar="DIR",
                   help="keep the daemon/bridge logs here")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="wamqp-bench-") as tmp:
        work = args.keep_logs or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        try:
            results = run_all(args.config, seconds=args.seconds, rate_hz=args.rate,
                              controllers=args.controller, goal=args.goal, plant=args.plant,
                              workdir=work, rounds=max(1, args.rounds))
        except NoAnswerError as err:
            print(f"wamqp bench latency: {err} (logs: {work})", file=sys.stderr)
            return 1
    ok = all(r["vs_echo"]["pass"] for r in results)
    if args.json:
        print(json.dumps({"results": results, "pass": ok}, indent=2))
    else:
        print(f"wamqp latency benchmark (rounds {max(1, args.rounds)}; the echo is the floor)")
        print("\n".join(_report(x) for r in results for x in r["rounds"]))
        print(_table(results))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
