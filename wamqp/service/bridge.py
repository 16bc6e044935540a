"""The hardware-bridge runner, generic over a plant (quasi-static, MuJoCo, …).

A plant has ``n_joints``, ``link_names``, ``reset()``, ``step(dq_cmd_rad_s, dt_s)``,
``stop_joints()`` and ``measure(stamp_s) -> RobotState``. The runner publishes the
plant's measurements on ``…/state`` and applies the commands from ``…/cmd``:

* **real time** (default): a fixed-rate loop (``rate_hz`` ≤ 1 kHz) that steps the
  plant with the latest command, then publishes the new state. State stamps are
  seconds since the bridge started.
* **lockstep**: publish a state, wait for the command answering it (its
  ``state_seq``), then step by ``1/rate_hz`` — deterministic and as fast as the
  daemon answers. State stamps are simulated time.

Watchdog: no fresh command for ``watchdog_s`` → ``plant.stop_joints()`` and zero
velocity until commands come back (logged and published as a bridge event).

The runner measures, per state, the time from publishing it to receiving the
command that answers it (``latency``), and counts commands that never came
(``lost``: a state is lost once a newer one was answered — the daemon never answers an
older state after a newer one — or after 1000 newer states, or at the end of the run)
and those that came after the next state was due (``late``).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from wamqp.exceptions import (
    ConfigError,
    InvalidMessageError,
    UnsupportedVersionError,
    WamqpError,
)
from wamqp.service import protocol as wire
from wamqp.sim.plant import Plant
from wamqp.sim.runlog import RunLog

log = logging.getLogger(__name__)

#: Highest real-time rate the runner accepts [Hz].
MAX_RATE_HZ = 1000.0


@dataclass
class BridgeOptions:
    """``rate_hz`` [Hz] (≤ 1 kHz), ``watchdog_s`` [s]; ``duration_s`` [s] stops the run
    after that long (wall time in real time, simulated time in lockstep); ``record``
    keeps a :class:`RunLog` of every step (for plots); ``stats_window_s`` [s] adds
    per-window latency figures to the statistics (``wamqp bench soak``)."""

    rate_hz: float = 500.0
    lockstep: bool = False
    watchdog_s: float = 0.2
    duration_s: float | None = None
    record: bool = False
    force_min_n: float = 0.0
    force_max_n: float = 0.0
    stats_window_s: float | None = None
    #: The scene's dimension: 2 publishes protocol version 1 states, 3 version 2 (pose
    #: with a quaternion, forces ``[f_n, f_t1, f_t2]``).
    dimension: int = 2


@dataclass
class LatencyStats:
    """State-publish → command-receive latencies [s] and command accounting.

    ``received_s`` [s since the run started] is when each latency was measured;
    ``watchdog_s`` when the watchdog stopped the joints, ``lost_s`` when a state was
    given up as unanswered.
    """

    latencies_s: list[float] = field(default_factory=list)
    received_s: list[float] = field(default_factory=list)
    watchdog_at_s: list[float] = field(default_factory=list)
    lost_at_s: list[float] = field(default_factory=list)
    states: int = 0
    commands: int = 0
    lost: int = 0
    late: int = 0
    invalid_commands: int = 0
    overruns: int = 0
    watchdog_stops: int = 0

    def windows(self, window_s: float) -> list[dict[str, float | int]]:
        """Per ``window_s`` [s] of the run: answered states, latency median/p99/max [s],
        late answers (> ``late_s``), lost states and watchdog stops in that window."""
        lat = np.asarray(self.latencies_s)
        t = np.asarray(self.received_s)
        ends = [t.max() if t.size else 0.0, *self.lost_at_s, *self.watchdog_at_s]
        n_win = int(max(ends) // window_s) + 1
        out: list[dict[str, float | int]] = []
        for i in range(n_win):
            lo, hi = i * window_s, (i + 1) * window_s
            w = lat[(t >= lo) & (t < hi)]
            out.append({
                "t_start_s": lo, "answered": int(w.size),
                "latency_median_s": float(np.median(w)) if w.size else float("nan"),
                "latency_p99_s": float(np.percentile(w, 99)) if w.size else float("nan"),
                "latency_max_s": float(w.max()) if w.size else float("nan"),
                "lost": sum(lo <= x < hi for x in self.lost_at_s),
                "watchdog_stops": sum(lo <= x < hi for x in self.watchdog_at_s),
            })
        return out

    def summary(self) -> dict[str, float | int]:
        lat = np.asarray(self.latencies_s)
        pct = (lambda p: float(np.percentile(lat, p))) if lat.size else (lambda p: float("nan"))
        return {
            "states": self.states, "commands": self.commands, "answered": int(lat.size),
            "lost": self.lost, "late": self.late, "invalid_commands": self.invalid_commands,
            "loop_overruns": self.overruns, "watchdog_stops": self.watchdog_stops,
            "latency_median_s": pct(50), "latency_p99_s": pct(99),
            "latency_max_s": float(lat.max()) if lat.size else float("nan"),
        }


class BridgeRunner:
    """Run ``plant`` on ``session`` under ``keys`` until :meth:`request_stop`."""

    def __init__(self, plant: Plant, session: zenoh.Session, keys: wire.Keys,
                 options: BridgeOptions) -> None:
        if not 0 < options.rate_hz <= MAX_RATE_HZ:
            raise ConfigError(f"must be in (0, {MAX_RATE_HZ:g}] Hz", field="rate_hz")
        self.plant = plant
        self.session = session
        self.keys = keys
        self.opts = options
        self.n = int(plant.n_joints)
        self.dt_s = 1.0 / options.rate_hz
        self.stats = LatencyStats()
        self.msgs = wire.messages(options.dimension)
        self.runlog: RunLog | None = (
            RunLog(list(plant.link_names), options.force_min_n, options.force_max_n)
            if options.record else None
        )
        self._lock = threading.Lock()
        self._cmd_dq = np.zeros(self.n)
        self._cmd_mono: float | None = None
        self._awaiting_seq = -1
        self._answered = threading.Event()
        self._published: OrderedDict[int, float] = OrderedDict()  # seq → publish time
        # A plain flag, not an Event: request_stop() runs in signal handlers, and an
        # Event.set() there deadlocks if the signal interrupted that Event's own lock.
        self._stopping = False
        self._stopped_by_watchdog = True  # nothing to stop before the first command
        self._last_invalid_log = 0.0
        self._seq = 0
        self._t0 = time.monotonic()  # reset when the run starts
        self._entities: list[Any] = []

    # ------------------------------------------------------------------ wiring

    def request_stop(self) -> None:
        """Ask the loop to end (safe to call from a signal handler: takes no lock)."""
        self._stopping = True

    @property
    def stop_requested(self) -> bool:
        return self._stopping

    def _declare(self) -> None:
        s, k = self.session, self.keys
        self._pub_state = s.declare_publisher(
            k.state, encoding=wire.ENCODING, express=True, priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP,  # never block the loop
        )
        self._pub_events = s.declare_publisher(k.events, encoding=wire.ENCODING)
        self._entities += [self._pub_state, self._pub_events]
        self._entities.append(s.declare_subscriber(k.cmd, self._on_cmd))
        self._token = s.liveliness().declare_token(k.alive_bridge)

    def _undeclare(self) -> None:
        for ent in [self._token, *reversed(self._entities)]:
            try:
                ent.undeclare()
            except Exception as err:  # pragma: no cover
                log.debug("undeclare failed: %s", err)

    def _event(self, level: wire.Level, code: str, message: str) -> None:
        {"info": log.info, "warning": log.warning, "error": log.error}[level.value](
            "%s: %s", code, message)
        with contextlib.suppress(Exception):
            self._pub_events.put(wire.encode(wire.EventMsg(
                version=self.msgs.version, stamp_s=time.time(), source="bridge", level=level,
                code=code, message=message)))

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        try:
            cmd = wire.decode(wire.CmdMsg, sample.payload.to_bytes())
            if cmd.version != self.msgs.version:  # a daemon serving the other dimension
                raise UnsupportedVersionError(
                    f"command of protocol version {cmd.version}, this bridge's scene speaks "
                    f"version {self.msgs.version}", field="version")
            dq = np.asarray(cmd.dq, dtype=float)
            if dq.shape != (self.n,):
                raise InvalidMessageError(f"has {dq.size} entries, expected {self.n}",
                                          field="dq")
        except WamqpError as err:
            with self._lock:
                self.stats.invalid_commands += 1
                if now - self._last_invalid_log > 1.0:
                    self._last_invalid_log = now
                    log.warning("command rejected: %s", err)
            return
        if cmd.mode == "hold":
            dq = np.zeros(self.n)
        with self._lock:
            self.stats.commands += 1
            t_pub = self._published.pop(cmd.state_seq, None)
            # The daemon never answers a state older than one it answered: states
            # published before this one and still unanswered are lost, now.
            while self._published:
                oldest = next(iter(self._published))
                if oldest >= cmd.state_seq:
                    break
                self._published.popitem(last=False)
                self.stats.lost += 1
                self.stats.lost_at_s.append(now - self._t0)
            if t_pub is not None:
                lat = now - t_pub
                self.stats.latencies_s.append(lat)
                self.stats.received_s.append(now - self._t0)
                if lat > self.dt_s and not self.opts.lockstep:
                    self.stats.late += 1
            self._cmd_dq = dq
            self._cmd_mono = now
            if cmd.state_seq == self._awaiting_seq:
                self._answered.set()

    # ------------------------------------------------------------------ loop

    def _publish(self, stamp_s: float) -> int:
        st = self.plant.measure(stamp_s)
        seq = self._seq
        self._seq += 1

        def lst(a: np.ndarray | None) -> list[Any] | None:
            return None if a is None else np.asarray(a, dtype=float).tolist()

        msgs = self.msgs
        msg = msgs.state(
            version=msgs.version, seq=seq, stamp_s=stamp_s, q=lst(st.q_rad) or [],
            dq=lst(st.dq_rad_s), effort=lst(st.effort_nm),
            object=None if st.object_pose is None else msgs.pose_to_wire(st.object_pose),
            forces=lst(st.contact_forces_n),
        )
        payload = wire.encode(msg)
        with self._lock:
            self._awaiting_seq = seq
            self._answered.clear()
            self._published[seq] = time.monotonic()
            while len(self._published) > 1000:  # unanswered for ~1 s or more: lost
                self._published.popitem(last=False)
                self.stats.lost += 1
                self.stats.lost_at_s.append(time.monotonic() - self._t0)
        self._pub_state.put(payload)
        self.stats.states += 1
        if self.runlog is not None:
            k = len(self.plant.link_names)
            self.runlog.append(
                stamp_s, st.q_rad,
                st.object_pose if st.object_pose is not None
                else np.full(msgs.pose_size, np.nan),
                st.contact_forces_n if st.contact_forces_n is not None
                else np.zeros((k, msgs.force_size)),
                self._cmd_dq,
            )
        return seq

    def _watchdog(self, now: float) -> None:
        """No fresh command for ``watchdog_s`` → stop the joints (once per outage)."""
        with self._lock:
            fresh = self._cmd_mono is not None and now - self._cmd_mono <= self.opts.watchdog_s
            if fresh:
                self._stopped_by_watchdog = False
                return
            if self._stopped_by_watchdog:
                return
            age = now - (self._cmd_mono or now)
            self._stopped_by_watchdog = True
            self._cmd_dq = np.zeros(self.n)
            self.stats.watchdog_stops += 1
            self.stats.watchdog_at_s.append(now - self._t0)
        self.plant.stop_joints()
        self._event(wire.Level.WARNING, "watchdog_stop",
                    f"no fresh command for {age:.3f} s (watchdog {self.opts.watchdog_s} s): "
                    "joints stopped")

    def _wait_answer(self, timeout_s: float) -> bool:
        """Wait for the command answering the last state; wakes every 50 ms for a stop."""
        deadline = time.monotonic() + timeout_s
        while not self._stopping:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            if self._answered.wait(min(left, 0.05)):
                return True
        return False

    def _command(self) -> np.ndarray:
        with self._lock:
            return self._cmd_dq.copy()

    def run(self) -> LatencyStats:
        """Declare, run until stopped (or ``duration_s``), stop the joints, undeclare."""
        self._declare()
        self._t0 = time.monotonic()
        mode = "lockstep" if self.opts.lockstep else f"real time at {self.opts.rate_hz:g} Hz"
        log.info("bridge running (%s, %d joints, watchdog %.3f s) on %s", mode, self.n,
                 self.opts.watchdog_s, self.keys.prefix)
        try:
            if self.opts.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            self.plant.stop_joints()
            time.sleep(0.05)  # let in-flight answers arrive before counting the lost ones
            with self._lock:
                self.stats.lost += len(self._published)
                self.stats.lost_at_s += [time.monotonic() - self._t0] * len(self._published)
                self._published.clear()
            self._undeclare()
            log.info("bridge stopped: %s", self.stats.summary())
        return self.stats

    def _run_realtime(self) -> None:
        t0 = time.monotonic()
        next_t = t0
        self._publish(0.0)
        while not self._stopping:
            next_t += self.dt_s
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                self.stats.overruns += 1
                if delay < -0.5 * self.dt_s:  # behind: resynchronise, never burst states
                    next_t = time.monotonic()
            now = time.monotonic()
            self._watchdog(now)
            self.plant.step(self._command(), self.dt_s)
            self._publish(now - t0)
            if self.opts.duration_s is not None and now - t0 >= self.opts.duration_s:
                break

    def _run_lockstep(self) -> None:
        sim_t = 0.0
        while not self._stopping:
            self._publish(sim_t)
            answered = self._wait_answer(self.opts.watchdog_s)
            if self._stopping:
                break
            self._watchdog(time.monotonic())
            if not answered:
                continue  # republish (new seq) without advancing time
            self.plant.step(self._command(), self.dt_s)
            sim_t += self.dt_s
            if self.opts.duration_s is not None and sim_t >= self.opts.duration_s:
                break
