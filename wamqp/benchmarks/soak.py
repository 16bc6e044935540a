"""``wamqp bench soak``: daemon + real-time bridge for minutes, with goal churn.

Starts ``wamqp daemon`` and ``wamqp sim`` (real time at ``--rate``, default 1 kHz) as
two processes on a free loopback port and, for ``--minutes`` (or ``--seconds``),
keeps sending goals from this process: reachable object goals (back and forth along
the grasp's free direction), joint goals where the arms are, cancels of the running
goal, and malformed or impossible goals that must be refused. It reports:

* state → command latency [ms] per window (``--window``, default 60 s, 10 s for runs
  shorter than 2 minutes): median, p99, max, measured in the bridge;
* lost commands (states never answered: superseded in the daemon, or lost in
  transport), bridge watchdog stops, invalid commands;
* resident memory (``VmRSS`` from ``/proc/<pid>/status``) of the daemon process
  sampled every second: after the first window (warm-up) and at the end, growth;
* goals: sent, accepted, refused (with the expected error), their terminal states
  queried by id at the end — every accepted goal must have ended.

Plant: ``--plant kinematic`` (default; ``q += dq·dt``, no contacts: the quasi-static
plant's ≈ 1.3 ms step cannot sustain 1 kHz) or ``quasistatic`` (use ``--rate 500``).
The daemon runs its default controller (``--controller default``: the configured
one, as ``wamqp daemon`` builds it).

Exit status 0 when the correctness properties hold (daemon alive, no invalid
command, no non-finite status field, every accepted goal terminal, every bad goal
refused); the timing and memory *targets* are reported (``targets_met``), not
enforced.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import random
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wamqp.benchmarks.latency import CONTROLLERS
from wamqp.config import default_config_path, load_config
from wamqp.exceptions import InvalidMessageError
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.client import NoAnswerError, RequestError, request, wait_bridge_alive
from wamqp.service.launch import Child, loopback_endpoint

log = logging.getLogger("wamqp.soak")

PLANTS = {"kinematic": "wamqp.benchmarks.latency:KinematicPlant", "quasistatic": None}
#: Goals the daemon must refuse: (payload, expected error code).
BAD_GOALS: list[tuple[bytes, str]] = [
    (b'{"object": [0.0, 0.3', "invalid_message"),
    (b'{"q": [0.5, 1.0]}', "invalid_joints"),
    (b'{"q": [9, 9, 9, 9, 9, 9]}', "invalid_joints"),
    (b'{"object": [0.5, 0.9, 0.0]}', "invalid_goal"),
    (b'{"object": [0.0, 0.3, 0.0], "speed": 2}', "invalid_goal"),
    (b'{"object": [0.0, 0.3, 0.0], "version": 99}', "unsupported_version"),
    (b'[1, 2, 3]', "invalid_message"),
]
#: Targets for a 10-minute run (reported, not enforced).
TARGET_P99_MS = 1.0
TARGET_RSS_GROWTH_MB = 20.0


def rss_mb(pid: int) -> float | None:
    """Resident set size of process ``pid`` [MB] (``VmRSS``), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


@dataclass
class Churn:
    """The goal traffic of one soak run and what became of it."""

    sent: Counter[str] = field(default_factory=Counter)
    accepted: list[str] = field(default_factory=list)
    refused_as_expected: int = 0
    refused_unexpectedly: list[str] = field(default_factory=list)
    bad_accepted: list[str] = field(default_factory=list)
    cancels: int = 0
    no_answer: int = 0


def _finite_status(st: wire.StatusMsg) -> bool:
    vals = [st.distance_to_goal, st.rho, st.chi, st.max_normal_force_n,
            *(st.q or []), *(st.object or []), *(x for f in st.forces for x in f)]
    return all(math.isfinite(v) for v in vals)


