"""The controller daemon: wraps a controller and serves it over Zenoh.

This module moves messages and runs the goal life cycle; it does no math. Every
number a command carries comes from the controller's ``step``; the daemon only
validates messages on the way in and commands on the way out.

Threads:

* Zenoh callback threads: the state subscriber only stores the latest raw sample
  and sets an event (*latest value wins*: a slow tick never queues stale states);
  the goal/cancel/status queryables validate and reply; the liveliness subscriber
  notes the bridge's token.
* ``tick`` thread: waits for a fresh state (never busy-waits, so it does not starve
  the callback threads), applies the rate cap, decodes it, steps the controller,
  validates and publishes the command, advances the goal life cycle; when no fresh
  state arrives for ``state_timeout_s`` or the bridge's liveliness token goes away,
  it holds and aborts the goal with ``bridge_lost``; it recovers when states return.
* ``status`` thread: publishes ``…/status`` at ``status_rate_hz`` (≥ 10 Hz).
* ``planning`` threads (only for goals with obstacles, when a planner is plugged in).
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
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import zenoh

from wamqp.config import SceneConfig
from wamqp.control.types import Command, Diagnostics, Goal, Mode, RobotState, TickStatus
from wamqp.exceptions import InvalidMessageError, WamqpError
from wamqp.service import protocol as wire
from wamqp.service.protocol import BridgeHealth, ErrorCode, GoalState, Level

log = logging.getLogger(__name__)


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


#: The planner hook: ``planner(start_state, final_goal, obstacles) -> waypoints``.
#: ``obstacles`` are the wire dicts (``{"shape": "disc", "center_m": …, "radius_m": …}``);
#: the returned list of :class:`Goal` is tracked in turn, the last being the final goal.
#: Raise :class:`~wamqp.exceptions.PlanningError` when no route is found.
Planner = Callable[[RobotState | None, Goal, list[dict[str, Any]]], list[Goal]]

#: Controller-side goal field names → wire names, for error replies.
_GOAL_FIELDS = {"q_rad": "q", "object_pose": "object"}
_ACTIVE = (GoalState.ACCEPTED, GoalState.PLANNING, GoalState.EXECUTING, GoalState.CANCELING)
#: A state whose ``seq`` is at most this many behind the last one used is a late copy
#: (reordered or delayed in transport): superseded, never acted on. A larger backward
#: jump while the bridge is alive is a new bridge stream (a bridge restarts from 0).
REORDER_WINDOW = 1000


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


@dataclass
class GoalRecord:
    """One goal's life: what was asked, where it is, how it ended."""

    goal_id: str
    final: Goal
    timeout_s: float
    obstacles: list[dict[str, Any]] = field(default_factory=list)
    waypoints: list[Goal] = field(default_factory=list)
    index: int = 0
    state: GoalState = GoalState.ACCEPTED
    error_code: ErrorCode = ErrorCode.NONE
    message: str = ""
    accepted_mono: float = field(default_factory=time.monotonic)
    start_stamp_s: float | None = None
    end_mono: float | None = None
    solver_failures: int = 0
    bad_input_ticks: int = 0
    distance: float = 0.0
    max_force_n: float = 0.0

    @property
    def active(self) -> bool:
        return self.state in _ACTIVE

    @property
    def n_waypoints(self) -> int:
        return len(self.waypoints)

    def elapsed_s(self) -> float:
        end = self.end_mono if self.end_mono is not None else time.monotonic()
        return end - self.accepted_mono


@dataclass(frozen=True, slots=True)
class EndedGoal:
    """What status reports of an ended goal once its full record is dropped (≈ 300 B)."""

    goal_id: str
    state: GoalState
    error_code: ErrorCode
    message: str
    elapsed: float
    index: int
    n_waypoints: int
    distance: float
    max_force_n: float

    active = False

    @classmethod
    def of(cls, rec: GoalRecord) -> EndedGoal:
        return cls(rec.goal_id, rec.state, rec.error_code, rec.message, rec.elapsed_s(),
                   rec.index, rec.n_waypoints, rec.distance, rec.max_force_n)

    def elapsed_s(self) -> float:
        return self.elapsed


