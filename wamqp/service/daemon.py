"""The controller daemon: wraps a controller and serves it over Zenoh.

This module is the Zenoh adapter: it declares the publishers, subscribers,
queryables and the liveliness token, and wires them to the Zenoh-free parts —
:mod:`~wamqp.service.intake` (latest value wins, seq window, bridge health),
:mod:`~wamqp.service.goals` (goal life cycle), :mod:`~wamqp.service.planning`,
:mod:`~wamqp.service.stats` (tick times) and :mod:`~wamqp.service.status`. It does no
math: every number a command carries comes from the controller's ``step``; the daemon
only validates messages on the way in and commands on the way out. Error replies carry
the raised :class:`~wamqp.exceptions.WamqpError`'s ``code``.

Threads:

* Zenoh callback threads: the state subscriber runs the tick itself, in the callback,
  when nothing else is ticking and the last :data:`INLINE_AFTER_TICKS` ticks were
  short (≤ :data:`INLINE_TICK_BUDGET_S`): decode, step the controller, validate and
  publish the command, advance the goal life cycle, with no thread hand-off on the
  way. Otherwise it only stores the latest raw sample and wakes the tick thread
  (*latest value wins*: while ticks are slow the states that arrive meanwhile
  supersede each other instead of queueing; after one slow inline tick, the burst that
  queued behind it is let in before the tick thread takes the newest). The
  goal/cancel/status queryables validate and reply; the liveliness subscriber notes
  the bridge's token.
* ``tick`` thread: ticks the states handed to it (waits for one, never busy-waits,
  applies the rate cap), and every 5 ms checks the bridge: when no fresh state arrives
  for ``state_timeout_s`` or the bridge's liveliness token goes away, it holds and
  aborts the goal with ``bridge_lost``; ticking recovers when states return. One lock
  (``_tick_lock``) makes the two ways of ticking exclusive, so the intake's seq window
  sees one state at a time.
* ``status`` thread: publishes ``…/status`` at ``status_rate_hz`` (≥ 10 Hz).
* ``planning`` threads (only for goals with obstacles, when a planner is plugged in,
  and one per ``…/plan`` query).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import logging
import math
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import zenoh

from wamqp.config import SceneConfig
from wamqp.control.types import Command, Diagnostics, Goal, Mode, RobotState
from wamqp.exceptions import (
    BridgeLostError,
    ErrorCode,
    PlanningUnavailableError,
    WamqpError,
)
from wamqp.service import protocol as wire
from wamqp.service.goals import (
    EndedGoal,
    GoalLifecycle,
    GoalRecord,
    ObjectClearance,
    goal_from_request,
)
from wamqp.service.goals import validate_goals as _validate_goals
from wamqp.service.intake import LatestState, StateIntake, Verdict, parse_state
from wamqp.service.planning import GoalPlanning, Planner, plan_reply, plan_waypoints
from wamqp.service.protocol import GoalState, Level
from wamqp.service.stats import TickStatistics
from wamqp.service.status import status_msg

log = logging.getLogger(__name__)

#: A tick (decode, step, publish) longer than this [s] hands the next states to the tick
#: thread instead of ticking in the Zenoh callback: the callback blocks the link's
#: receive path, so a slow tick there would queue states in the transport, in order,
#: rather than let the newest supersede them (half the 1 ms period of a 1 kHz bridge).
INLINE_TICK_BUDGET_S = 0.5e-3
#: Ticks in a row within the budget before the callback ticks inline (a slow
#: controller is never ticked there; one slow tick sends the next ones back here).
INLINE_AFTER_TICKS = 50
#: After a tick overran the budget in the callback, the states that queued behind it
#: arrive in a burst: the tick thread waits until none came for this long [s], so that
#: it takes the newest of them.
BURST_QUIET_S = 2e-4

__all__ = ["ControllerLike", "Daemon", "DaemonOptions", "Planner"]


class ControllerLike(Protocol):
    """What the daemon needs of :class:`wamqp.control.controller.Controller`."""

    n_joints: int
    link_names: list[str]

    @property
    def goal(self) -> Goal | None: ...
    def set_goal(self, goal: Goal) -> None: ...
    def clear_goal(self) -> None: ...
    def step(self, state: RobotState) -> Command: ...
    def reset(self, state: RobotState | None = None) -> None: ...


@dataclass
class DaemonOptions:
    """Timings of the daemon (the defaults come from the scene config).

    ``max_rate_hz`` caps how often the controller is ticked [Hz] (a faster bridge
    has its surplus states superseded, never queued); ``state_timeout_s`` is the
    freshness limit [s] after which the bridge is ``stale``; ``solver_failure_ticks``
    consecutive failed solves abort the goal; a measured normal force above
    ``force_abort_factor × force_max_n`` aborts with ``path_tolerance_violated``.
    The last ``history`` goals are kept in full, the last ``ended_history`` ended ones
    as a summary (status by id answers for all of them). ``insecure_listen`` lists
    endpoints reachable from other machines without TLS: the daemon warns about them
    at start and every ``insecure_warning_period_s`` [s] (log WARNING + event).
    ``inline_tick_budget_s`` [s]: ticks run in the Zenoh callback while the last
    :data:`INLINE_AFTER_TICKS` each took at most this long (0: never).
    """

    max_rate_hz: float = 2000.0
    state_timeout_s: float = 0.1
    status_rate_hz: float = 20.0
    goal_timeout_s: float = 60.0
    solver_failure_ticks: int = 10
    force_abort_factor: float = 1.5
    history: int = 256
    ended_history: int = 16384
    insecure_listen: list[str] = field(default_factory=list)
    insecure_warning_period_s: float = 10.0
    inline_tick_budget_s: float = INLINE_TICK_BUDGET_S

    @classmethod
    def from_config(cls, cfg: SceneConfig, **overrides: Any) -> DaemonOptions:
        opts = cls(
            max_rate_hz=max(2000.0, 2.0 * cfg.controller.rate_hz),
            state_timeout_s=cfg.service.state_timeout_s,
            status_rate_hz=max(10.0, cfg.service.status_rate_hz),
            goal_timeout_s=cfg.service.goal_timeout_s,
        )
        for k, v in overrides.items():
            if v is not None:
                setattr(opts, k, v)
        return opts


class Daemon:
    """Serve ``controller`` on ``session`` under ``wamqp/<cfg.robot.name>``.

    Call :meth:`start` once, :meth:`stop` once (idempotent); the caller owns and
    closes the session afterwards. ``clock`` (monotonic [s]) is injectable for the
    parts' time; the tick loop's waits use real time.
    """

    def __init__(
        self,
        cfg: SceneConfig,
        controller: ControllerLike,
        session: zenoh.Session,
        options: DaemonOptions | None = None,
        planner: Planner | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.cfg = cfg
        self.controller = controller
        self.session = session
        self.opts = options or DaemonOptions.from_config(cfg)
        self.planner = planner
        self.keys = wire.Keys(cfg.robot.name)
        #: the scene's message set: version 1 (planar) or 2 (spatial); a message of the
        #: other version is refused naming ``version``
        self.msgs = wire.messages(cfg.dimension)
        self.version = self.msgs.version
        self._clearance = ObjectClearance(cfg) if self.version == 2 else None
        self.n_joints = int(controller.n_joints)
        self._zeros = [0.0] * self.n_joints  # the dq of every hold
        self.link_names = list(controller.link_names)
        self.clock = clock

        # Two locks, always taken in this order: ``_ctrl_lock`` guards the controller
        # (held through a tick), ``_lock`` the goal records and status fields (held
        # briefly, so status and queries never wait for a slow tick). RLocks: helpers nest.
        self._ctrl_lock = threading.RLock()
        self._lock = threading.RLock()
        self.latest = LatestState(clock)
        self.intake = StateIntake(state_timeout_s=self.opts.state_timeout_s, clock=clock)
        self.goals = GoalLifecycle(
            controller, self._event,
            force_limit_n=cfg.grasp.force_max_n * self.opts.force_abort_factor,
            solver_failure_ticks=self.opts.solver_failure_ticks,
            history=self.opts.history, ended_history=self.opts.ended_history, clock=clock)
        self.ticks = TickStatistics(period_s=1.0 / cfg.controller.rate_hz, clock=clock)
        self._goal_planning = (GoalPlanning(planner, self._planned, clock=clock)
                               if planner is not None else None)
        self._last_diag: Diagnostics | None = None
        self._cmd_seq = itertools.count()
        self._status_seq = itertools.count()

        self._tick_lock = threading.Lock()
        self._min_period_s = 1.0 / self.opts.max_rate_hz if self.opts.max_rate_hz > 0 else 0.0
        self._last_tick_mono = -float("inf")
        self._fast_streak = 0  # ticks in a row within INLINE_TICK_BUDGET_S
        self._inline_overran = False  # the last inline tick overran: a burst follows

        self._stop = threading.Event()
        self._stopped = False
        self._threads: list[threading.Thread] = []
        self._entities: list[Any] = []

    # ------------------------------------------------------------------ life cycle

    def start(self) -> None:
        """Declare publishers, subscribers, queryables and the liveliness token; start threads."""
        s, k = self.session, self.keys
        self._pub_cmd = s.declare_publisher(
            k.cmd, encoding=wire.ENCODING, express=True, priority=zenoh.Priority.REAL_TIME,
            # DROP: a stuck bridge must never block the tick thread (latest value wins)
            congestion_control=zenoh.CongestionControl.DROP,
        )
        self._pub_status = s.declare_publisher(k.status, encoding=wire.ENCODING)
        self._pub_events = s.declare_publisher(
            k.events, encoding=wire.ENCODING, congestion_control=zenoh.CongestionControl.DROP
        )
        self._entities += [self._pub_cmd, self._pub_status, self._pub_events]
        self._entities.append(s.declare_subscriber(k.state, self._on_state))
        self._entities.append(s.declare_queryable(k.goal, self._on_goal))
        self._entities.append(s.declare_queryable(k.cancel, self._on_cancel))
        self._entities.append(s.declare_queryable(k.plan, self._on_plan))
        self._entities.append(s.declare_queryable(k.status, self._on_status_query))
        self._entities.append(
            s.liveliness().declare_subscriber(k.alive_bridge, self._on_bridge_token, history=True)
        )
        self._token = s.liveliness().declare_token(k.alive_daemon)
        for name, target in (("tick", self._tick_loop), ("status", self._status_loop)):
            t = threading.Thread(target=target, name=f"wamqp-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        log.info(
            "daemon serving %s/{state,cmd,goal,cancel,status,events} (protocol version %d, "
            "%d joints, %d links, tick cap %.0f Hz, state timeout %.3f s)", k.prefix,
            self.version, self.n_joints,
            len(self.link_names), self.opts.max_rate_hz, self.opts.state_timeout_s,
        )
        self._event(Level.INFO, "daemon_started", "controller daemon started")
        self._warn_insecure()

    def _warn_insecure(self) -> None:
        """Loudly: a listener others can reach without TLS lets anyone drive the arms."""
        if self.opts.insecure_listen:
            self._event(
                Level.WARNING, "insecure_listen",
                f"listening on {', '.join(self.opts.insecure_listen)}: reachable from other "
                "machines WITHOUT TLS or access control: anyone who reaches the port can "
                "command the arms (see docs/security.md; use config/zenoh/secure-daemon.json5)")

    def stop(self) -> None:
        """Hold, end the running goal (``aborted``/``shutdown``), undeclare everything."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        self.latest.wake()
        for t in self._threads:
            t.join(timeout=2.0)
        # the tick lock too: a tick running in a Zenoh callback ends before the final
        # hold, and any later one sees _stop (checked under that lock) and does nothing
        with self._tick_lock, self._locked():
            self.goals.shutdown()
            with contextlib.suppress(Exception):
                self.controller.clear_goal()
            self._publish_hold("shutdown")
            with contextlib.suppress(Exception):
                self._pub_status.put(wire.encode(self._status_msg(None)))
        self._event(Level.INFO, "daemon_stopped", "controller daemon stopped")
        for ent in [self._token, *reversed(self._entities)]:
            try:
                ent.undeclare()
            except Exception as err:  # pragma: no cover - shutdown must go on
                log.debug("undeclare failed: %s", err)
        log.info("daemon stopped")

    @contextlib.contextmanager
    def _locked(self) -> Iterator[None]:
        """Both locks, in order (controller, then records)."""
        with self._ctrl_lock, self._lock:
            yield

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`stop` was called (or ``timeout`` [s]); True when stopped."""
        return self._stop.wait(timeout)

    # ------------------------------------------------------------------ callbacks

    def _on_state(self, sample: zenoh.Sample) -> None:
        """Tick now, in this thread, if nothing else ticks and the last tick was short
        and the rate cap allows; else keep the newest raw state for the tick thread."""
        raw = sample.payload.to_bytes()
        if (self._fast_streak >= INLINE_AFTER_TICKS and not self._stop.is_set()
                and self._tick_lock.acquire(blocking=False)):
            try:
                if time.monotonic() - self._last_tick_mono >= self._min_period_s:
                    # a state still waiting for the tick thread is older: superseded
                    pending = self.latest.take()
                    self._run_tick(raw, self.clock(), 0 if pending is None else pending[2] + 1)
                    self._inline_overran = self._fast_streak == 0
                    return
            finally:
                self._tick_lock.release()
        self.latest.put(raw)

    def _on_bridge_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            log.warning("bridge liveliness token %s went away", sample.key_expr)
            self.intake.token_gone()
            self.latest.wake()
        else:
            log.info("bridge liveliness token %s is present", sample.key_expr)
            self.intake.token_present()

    def _guard(self, query: zenoh.Query, handler: Callable[[zenoh.Query], bytes]) -> None:
        """Run a query handler: success → reply, expected error → error reply with its
        ``code``, bug → ``internal_error`` reply and logged."""
        try:
            try:
                payload = handler(query)
            except WamqpError as err:
                self._reply_err(query, err)
                return
            except Exception as err:
                log.exception("query handler failed")
                self._reply_err(query, WamqpError(repr(err), code=ErrorCode.INTERNAL_ERROR))
                return
            query.reply(query.key_expr, payload, encoding=wire.ENCODING)
        except Exception:  # replying itself failed (client gone): nothing to do
            log.exception("replying to %s failed", query.key_expr)
        finally:
            with contextlib.suppress(Exception):
                query.drop()

    def _reply_err(self, query: zenoh.Query, err: WamqpError) -> None:
        log.warning("reply error to %s: %s (%s) field=%s", query.key_expr, err.message,
                    err.code.value, err.field)
        query.reply_err(wire.error_reply_for(err, self.version), encoding=wire.ENCODING)

    def _on_goal(self, query: zenoh.Query) -> None:
        self._guard(query, self._handle_goal)

    def _on_cancel(self, query: zenoh.Query) -> None:
        self._guard(query, self._handle_cancel)

    def _on_status_query(self, query: zenoh.Query) -> None:
        self._guard(query, self._handle_status_query)

    def _on_plan(self, query: zenoh.Query) -> None:
        # Planning takes seconds: never in a Zenoh callback thread (state intake and
        # the other queryables share them). The query is answered from this thread.
        threading.Thread(target=self._guard, args=(query, self._handle_plan), daemon=True,
                         name="wamqp-plan-query").start()

    # ------------------------------------------------------------------ queries

    @staticmethod
    def _decode(model: type[wire.M], query: zenoh.Query) -> wire.M:
        return wire.decode(model, query.payload.to_bytes() if query.payload is not None
                           else None)

    def _goal_of(self, req: wire.GoalRequest | wire.GoalRequestV2,
                 ) -> tuple[Goal, list[dict[str, Any]]]:
        goal = goal_from_request(req, n_joints=self.n_joints, service=self.cfg.service)
        if self._clearance is not None and req.obstacles:
            start = self.intake.last_state
            self._clearance.check(req.obstacles, [  # type: ignore[arg-type]
                ("current", None if start is None else start.object_pose),
                ("goal", goal.object_pose)])
        return goal, [o.model_dump(mode="json") for o in (req.obstacles or [])]

    def _validate(self, goals: list[Goal]) -> None:
        """Let the controller judge ``goals``; must hold both locks (:meth:`_locked`)."""
        _validate_goals(self.controller, goals)

    def _handle_goal(self, query: zenoh.Query) -> bytes:
        req = self._decode(self.msgs.goal, query)
        goal, obstacles = self._goal_of(req)
        if obstacles and self._goal_planning is None:
            raise PlanningUnavailableError(
                "this daemon has no planner: send goals without obstacles", field="obstacles")
        if not self.intake.alive:
            raise BridgeLostError("no fresh state from the bridge")
        with self._locked():
            rec = self.goals.new_record(req.id or uuid.uuid4().hex[:12], goal,
                                        timeout_s=req.timeout_s or self.opts.goal_timeout_s,
                                        obstacles=obstacles)
            self._validate([goal])
            start = self.intake.last_state
            self.goals.accept(rec, planning_start_pose=None if start is None
                              else start.object_pose)
            if rec.state is GoalState.PLANNING:
                assert self._goal_planning is not None
                self._goal_planning.start(rec, rec.goal_id, self.intake.last_state, goal,
                                          obstacles)
            return wire.encode(wire.GoalReply(version=self.version, goal_id=rec.goal_id,
                                              state=rec.state))

    def _planned(self, rec: GoalRecord, waypoints: list[Goal] | None,
                 error: Exception | None) -> None:
        """A planning thread ended: track the route, or abort the goal."""
        with self._locked():
            if error is not None or waypoints is None:
                if rec.active:
                    self.goals.planning_failed(rec, str(error))
                return
            if rec is not self.goals.current or rec.state is not GoalState.PLANNING:
                return  # canceled or preempted meanwhile
            try:
                self._validate(waypoints)
            except WamqpError as err:
                self.goals.planning_failed(
                    rec, f"planner produced an invalid waypoint: {err.message}")
                return
            self.goals.planned(rec, waypoints)

    def _handle_plan(self, query: zenoh.Query) -> bytes:
        """``…/plan``: plan the requested goal from the current state, do not execute."""
        req = self._decode(self.msgs.goal, query)
        goal, obstacles = self._goal_of(req)
        if self.planner is None:
            raise PlanningUnavailableError("this daemon has no planner")
        start = self.intake.last_state
        if not self.intake.alive or start is None:
            raise BridgeLostError("no fresh state to plan from")
        with self._locked():
            self._validate([goal])
        t0 = self.clock()
        waypoints = plan_waypoints(self.planner, start, goal, obstacles)
        return wire.encode(plan_reply(waypoints, self.clock() - t0, self.msgs))

    def _handle_cancel(self, query: zenoh.Query) -> bytes:
        req = self._decode(wire.CancelRequest, query)
        with self._locked():
            goal_id, state = self.goals.cancel(req.id, bridge_alive=self.intake.alive)
            return wire.encode(wire.CancelReply(version=self.version, goal_id=goal_id,
                                                state=state))

    def _handle_status_query(self, query: zenoh.Query) -> bytes:
        req = self._decode(wire.StatusRequest, query)
        with self._lock:
            rec = self.goals.lookup(req.id) if req.id is not None else None
            return wire.encode(self._status_msg(rec))

    # ------------------------------------------------------------------ tick loop

    def _tick_loop(self) -> None:
        while not self._stop.is_set():
            fresh = self.latest.wait(0.005)
            if self._stop.is_set():
                break
            with self._tick_lock:
                try:
                    self._check_bridge()
                except Exception:
                    log.exception("bridge check failed; holding")
                    with self._lock:
                        self._publish_hold("tick_error")
                if not fresh:
                    continue
                wait = self._last_tick_mono + self._min_period_s - time.monotonic()
                if wait > 0:  # rate cap: newer states supersede this one meanwhile
                    self._stop.wait(wait)
                if self._inline_overran:  # let the burst queued behind it supersede
                    self._inline_overran = False
                    while True:
                        since = self.latest.pending_since()
                        self._stop.wait(BURST_QUIET_S)
                        if self.latest.pending_since() == since:
                            break
                taken = self.latest.take()
                if taken is not None:
                    self._run_tick(*taken)

    def _run_tick(self, raw: bytes, t_recv: float, superseded: int) -> None:
        """One tick of ``raw``; must hold ``_tick_lock``. Never raises."""
        if self._stop.is_set():  # stopping: the final hold is (being) published
            return
        self._last_tick_mono = time.monotonic()
        t0 = time.perf_counter()
        try:
            # e.g. the token went away just before this state: hold, never act on it
            self._check_bridge(pending_since=t_recv)
            self._process(raw, t_recv, superseded)
        except Exception:
            # A bug must not kill the loop (nor leave the arm moving): hold and go on.
            log.exception("tick failed; holding")
            with self._lock:
                self._publish_hold("tick_error")
        fast = time.perf_counter() - t0 <= self.opts.inline_tick_budget_s
        self._fast_streak = self._fast_streak + 1 if fast else 0

    def _check_bridge(self, pending_since: float | None = None) -> None:
        """Stale or token gone → hold, abort the goal ``bridge_lost``; ``pending_since``
        is when the state about to be ticked arrived (default: the one waiting)."""
        reason = self.intake.stale_reason(
            self.latest.pending_since() if pending_since is None else pending_since)
        if reason is None:
            return
        with self._locked():
            self.intake.mark_stale()
            self._publish_hold("bridge_lost")
            self._event(Level.WARNING, "bridge_lost", reason)
            self.goals.bridge_lost(reason)

    def _process(self, raw: bytes, t_recv: float, superseded: int) -> None:
        try:
            state = parse_state(raw, n_joints=self.n_joints, n_links=len(self.link_names),
                                model=self.msgs.state)
        except WamqpError as err:
            self._invalid_state(raw, err)
            return
        admission = self.intake.admit(state, t_recv, superseded)
        if admission.verdict is Verdict.SKIP:
            return
        if admission.verdict is Verdict.STALE_STAMP:
            assert admission.error is not None
            self._invalid_state(raw, admission.error)
            return
        new_stream = admission.new_stream
        with self._ctrl_lock:
            with self._lock:
                if self.intake.revive():
                    new_stream = True
                    self._event(Level.INFO, "bridge_alive",
                                f"fresh state from the bridge (seq {state.seq})")
                if not self.intake.alive:
                    self._publish_hold("bridge_stale", state_seq=state.seq)
                    return
            # the controller lock only: status and queries on records stay responsive
            if new_stream:
                self.controller.reset(state)
            t0 = time.perf_counter()
            cmd = self.controller.step(state)
            dt = time.perf_counter() - t0
            self._publish_cmd(cmd, state.seq)
            self.intake.answered()
            with self._lock:
                self._last_diag = cmd.diagnostics
                self.ticks.record(dt)
                self.goals.advance(state, cmd.diagnostics)

    def _invalid_state(self, raw: bytes, err: WamqpError) -> None:
        if self.intake.invalid():
            self._event(Level.WARNING, "invalid_state",
                        f"state rejected ({self.intake.invalid_states} so far): {err}")
        seq = None
        with contextlib.suppress(Exception):
            value = json.loads(raw).get("seq")
            seq = value if isinstance(value, int) and value >= 0 else None
        with self._lock:
            self._publish_hold("invalid_state", state_seq=seq)

    # ------------------------------------------------------------------ output

    def _publish_cmd(self, cmd: Command, state_seq: int) -> None:
        """Validate and publish a command; anything non-finite becomes a hold."""
        mode = Mode(cmd.mode)
        if mode is Mode.HOLD:
            dq = self._zeros
        else:
            raw = cmd.dq_rad_s
            # plain floats for the checks and the encoder (numpy's per-call cost is
            # larger than the arithmetic on 6 numbers)
            dq = (raw.tolist() if isinstance(raw, np.ndarray) and raw.dtype == np.float64
                  and raw.ndim == 1 else np.asarray(raw, dtype=float).reshape(-1).tolist())
            if len(dq) != self.n_joints or not all(map(math.isfinite, dq)):
                self._event(Level.ERROR, "invalid_command",
                            f"controller produced an invalid command {dq}; holding")
                dq, mode = self._zeros, Mode.HOLD
        self._pub_cmd.put(wire.encode_cmd(seq=next(self._cmd_seq), stamp_s=time.time(),
                                          state_seq=state_seq, dq=dq, mode=mode.value,
                                          version=self.version))

    def _publish_hold(self, why: str, state_seq: int | None = None) -> None:
        seq = state_seq if state_seq is not None else max(self.intake.last_seq or 0, 0)
        try:
            self._pub_cmd.put(wire.encode_cmd(seq=next(self._cmd_seq), stamp_s=time.time(),
                                              state_seq=seq, dq=self._zeros,
                                              mode="hold", version=self.version))
        except Exception as err:
            log.warning("could not publish hold (%s): %s", why, err)

    def _event(self, level: Level, code: str, message: str, goal_id: str | None = None) -> None:
        logfn = {Level.INFO: log.info, Level.WARNING: log.warning, Level.ERROR: log.error}[level]
        logfn("%s%s: %s", f"[{goal_id}] " if goal_id else "", code, message)
        try:
            self._pub_events.put(wire.encode(wire.EventMsg(
                version=self.version, stamp_s=time.time(), level=level, code=code,
                message=message, goal_id=goal_id,
            )))
        except Exception as err:
            log.debug("event not published: %s", err)

    # ------------------------------------------------------------------ status

    def _status_loop(self) -> None:
        period = 1.0 / self.opts.status_rate_hz
        next_t = time.monotonic()
        next_warning = next_t + self.opts.insecure_warning_period_s
        while not self._stop.is_set():
            next_t += period
            if self.opts.insecure_listen and next_t >= next_warning:
                next_warning = next_t + self.opts.insecure_warning_period_s
                self._warn_insecure()
            try:
                # the p99 (a percentile, once a second) is taken outside the lock the
                # tick needs; the message is encoded outside it too
                tick = self.ticks.snapshot()
                with self._lock:
                    msg = self._status_msg(None, tick)
                self._pub_status.put(wire.encode(msg))
            except Exception:
                log.exception("status publish failed")
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def _status_msg(self, rec: GoalRecord | EndedGoal | None,
                    tick: wire.TickStats | None = None) -> wire.StatusMsg:
        """Status of ``rec`` (default: the current goal) with the tick statistics
        ``tick`` (default: now); must hold ``self._lock``."""
        return status_msg(rec, current=self.goals.current, diag=self._last_diag,
                          intake=self.intake,
                          tick=self.ticks.snapshot() if tick is None else tick,
                          link_names=self.link_names, now_mono=self.clock(),
                          stamp_s=time.time(), seq=next(self._status_seq), msgs=self.msgs)