def run(cfg_path: str, seconds: float, rate_hz: float, plant: str, controller: str,
        window_s: float, goal_period_s: float, workdir: Path, seed: int = 0,
        actions: int | None = None) -> dict[str, Any]:
    """Run one soak of ``seconds`` [s] with the bridge at ``rate_hz`` [Hz], latency
    windows of ``window_s`` [s] and a churn action every ≈ ``goal_period_s`` [s];
    logs go to ``workdir``. Returns the figures (latencies in ms, memory in MB).

    With ``actions`` the soak is counted, not timed: exactly that many churn actions
    (each followed by a status poll), then the bridge is stopped; ``seconds`` is only
    the outer guard on the bridge. What it did then depends on the seed, not on how
    fast the machine is (the test uses this)."""
    from wamqp import scenarios

    cfg = load_config(cfg_path)
    keys = wire.Keys(cfg.robot.name)
    rng = random.Random(seed)
    back = scenarios.reachable_object_goal(cfg, distance_m=0.0)
    forth = scenarios.reachable_object_goal(cfg, distance_m=0.02)
    targets = [[float(v) for v in g.object_pose] for g in (forth, back)]
    endpoint = loopback_endpoint()
    stats_path = workdir / "bridge-stats.json"
    daemon_args = ["daemon", "--config", cfg_path, "--listen", endpoint, "--no-planner"]
    if controller != "default":
        daemon_args += ["--controller-factory", CONTROLLERS[controller]]
    daemon: Child | None = None
    bridge: Child | None = None
    session = None
    churn = Churn()
    rss: list[tuple[float, float]] = []  # (s since the bridge started, MB)
    statuses = 0
    nonfinite_status = 0
    last_status: wire.StatusMsg | None = None
    ended: dict[str, wire.StatusMsg] = {}
    daemon_exit: int | None = None
    load_start = os.getloadavg()[0]
    try:
        daemon = Child(daemon_args, workdir / "daemon.log")
        session = zs.open_session(zs.SessionOptions(mode="client", connect=[endpoint],
                                                    connect_timeout_s=60.0))
        bridge_args = ["sim", "--config", cfg_path, "--connect", endpoint, "--rate",
                       str(rate_hz), "--duration", str(seconds), "--stats-json",
                       str(stats_path), "--stats-window", str(window_s)]
        if PLANTS[plant]:
            bridge_args += ["--plant-factory", str(PLANTS[plant])]
        bridge = Child(bridge_args, workdir / "bridge.log")
        t_bridge = time.monotonic()
        try:
            wait_bridge_alive(session, keys, 60.0, poll_s=0.1)
        except NoAnswerError as err:
            raise NoAnswerError(f"{err}; see {workdir}") from None
        churn_end = t_bridge + seconds - 2.0 if actions is None else math.inf
        next_goal = time.monotonic()
        next_rss = next_status = time.monotonic()
        n_goal = 0
        final_cancel = False
        while bridge.poll() is None and daemon.poll() is None:
            now = time.monotonic()
            if now >= next_rss:
                next_rss += 1.0
                m = rss_mb(daemon.pid)
                if m is not None:
                    rss.append((now - t_bridge, m))
            if now >= next_status:
                next_status += 0.5
                with contextlib.suppress(RequestError, NoAnswerError, InvalidMessageError):
                    last_status = wire.decode(wire.StatusMsg,
                                              request(session, keys.status, None, 2.0))
                    statuses += 1
                    nonfinite_status += not _finite_status(last_status)
            if now >= next_goal and now < churn_end:
                next_goal += goal_period_s * rng.uniform(0.5, 1.5)
                n_goal += 1
                _churn_step(session, keys, rng, churn, n_goal, targets, last_status)
                if actions is not None:
                    next_status = now  # one status poll per counted action
                    if n_goal >= actions:
                        churn_end = now
            if now >= churn_end and not final_cancel:
                final_cancel = True  # end the running goal while the bridge still runs
                with contextlib.suppress(RequestError, NoAnswerError):
                    request(session, keys.cancel, b"{}", 2.0)
                if actions is not None:
                    break
            time.sleep(0.02)
        if actions is not None:
            bridge.stop()  # SIGINT: the bridge writes its stats and exits 0
        bridge.wait(timeout_s=seconds + 60)
        bstats = json.loads(stats_path.read_text())
        time.sleep(max(0.0, 3 * cfg.service.state_timeout_s))
        for gid in churn.accepted:
            with contextlib.suppress(RequestError, NoAnswerError, InvalidMessageError):
                ended[gid] = wire.decode(wire.StatusMsg, request(
                    session, keys.status, wire.encode(wire.StatusRequest(id=gid)), 5.0))
        daemon_alive = daemon.poll() is None
    finally:
        zs.close_session(session)
        if bridge is not None:
            bridge.stop()
        if daemon is not None:
            daemon_exit = daemon.stop()
    return _figures(bstats, churn, ended, rss, last_status, statuses, nonfinite_status,
                    daemon_alive, daemon_exit, window_s, seconds, rate_hz, plant, controller,
                    load_start)