class _QueryError(Exception):
    """Internal: becomes an error reply."""

    def __init__(self, code: ErrorCode, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.code, self.message, self.field = code, message, field


class Daemon:
    """Serve ``controller`` on ``session`` under ``wamqp/<cfg.robot.name>``.

    Call :meth:`start` once, :meth:`stop` once (idempotent); the caller owns and
    closes the session afterwards.
    """

    def __init__(
        self,
        cfg: SceneConfig,
        controller: ControllerLike,
        session: zenoh.Session,
        options: DaemonOptions | None = None,
        planner: Planner | None = None,
    ) -> None:
        self.cfg = cfg
        self.controller = controller
        self.session = session
        self.opts = options or DaemonOptions.from_config(cfg)
        self.planner = planner
        self.keys = wire.Keys(cfg.robot.name)
        self.n_joints = int(controller.n_joints)
        self.link_names = list(controller.link_names)
        self.period_s = 1.0 / cfg.controller.rate_hz

        # Two locks, always taken in this order: ``_ctrl_lock`` guards the controller
        # (held through a tick), ``_lock`` the goal records and status fields (held
        # briefly, so status and queries never wait for a slow tick). RLocks: helpers nest.
        self._ctrl_lock = threading.RLock()
        self._lock = threading.RLock()
        self._records: OrderedDict[str, GoalRecord] = OrderedDict()
        self._ended: OrderedDict[str, EndedGoal] = OrderedDict()
        self._current: GoalRecord | None = None

        # latest-value-wins state intake (written by the Zenoh callback)
        self._intake_lock = threading.Lock()
        self._latest: tuple[bytes, float] | None = None
        self._superseded_pending = 0
        self._state_event = threading.Event()

        # bridge health
        self._token_lost = False
        self._token_seen = False
        self._last_state_mono: float | None = None
        self._last_answer_mono: float | None = None
        self._bridge = BridgeHealth.STALE
        self._last_seq: int | None = None
        self._last_state: RobotState | None = None
        self._token_renewed = False  # a (new) bridge token appeared since the last state
        self._state_gaps = 0
        self._states_skipped = 0
        self._invalid_states = 0
        self._last_invalid_event = 0.0

        # last tick
        self._last_diag: Diagnostics | None = None
        self._cmd_seq = itertools.count()
        self._tick_times = np.zeros(10000)  # ring buffer of recent tick times [s]
        self._p99_cache: tuple[float, float] = (0.0, 0.0)  # (computed at, value)
        self._tick_count = 0
        self._tick_sum = 0.0
        self._tick_max = 0.0
        self._overruns = 0
        self._status_seq = itertools.count()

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
            "daemon serving %s/{state,cmd,goal,cancel,status,events} (%d joints, %d links, "
            "tick cap %.0f Hz, state timeout %.3f s)", k.prefix, self.n_joints,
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
        self._state_event.set()
        for t in self._threads:
            t.join(timeout=2.0)
        with self._locked():
            cur = self._current
            if cur is not None and cur.active:
                self._finish(cur, GoalState.ABORTED, ErrorCode.SHUTDOWN, "daemon shutting down")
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
        """Latest value wins: keep only the newest raw state, wake the tick thread."""
        raw = sample.payload.to_bytes()
        now = time.monotonic()
        with self._intake_lock:
            if self._latest is not None:
                self._superseded_pending += 1
            self._latest = (raw, now)
        self._state_event.set()

    def _on_bridge_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            log.warning("bridge liveliness token %s went away", sample.key_expr)
            self._token_lost = True
            self._state_event.set()
        else:
            log.info("bridge liveliness token %s is present", sample.key_expr)
            self._token_seen = True
            self._token_lost = False
            self._token_renewed = True

    def _reply_err(self, query: zenoh.Query, err: _QueryError) -> None:
        log.warning("reply error to %s: %s (%s) field=%s", query.key_expr, err.message,
                    err.code.value, err.field)
        query.reply_err(wire.error_reply(err.code, err.message, err.field), encoding=wire.ENCODING)

    def _guard(self, query: zenoh.Query, handler: Callable[[zenoh.Query], bytes]) -> None:
        """Run a query handler: success → reply, expected error → error reply, bug → logged."""
        try:
            try:
                payload = handler(query)
            except _QueryError as err:
                self._reply_err(query, err)
                return
            except Exception as err:
                log.exception("query handler failed")
                self._reply_err(query, _QueryError(ErrorCode.INTERNAL_ERROR, repr(err)))
                return
            query.reply(query.key_expr, payload, encoding=wire.ENCODING)
        except Exception:  # replying itself failed (client gone): nothing to do
            log.exception("replying to %s failed", query.key_expr)
        finally:
            with contextlib.suppress(Exception):
                query.drop()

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

    # ------------------------------------------------------------------ goals

    @staticmethod
    def _payload(query: zenoh.Query) -> bytes | None:
        return query.payload.to_bytes() if query.payload is not None else None

    def _decode_request(self, model: type[wire.M], query: zenoh.Query, code: ErrorCode) -> wire.M:
        try:
            return wire.decode(model, self._payload(query))
        except InvalidMessageError as err:
            if err.field == "version":
                code = ErrorCode.UNSUPPORTED_VERSION
            elif err.field == "<payload>":
                code = ErrorCode.INVALID_MESSAGE
            elif code is ErrorCode.INVALID_GOAL and (err.field or "").split(".")[0] == "q":
                code = ErrorCode.INVALID_JOINTS
            raise _QueryError(code, str(err), err.field) from None

    def _to_goal(self, req: wire.GoalRequest) -> Goal:
        sc = self.cfg.service
        if req.q is not None and len(req.q) != self.n_joints:
            raise _QueryError(
                ErrorCode.INVALID_JOINTS,
                f"has {len(req.q)} entries, the robot has {self.n_joints} joints", "q",
            )
        return Goal(
            q_rad=None if req.q is None else np.asarray(req.q, dtype=float),
            object_pose=None if req.object is None else np.asarray(req.object, dtype=float),
            tolerance_q_rad=req.tolerance_q_rad or sc.goal_tolerance_q_rad,
            tolerance_pos_m=req.tolerance_pos_m or sc.goal_tolerance_pos_m,
            tolerance_theta_rad=req.tolerance_theta_rad or sc.goal_tolerance_theta_rad,
        )

    def _validate_with_controller(self, goals: list[Goal]) -> None:
        """Let the controller judge each goal (sizes, limits, workspace); restore after.

        Must hold both locks (:meth:`_locked`).
        """
        validate = getattr(self.controller, "validate_goal", None)
        previous = self.controller.goal
        try:
            for g in goals:
                if validate is not None:
                    validate(g)  # side-effect free, when the controller offers it
                else:
                    self.controller.set_goal(g)
        except WamqpError as err:
            wname = None
            if err.field:
                head, _, rest = err.field.partition(".")
                wname = _GOAL_FIELDS.get(head, head) + (f".{rest}" if rest else "")
            code = ErrorCode.INVALID_JOINTS if (wname or "").startswith("q") else (
                ErrorCode.INVALID_GOAL)
            msg = str(err).removeprefix(f"{err.field}: ") if err.field else str(err)
            raise _QueryError(code, msg, wname or "<goal>") from None
        finally:
            if validate is None:
                if previous is not None:
                    self.controller.set_goal(previous)
                else:
                    self.controller.clear_goal()

    def _handle_goal(self, query: zenoh.Query) -> bytes:
        req = self._decode_request(wire.GoalRequest, query, ErrorCode.INVALID_GOAL)
        goal = self._to_goal(req)
        obstacles = [o.model_dump(mode="json") for o in (req.obstacles or [])]
        if obstacles and self.planner is None:
            raise _QueryError(
                ErrorCode.PLANNING_UNAVAILABLE,
                "this daemon has no planner: send goals without obstacles", "obstacles",
            )
        if self._bridge is not BridgeHealth.ALIVE:
            raise _QueryError(ErrorCode.BRIDGE_LOST, "no fresh state from the bridge", None)
        with self._locked():
            goal_id = req.id or uuid.uuid4().hex[:12]
            if goal_id in self._records or goal_id in self._ended:
                raise _QueryError(ErrorCode.INVALID_GOAL, "goal id already used", "id")
            self._validate_with_controller([goal])
            rec = GoalRecord(
                goal_id=goal_id, final=goal, obstacles=obstacles,
                timeout_s=req.timeout_s or self.opts.goal_timeout_s,
            )
            prev = self._current
            if prev is not None and prev.active:
                self._finish(prev, GoalState.ABORTED, ErrorCode.PREEMPTED,
                             f"preempted by goal {goal_id}")
            self._remember(rec)
            if obstacles:
                self.controller.clear_goal()
                rec.state = GoalState.PLANNING
                threading.Thread(
                    target=self._plan, args=(rec, self._last_state), daemon=True,
                    name=f"wamqp-plan-{goal_id}",
                ).start()
            else:
                rec.waypoints = [goal]
                self.controller.set_goal(goal)
            self._event(Level.INFO, "goal_accepted", self._describe(rec), goal_id)
            return wire.encode(wire.GoalReply(goal_id=goal_id, state=rec.state))

    def _handle_plan(self, query: zenoh.Query) -> bytes:
        """``…/plan``: plan the requested goal from the current state, do not execute."""
        req = self._decode_request(wire.GoalRequest, query, ErrorCode.INVALID_GOAL)
        goal = self._to_goal(req)
        obstacles = [o.model_dump(mode="json") for o in (req.obstacles or [])]
        if self.planner is None:
            raise _QueryError(ErrorCode.PLANNING_UNAVAILABLE, "this daemon has no planner",
                              None)
        start = self._last_state
        if self._bridge is not BridgeHealth.ALIVE or start is None:
            raise _QueryError(ErrorCode.BRIDGE_LOST, "no fresh state to plan from", None)
        with self._locked():
            self._validate_with_controller([goal])
        t0 = time.monotonic()
        try:
            waypoints = list(self.planner(start, goal, obstacles))
        except WamqpError as err:
            raise _QueryError(ErrorCode.PLANNING_FAILED, err.args[0] if err.args else str(err),
                              err.field) from None
        if not waypoints:
            raise _QueryError(ErrorCode.PLANNING_FAILED, "the planner returned no waypoints",
                              None)
        return wire.encode(wire.PlanReply(
            waypoints=[wire.PlanWaypoint(
                q=None if w.q_rad is None else [float(v) for v in w.q_rad],
                object=None if w.object_pose is None else [float(v) for v in w.object_pose],
                tolerance_q_rad=w.tolerance_q_rad, tolerance_pos_m=w.tolerance_pos_m,
                tolerance_theta_rad=w.tolerance_theta_rad) for w in waypoints],
            planning_time_s=time.monotonic() - t0))

    def _plan(self, rec: GoalRecord, start: RobotState | None) -> None:
        """Planning thread: fill ``rec.waypoints`` and start tracking, or abort."""
        assert self.planner is not None
        t0 = time.monotonic()
        try:
            waypoints = list(self.planner(start, rec.final, rec.obstacles))
            if not waypoints:
                raise WamqpError("the planner returned no waypoints")
        except Exception as err:
            code = ErrorCode.PLANNING_FAILED
            with self._locked():
                if rec.active:
                    self._finish(rec, GoalState.ABORTED, code, str(err))
            return
        log.info("goal %s: planned %d waypoints in %.2f s", rec.goal_id, len(waypoints),
                 time.monotonic() - t0)
        with self._locked():
            if rec is not self._current or rec.state is not GoalState.PLANNING:
                return  # canceled or preempted meanwhile
            try:
                self._validate_with_controller(waypoints)
            except _QueryError as err:
                self._finish(rec, GoalState.ABORTED, ErrorCode.PLANNING_FAILED,
                             f"planner produced an invalid waypoint: {err.message}")
                return
            rec.waypoints = waypoints
            self.controller.set_goal(waypoints[0])

    def _handle_cancel(self, query: zenoh.Query) -> bytes:
        req = self._decode_request(wire.CancelRequest, query, ErrorCode.INVALID_MESSAGE)
        with self._locked():
            if req.id is None:
                rec = self._current
                if rec is None or not rec.active:
                    raise _QueryError(ErrorCode.UNKNOWN_GOAL, "no active goal to cancel", "id")
            else:
                found = self._records.get(req.id) or self._ended.get(req.id)
                if found is None:
                    raise _QueryError(ErrorCode.UNKNOWN_GOAL, f"no goal {req.id!r}", "id")
                if isinstance(found, EndedGoal):
                    return wire.encode(wire.CancelReply(goal_id=found.goal_id,
                                                        state=found.state))
                rec = found
            if rec.active and rec.state is not GoalState.CANCELING:
                self.controller.clear_goal()
                rec.state = GoalState.CANCELING
                self._event(Level.INFO, "goal_canceling", "cancel requested", rec.goal_id)
                if self._bridge is not BridgeHealth.ALIVE:
                    self._finish(rec, GoalState.CANCELED, ErrorCode.NONE, "canceled")
            return wire.encode(wire.CancelReply(goal_id=rec.goal_id, state=rec.state))

    def _handle_status_query(self, query: zenoh.Query) -> bytes:
        req = self._decode_request(wire.StatusRequest, query, ErrorCode.INVALID_MESSAGE)
        with self._lock:
            rec: GoalRecord | EndedGoal | None = None
            if req.id is not None:
                rec = self._records.get(req.id) or self._ended.get(req.id)
                if rec is None:
                    raise _QueryError(ErrorCode.UNKNOWN_GOAL, f"no goal {req.id!r}", "id")
            return wire.encode(self._status_msg(rec))

    def _remember(self, rec: GoalRecord) -> None:
        self._records[rec.goal_id] = rec
        self._current = rec
        while len(self._records) > self.opts.history:
            old_id, old = next(iter(self._records.items()))
            if old.active:
                break
            del self._records[old_id]
            self._ended[old_id] = EndedGoal.of(old)  # still answered by id, in summary
        while len(self._ended) > self.opts.ended_history:
            old_id, _ = self._ended.popitem(last=False)
            log.info("goal %s forgotten (more than %d ended goals)", old_id,
                     self.opts.ended_history)

    @staticmethod
    def _describe(rec: GoalRecord) -> str:
        parts = []
        if rec.final.q_rad is not None:
            parts.append(f"q={np.round(rec.final.q_rad, 4).tolist()}")
        if rec.final.object_pose is not None:
            parts.append(f"object={np.round(rec.final.object_pose, 4).tolist()}")
        if rec.obstacles:
            parts.append(f"{len(rec.obstacles)} obstacles")
        return f"goal {rec.goal_id}: " + ", ".join(parts) + f", timeout {rec.timeout_s:g} s"

    def _finish(self, rec: GoalRecord, state: GoalState, code: ErrorCode, message: str) -> None:
        """Move ``rec`` to a terminal state; must hold both locks (:meth:`_locked`)."""
        if not rec.active:
            return
        rec.state, rec.error_code, rec.message = state, code, message
        rec.end_mono = time.monotonic()
        if rec is self._current:
            self.controller.clear_goal()
        level = Level.INFO if state is not GoalState.ABORTED else Level.WARNING
        self._event(level, f"goal_{state.value}",
                    f"{state.value}" + (f" ({code.value}): {message}" if code.value else
                                        f": {message}" if message else "")
                    + f" after {rec.elapsed_s():.2f} s", rec.goal_id)

    # ------------------------------------------------------------------ tick loop

    def _tick_loop(self) -> None:
        min_period = 1.0 / self.opts.max_rate_hz if self.opts.max_rate_hz > 0 else 0.0
        last_tick = 0.0
        while not self._stop.is_set():
            fresh = self._state_event.wait(timeout=0.005)
            if self._stop.is_set():
                break
            try:
                self._check_bridge()
                if not fresh:
                    continue
                wait = last_tick + min_period - time.monotonic()
                if wait > 0:  # rate cap: newer states supersede this one meanwhile
                    self._stop.wait(wait)
                self._state_event.clear()
                with self._intake_lock:
                    latest, self._latest = self._latest, None
                    superseded, self._superseded_pending = self._superseded_pending, 0
                if latest is None:
                    continue
                last_tick = time.monotonic()
                self._process(latest[0], latest[1], superseded)
            except Exception:
                # A bug must not kill the loop (nor leave the arm moving): hold and go on.
                log.exception("tick failed; holding")
                with self._lock:
                    self._publish_hold("tick_error")

    def _check_bridge(self) -> None:
        """Stale or token gone → hold, abort the goal ``bridge_lost``."""
        if self._bridge is not BridgeHealth.ALIVE:
            return
        now = time.monotonic()
        # Freshness counts from the later of the last state and our answer to it: a
        # lockstep bridge waits for the answer, so our own slow tick is not its fault.
        ref = self._last_state_mono
        if ref is not None and self._last_answer_mono is not None:
            ref = max(ref, self._last_answer_mono)
        pending = self._latest  # a state received but not processed yet is fresh too
        if pending is not None:
            ref = pending[1] if ref is None else max(ref, pending[1])
        age = None if ref is None else now - ref
        if self._token_lost:
            reason = "bridge liveliness token went away"
        elif age is None or age > self.opts.state_timeout_s:
            reason = (f"no fresh state for {age or 0.0:.3f} s "
                      f"(timeout {self.opts.state_timeout_s} s)")
        else:
            return
        with self._locked():
            self._bridge = BridgeHealth.STALE
            self._publish_hold("bridge_lost")
            self._event(Level.WARNING, "bridge_lost", reason)
            rec = self._current
            if rec is not None and rec.active:
                if rec.state is GoalState.CANCELING:
                    self._finish(rec, GoalState.CANCELED, ErrorCode.NONE, "canceled")
                else:
                    self._finish(rec, GoalState.ABORTED, ErrorCode.BRIDGE_LOST, reason)

    def _invalid_state(self, raw: bytes, err: WamqpError) -> None:
        self._invalid_states += 1
        now = time.monotonic()
        if now - self._last_invalid_event > 1.0:
            self._last_invalid_event = now
            self._event(Level.WARNING, "invalid_state",
                        f"state rejected ({self._invalid_states} so far): {err}")
        seq = None
        with contextlib.suppress(Exception):
            value = json.loads(raw).get("seq")
            seq = value if isinstance(value, int) and value >= 0 else None
        with self._lock:
            self._publish_hold("invalid_state", state_seq=seq)

    def _parse_state(self, raw: bytes) -> RobotState:
        msg = wire.decode(wire.StateMsg, raw)
        n, k = self.n_joints, len(self.link_names)
        for name in ("q", "dq", "effort"):
            v = getattr(msg, name)
            if v is not None and len(v) != n:
                raise InvalidMessageError(f"has {len(v)} entries, expected {n}", field=name)
        if msg.forces is not None and len(msg.forces) != k:
            raise InvalidMessageError(
                f"has {len(msg.forces)} entries, expected {k} (one per contact link)",
                field="forces",
            )

        def arr(v: list[Any] | None) -> np.ndarray | None:
            return None if v is None else np.asarray(v, dtype=float)

        return RobotState(
            stamp_s=msg.stamp_s, q_rad=np.asarray(msg.q, dtype=float), dq_rad_s=arr(msg.dq),
            effort_nm=arr(msg.effort), object_pose=arr(msg.object),
            contact_forces_n=arr(msg.forces), seq=msg.seq,
        )

    def _process(self, raw: bytes, t_recv: float, superseded: int) -> None:
        try:
            state = self._parse_state(raw)
        except WamqpError as err:
            self._invalid_state(raw, err)
            return
        self._states_skipped += superseded
        new_stream = False
        last = self._last_seq
        # While the bridge is stale, or after a (new) bridge token appeared, a lower seq
        # is a new stream; otherwise a slightly lower one is a late copy.
        restart_ok = self._bridge is not BridgeHealth.ALIVE or self._token_renewed
        if last is not None:
            if state.seq == last or (state.seq < last and last - state.seq <= REORDER_WINDOW
                                     and not restart_ok):
                # a duplicate, or an older state arriving late: never act on it twice,
                # never act on a state older than one already used
                self._states_skipped += 1
                log.debug("state seq %d ignored: %s (last used %d)", state.seq,
                          "duplicate" if state.seq == last else "older than", last)
                return
            if state.seq < last:
                log.info("state seq restarted (%d after %d): a new bridge stream", state.seq,
                         last)
                new_stream = True
            else:
                prev = self._last_state
                if (prev is not None and state.stamp_s < prev.stamp_s
                        and self._bridge is BridgeHealth.ALIVE):
                    # newer seq, older measurement: a stale timestamp; hold, do not act
                    self._last_seq = state.seq  # answered (with a hold): once only
                    self._invalid_state(raw, InvalidMessageError(
                        f"{state.stamp_s:.6f} s is older than the last state's "
                        f"{prev.stamp_s:.6f} s (seq {last})", field="stamp_s"))
                    return
                gap = state.seq - last - 1 - superseded
                if gap > 0:
                    self._state_gaps += gap
                    log.debug("state gap: %d states lost before seq %d", gap, state.seq)
        else:
            new_stream = True
        self._token_renewed = False
        self._last_seq = state.seq
        self._last_state_mono = t_recv
        self._last_state = state

        with self._ctrl_lock:
            with self._lock:
                if self._bridge is not BridgeHealth.ALIVE and not self._token_lost:
                    self._bridge = BridgeHealth.ALIVE
                    new_stream = True
                    self._event(Level.INFO, "bridge_alive",
                                f"fresh state from the bridge (seq {state.seq})")
                if self._bridge is not BridgeHealth.ALIVE:
                    self._publish_hold("bridge_stale", state_seq=state.seq)
                    return
            # the controller lock only: status and queries on records stay responsive
            if new_stream:
                self.controller.reset(state)
            t0 = time.perf_counter()
            cmd = self.controller.step(state)
            dt = time.perf_counter() - t0
            self._publish_cmd(cmd, state.seq)
            self._last_answer_mono = time.monotonic()
            with self._lock:
                self._record_tick(dt, cmd.diagnostics)
                self._advance_goal(state, cmd.diagnostics)

    def _record_tick(self, dt: float, diag: Diagnostics) -> None:
        self._last_diag = diag
        self._tick_times[self._tick_count % self._tick_times.size] = dt
        self._tick_count += 1
        self._tick_sum += dt
        self._tick_max = max(self._tick_max, dt)
        if dt > self.period_s:
            self._overruns += 1

    def _advance_goal(self, state: RobotState, diag: Diagnostics) -> None:
        """Goal life cycle after one tick; must hold both locks (:meth:`_locked`)."""
        rec = self._current
        if rec is None or not rec.active:
            return
        if rec.state is GoalState.CANCELING:
            self._finish(rec, GoalState.CANCELED, ErrorCode.NONE, "canceled")
            return
        if not rec.waypoints:
            return  # still planning
        if rec.state in (GoalState.ACCEPTED, GoalState.PLANNING):
            rec.state = GoalState.EXECUTING
            rec.start_stamp_s = state.stamp_s
            self._event(Level.INFO, "goal_executing",
                        f"executing ({len(rec.waypoints)} waypoint(s))", rec.goal_id)
        st = diag.status
        if (st is not TickStatus.AT_GOAL and rec.start_stamp_s is not None
                and state.stamp_s - rec.start_stamp_s > rec.timeout_s):
            self._finish(rec, GoalState.ABORTED, ErrorCode.GOAL_TOLERANCE_VIOLATED,
                         f"not within tolerance after {rec.timeout_s:g} s "
                         f"(distance {rec.distance:.4g})")
            return
        if st is TickStatus.SOLVER_FAILURE:
            rec.solver_failures += 1
            if rec.solver_failures == 1:
                self._event(Level.WARNING, "solver_failure", diag.reason or "QP failed; holding",
                            rec.goal_id)
            if rec.solver_failures >= self.opts.solver_failure_ticks:
                self._finish(rec, GoalState.ABORTED, ErrorCode.SOLVER_FAILURE,
                             f"{rec.solver_failures} consecutive failed solves: {diag.reason}")
            return
        rec.solver_failures = 0
        if st is not TickStatus.BAD_INPUT:
            rec.bad_input_ticks = 0
        if math.isfinite(diag.distance_to_goal):
            rec.distance = float(diag.distance_to_goal)
        fmax = self.cfg.grasp.force_max_n * self.opts.force_abort_factor
        measured = state.contact_forces_n if state.contact_forces_n is not None else diag.forces_n
        if measured is not None and np.size(measured):
            f_now = float(np.max(np.asarray(measured)[:, 0]))
            if math.isfinite(f_now):
                rec.max_force_n = max(rec.max_force_n, f_now)
            if f_now > fmax:
                self._finish(rec, GoalState.ABORTED, ErrorCode.PATH_TOLERANCE_VIOLATED,
                             f"normal force {f_now:.1f} N above {fmax:.1f} N")
                return
        if st is TickStatus.AT_GOAL:
            if rec.index + 1 < len(rec.waypoints):
                rec.index += 1
                self.controller.set_goal(rec.waypoints[rec.index])
                self._event(Level.INFO, "waypoint_reached",
                            f"waypoint {rec.index}/{len(rec.waypoints)} reached", rec.goal_id)
            else:
                self._finish(rec, GoalState.SUCCEEDED, ErrorCode.NONE,
                             f"within tolerance (distance {diag.distance_to_goal:.4g})")
            return
        if st is TickStatus.STALLED:
            self._finish(rec, GoalState.ABORTED, ErrorCode.JAM_AVOIDED_NO_PROGRESS,
                         diag.reason or "no jamming-free progress; holding")
        elif st is TickStatus.GRASP_RANK:
            self._finish(rec, GoalState.ABORTED, ErrorCode.GRASP_LOST,
                         diag.reason or "grasp rank deficient; holding")
        elif st is TickStatus.NO_GOAL:
            self._finish(rec, GoalState.ABORTED, ErrorCode.INTERNAL_ERROR,
                         "controller has no goal")
        elif st is TickStatus.BAD_INPUT:
            rec.bad_input_ticks += 1
            if rec.bad_input_ticks == 1:  # once per episode, not once per tick
                self._event(Level.WARNING, "bad_input",
                            diag.reason or "controller rejected the state; holding", rec.goal_id)
            return

    # ------------------------------------------------------------------ output

    def _publish_cmd(self, cmd: Command, state_seq: int) -> None:
        """Validate and publish a command; anything non-finite becomes a hold."""
        dq = np.asarray(cmd.dq_rad_s, dtype=float).reshape(-1)
        mode = Mode(cmd.mode)
        if dq.shape != (self.n_joints,) or not np.all(np.isfinite(dq)):
            self._event(Level.ERROR, "invalid_command",
                        f"controller produced an invalid command {dq.tolist()}; holding")
            dq, mode = np.zeros(self.n_joints), Mode.HOLD
        if mode is Mode.HOLD:
            dq = np.zeros(self.n_joints)
        msg = wire.CmdMsg(seq=next(self._cmd_seq), stamp_s=time.time(), state_seq=state_seq,
                       dq=dq.tolist(), mode=mode.value)
        self._pub_cmd.put(wire.encode(msg))

    def _publish_hold(self, why: str, state_seq: int | None = None) -> None:
        seq = state_seq if state_seq is not None else max(self._last_seq or 0, 0)
        msg = wire.CmdMsg(seq=next(self._cmd_seq), stamp_s=time.time(), state_seq=seq,
                       dq=[0.0] * self.n_joints, mode="hold")
        try:
            self._pub_cmd.put(wire.encode(msg))
        except Exception as err:
            log.warning("could not publish hold (%s): %s", why, err)

    def _event(self, level: Level, code: str, message: str, goal_id: str | None = None) -> None:
        logfn = {Level.INFO: log.info, Level.WARNING: log.warning, Level.ERROR: log.error}[level]
        logfn("%s%s: %s", f"[{goal_id}] " if goal_id else "", code, message)
        try:
            self._pub_events.put(wire.encode(wire.EventMsg(
                stamp_s=time.time(), level=level, code=code, message=message, goal_id=goal_id,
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
                with self._lock:
                    payload = wire.encode(self._status_msg(None))
                self._pub_status.put(payload)
            except Exception:
                log.exception("status publish failed")
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(delay)

    def _tick_stats(self) -> wire.TickStats:
        """Tick statistics; the p99 (≈ 0.3 ms to compute) is refreshed at most once a
        second so that status messages do not hold the controller lock for long."""
        now = time.monotonic()
        if now - self._p99_cache[0] > 1.0 or self._tick_count < 100:
            n = min(self._tick_count, self._tick_times.size)
            p99 = float(np.percentile(self._tick_times[:n], 99)) if n else 0.0
            self._p99_cache = (now, p99)
        return wire.TickStats(
            count=self._tick_count,
            mean_s=self._tick_sum / self._tick_count if self._tick_count else 0.0,
            p99_s=self._p99_cache[1], max_s=self._tick_max, overruns=self._overruns,
        )

    def _status_msg(self, rec: GoalRecord | EndedGoal | None) -> wire.StatusMsg:
        """Status of ``rec`` (default: the current goal); must hold ``self._lock``."""
        explicit = rec is not None
        rec = rec if rec is not None else self._current
        diag = self._last_diag
        st = self._last_state
        age = None if self._last_state_mono is None else time.monotonic() - self._last_state_mono

        def fin(x: float) -> float:
            return float(x) if math.isfinite(x) else 0.0

        forces: list[list[float]] = []
        if diag is not None and np.size(diag.forces_n):
            forces = [[fin(a), fin(b)] for a, b in np.asarray(diag.forces_n).reshape(-1, 2)]
        elif st is not None and st.contact_forces_n is not None:
            forces = [[fin(a), fin(b)] for a, b in st.contact_forces_n]
        live = (not explicit) or rec is self._current
        obj = None
        if st is not None and st.object_pose is not None:
            obj = [fin(v) for v in st.object_pose]
        elif diag is not None and np.size(diag.object_pose) == 3:
            obj = [fin(v) for v in diag.object_pose]
        return wire.StatusMsg(
            stamp_s=time.time(), seq=next(self._status_seq),
            state=rec.state if rec else GoalState.IDLE,
            goal_id=rec.goal_id if rec else "",
            error_code=rec.error_code if rec else ErrorCode.NONE,
            error_message=rec.message if rec else "",
            elapsed_s=rec.elapsed_s() if rec else 0.0,
            waypoint=rec.index if rec else 0,
            waypoints=rec.n_waypoints if rec else 0,
            distance_to_goal=(fin(diag.distance_to_goal) if (diag and rec.active) else rec.distance)
            if (rec is not None and live) else (rec.distance if rec else 0.0),
            links=self.link_names,
            forces=forces,
            max_normal_force_n=max((f[0] for f in forces), default=0.0),
            goal_max_normal_force_n=rec.max_force_n if rec else 0.0,
            rho=fin(diag.rho) if diag else 0.0,
            chi=fin(diag.chi) if diag else 0.0,
            tick_status=str(diag.status) if diag else "",
            tick=self._tick_stats(),
            bridge=self._bridge,
            state_seq=self._last_seq if self._last_seq is not None else -1,
            state_age_s=age,
            state_gaps=self._state_gaps,
            states_skipped=self._states_skipped,
            invalid_states=self._invalid_states,
            q=[fin(v) for v in st.q_rad] if st is not None else None,
            object=obj,
        )