def _churn_step(session: Any, keys: wire.Keys, rng: random.Random, churn: Churn, n: int,
                targets: list[list[float]], last: wire.StatusMsg | None) -> None:
    """One churn action: a reachable goal, a joint goal, a cancel or a bad goal."""
    r = rng.random()
    gid = f"soak-{n}"
    if r < 0.45:
        kind, payload = "object", {"id": gid, "object": targets[n % 2], "timeout_s": 5.0}
    elif r < 0.60 and last is not None and last.q is not None:
        kind, payload = "joints", {"id": gid, "q": last.q, "timeout_s": 5.0}
    elif r < 0.80:
        churn.sent["cancel"] += 1
        churn.cancels += 1
        with contextlib.suppress(RequestError, NoAnswerError):  # unknown_goal when idle
            request(session, keys.cancel, b"{}", 2.0)
        return
    else:
        raw, code = BAD_GOALS[rng.randrange(len(BAD_GOALS))]
        churn.sent["bad"] += 1
        try:
            rep = wire.decode(wire.GoalReply, request(session, keys.goal, raw, 5.0))
            churn.bad_accepted.append(rep.goal_id)
        except RequestError as err:
            if err.code.value == code:
                churn.refused_as_expected += 1
            else:
                churn.refused_unexpectedly.append(f"{raw!r}: {err}")
        except NoAnswerError:
            churn.no_answer += 1
        return
    churn.sent[kind] += 1
    try:
        rep = wire.decode(wire.GoalReply, request(session, keys.goal,
                                                  json.dumps(payload).encode(), 5.0))
        churn.accepted.append(rep.goal_id)
    except RequestError as err:
        churn.refused_unexpectedly.append(f"{kind} goal {gid}: {err}")
    except NoAnswerError:
        churn.no_answer += 1


def _figures(bstats: dict[str, Any], churn: Churn, ended: dict[str, wire.StatusMsg],
             rss: list[tuple[float, float]], last: wire.StatusMsg | None, statuses: int,
             nonfinite_status: int, daemon_alive: bool, daemon_exit: int | None,
             window_s: float, seconds: float, rate_hz: float, plant: str, controller: str,
             load_start: float) -> dict[str, Any]:
    ms = 1e3
    windows = [{
        "t_start_s": w["t_start_s"], "answered": w["answered"],
        "latency_median_ms": w["latency_median_s"] * ms,
        "latency_p99_ms": w["latency_p99_s"] * ms, "latency_max_ms": w["latency_max_s"] * ms,
        "lost": w["lost"], "watchdog_stops": w["watchdog_stops"],
    } for w in bstats.get("windows", [])]
    mem = np.asarray([m for _, m in rss]) if rss else np.zeros(1)
    after_warmup = next((m for t, m in rss if t >= window_s), float(mem[0]))
    outcomes = Counter(
        (st.state.value + (f"/{st.error_code.value}" if st.error_code.value else ""))
        for st in ended.values())
    not_terminal = [g for g in churn.accepted if g not in ended or not ended[g].state.terminal]
    tick = last.tick if last else wire.TickStats()
    r: dict[str, Any] = {
        "seconds": seconds, "rate_hz": rate_hz, "plant": plant, "controller": controller,
        "window_s": window_s, "windows": windows,
        "states": bstats["states"], "answered": bstats["answered"],
        "lost_commands": bstats["lost"], "late_commands": bstats["late"],
        "invalid_commands": bstats["invalid_commands"],
        "watchdog_stops": bstats["watchdog_stops"],
        "bridge_loop_overruns": bstats["loop_overruns"],
        "latency_median_ms": bstats["latency_median_s"] * ms,
        "latency_p99_ms": bstats["latency_p99_s"] * ms,
        "latency_max_ms": bstats["latency_max_s"] * ms,
        "worst_window_p99_ms": max((w["latency_p99_ms"] for w in windows), default=math.nan),
        "daemon_ticks": tick.count, "daemon_tick_mean_ms": tick.mean_s * ms,
        "daemon_tick_p99_ms": tick.p99_s * ms, "daemon_tick_overruns": tick.overruns,
        "daemon_state_gaps": last.state_gaps if last else None,
        "daemon_states_skipped": last.states_skipped if last else None,
        "rss_start_mb": float(mem[0]), "rss_after_warmup_mb": after_warmup,
        "rss_end_mb": float(mem[-1]), "rss_max_mb": float(mem.max()),
        "rss_growth_mb": float(mem[-1]) - after_warmup,
        "rss_growth_from_start_mb": float(mem[-1] - mem[0]),
        "goals_sent": dict(churn.sent), "goals_accepted": len(churn.accepted),
        "bad_goals_refused": churn.refused_as_expected,
        "bad_goals_accepted": churn.bad_accepted,
        "refused_unexpectedly": churn.refused_unexpectedly, "no_answer": churn.no_answer,
        "goal_outcomes": dict(outcomes), "goals_not_terminal": not_terminal,
        "statuses_polled": statuses, "nonfinite_status": nonfinite_status,
        "daemon_alive_at_end": daemon_alive, "daemon_exit_code": daemon_exit,
        "cpu_count": os.cpu_count(), "loadavg_1min_start": load_start,
        "loadavg_1min_end": os.getloadavg()[0],
    }
    r["correct"] = bool(
        daemon_alive and daemon_exit == 0 and r["invalid_commands"] == 0
        and nonfinite_status == 0 and not not_terminal and not churn.bad_accepted
        and not churn.refused_unexpectedly and churn.accepted)
    r["targets_met"] = {
        "zero_lost_commands": r["lost_commands"] == 0,
        f"p99_le_{TARGET_P99_MS:g}ms_every_window": bool(
            windows and all(w["latency_p99_ms"] <= TARGET_P99_MS for w in windows)),
        f"rss_growth_le_{TARGET_RSS_GROWTH_MB:g}mb": r["rss_growth_mb"] <= TARGET_RSS_GROWTH_MB,
    }
    return r


def _report(r: dict[str, Any]) -> str:
    lines = [
        f"wamqp soak: {r['seconds']:g} s at {r['rate_hz']:g} Hz real time, plant={r['plant']}, "
        f"controller={r['controller']}; {r['cpu_count']} CPUs, load "
        f"{r['loadavg_1min_start']:.2f} → {r['loadavg_1min_end']:.2f}",
        f"  latency per {r['window_s']:g} s window (ms): t0 / answered / median / p99 / max "
        "/ lost / watchdog",
    ]
    for w in r["windows"]:
        lines.append(f"    {w['t_start_s']:6.0f} s {w['answered']:7d} "
                     f"{w['latency_median_ms']:7.3f} "
                     f"{w['latency_p99_ms']:7.3f} {w['latency_max_ms']:8.3f} {w['lost']:4d} "
                     f"{w['watchdog_stops']:3d}")
    lines += [
        f"  whole run: median {r['latency_median_ms']:.3f} ms, p99 {r['latency_p99_ms']:.3f} ms, "
        f"max {r['latency_max_ms']:.3f} ms; states {r['states']}, lost {r['lost_commands']}, "
        f"late {r['late_commands']}, invalid commands {r['invalid_commands']}, watchdog stops "
        f"{r['watchdog_stops']}, bridge overruns {r['bridge_loop_overruns']}",
        f"  daemon: {r['daemon_ticks']} ticks, mean {r['daemon_tick_mean_ms']:.3f} ms, p99 "
        f"{r['daemon_tick_p99_ms']:.3f} ms, overruns {r['daemon_tick_overruns']}, gaps "
        f"{r['daemon_state_gaps']}, skipped {r['daemon_states_skipped']}",
        f"  daemon RSS: start {r['rss_start_mb']:.1f} MB, after warm-up "
        f"{r['rss_after_warmup_mb']:.1f} MB, end {r['rss_end_mb']:.1f} MB (growth "
        f"{r['rss_growth_mb']:+.1f} MB), max {r['rss_max_mb']:.1f} MB",
        f"  goals: sent {r['goals_sent']}, accepted {r['goals_accepted']}, bad refused "
        f"{r['bad_goals_refused']}, outcomes {r['goal_outcomes']}, not terminal "
        f"{len(r['goals_not_terminal'])}, no answer {r['no_answer']}",
        f"  correct: {r['correct']}; targets: {r['targets_met']}",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wamqp bench soak", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(default_config_path()))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--minutes", type=float, default=None, help="run length [min]")
    g.add_argument("--seconds", type=float, default=None, help="run length [s] (default 60)")
    p.add_argument("--rate", type=float, default=1000.0, help="bridge rate [Hz] (default 1000)")
    p.add_argument("--plant", choices=list(PLANTS), default="kinematic",
                   help="kinematic: q += dq·dt (sustains 1 kHz); quasistatic: the contact sim")
    p.add_argument("--controller", choices=["default", *CONTROLLERS], default="default",
                   help="default: the daemon's configured controller")
    p.add_argument("--window", type=float, default=None, metavar="S",
                   help="latency window [s] (default 60, or 10 for runs under 2 min)")
    p.add_argument("--goal-period", type=float, default=1.0, metavar="S",
                   help="mean time between churn actions [s] (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--keep-logs", type=Path, default=None, metavar="DIR")
    args = p.parse_args(argv)
    seconds = 60.0 * args.minutes if args.minutes is not None else (args.seconds or 60.0)
    window = args.window or (60.0 if seconds >= 120 else 10.0)
    with tempfile.TemporaryDirectory(prefix="wamqp-soak-") as tmp:
        work = args.keep_logs or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        r = run(args.config, seconds, args.rate, args.plant, args.controller, window,
                args.goal_period, work, args.seed)
    print(json.dumps(r, indent=2) if args.json else _report(r))
    return 0 if r["correct"] else 1
