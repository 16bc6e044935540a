"""The daemon's state intake: latest value wins, the seq window, bridge health.

No Zenoh here: the daemon's state callback hands raw payloads to :class:`LatestState`,
its tick thread takes the newest one, parses it (:func:`parse_state`) and asks
:class:`StateIntake` whether to act on it. Time comes from an injected ``clock``
(monotonic seconds), so tests feed states and time in and assert verdicts.

Seq window: a state whose ``seq`` is the last one used is a duplicate; one at most
:data:`REORDER_WINDOW` behind it is a late copy (reordered or delayed in transport);
neither is ever acted on. A larger backward jump while the bridge is alive, any lower
seq while it is stale, or any lower seq after a (new) bridge liveliness token appeared,
is a new bridge stream (a bridge restarts from 0): the controller re-initialises.
A newer seq carrying an older ``stamp_s`` than the last state used is a stale
timestamp: answered with a hold once, never acted on.

Freshness: while ``alive``, the bridge turns ``stale`` when its liveliness token goes
away or no fresh state came for ``state_timeout_s`` [s], counted from the later of the
last state used, the daemon's answer to it (a lockstep bridge waits for the answer, so
a slow tick is not the bridge's fault) and a state received but not yet processed.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from wamqp.control.types import RobotState
from wamqp.exceptions import InvalidMessageError
from wamqp.service import protocol as wire
from wamqp.service.protocol import BridgeHealth

#: A state whose ``seq`` is at most this many behind the last one used is a late copy
#: (reordered or delayed in transport): superseded, never acted on. A larger backward
#: jump while the bridge is alive is a new bridge stream (a bridge restarts from 0).
REORDER_WINDOW = 1000
#: At most one ``invalid_state`` event per this many seconds [s] (the count is exact).
INVALID_EVENT_PERIOD_S = 1.0

Clock = Callable[[], float]


class LatestState:
    """A one-slot mailbox between the state callback and the tick thread.

    :meth:`put` replaces any state not yet taken (counted as superseded: a slow tick
    never queues stale states) and wakes the taker; :meth:`take` empties the slot.
    """

    def __init__(self, clock: Clock = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: tuple[bytes, float] | None = None
        self._superseded = 0
        self._event = threading.Event()

    def put(self, raw: bytes) -> None:
        """Store ``raw`` as received now (callback thread)."""
        now = self._clock()
        with self._lock:
            if self._latest is not None:
                self._superseded += 1
            self._latest = (raw, now)
        self._event.set()

    def wait(self, timeout_s: float) -> bool:
        """Block until a state arrived or :meth:`wake` (or ``timeout_s`` [s]); True if so."""
        return self._event.wait(timeout=timeout_s)

    def wake(self) -> None:
        """Wake the taker without a state (bridge token gone, shutting down)."""
        self._event.set()

    def take(self) -> tuple[bytes, float, int] | None:
        """``(raw, received_at, superseded_since_last_take)`` of the newest state, or None."""
        self._event.clear()
        with self._lock:
            latest, self._latest = self._latest, None
            superseded, self._superseded = self._superseded, 0
        return None if latest is None else (latest[0], latest[1], superseded)

    def pending_since(self) -> float | None:
        """When the state waiting to be taken was received (None: nothing waits)."""
        latest = self._latest
        return None if latest is None else latest[1]


def parse_state(raw: bytes, *, n_joints: int, n_links: int,
                model: type[wire.StateMsg] | type[wire.StateMsgV2] = wire.StateMsg,
                ) -> RobotState:
    """Decode a ``…/state`` payload of ``model`` (the scene's version: a state of the
    other version is refused naming ``version``); sizes are checked against the robot,
    a version 2 pose comes out in wamqp's order (:meth:`wire.StateMsgV2.object_pose`)."""
    msg = wire.decode(model, raw)
    for name in ("q", "dq", "effort"):
        v = getattr(msg, name)
        if v is not None and len(v) != n_joints:
            raise InvalidMessageError(f"has {len(v)} entries, expected {n_joints}", field=name)
    if msg.forces is not None and len(msg.forces) != n_links:
        raise InvalidMessageError(
            f"has {len(msg.forces)} entries, expected {n_links} (one per contact link)",
            field="forces",
        )

    def arr(v: list[Any] | None) -> np.ndarray | None:
        return None if v is None else np.asarray(v, dtype=float)

    return RobotState(
        stamp_s=msg.stamp_s, q_rad=np.asarray(msg.q, dtype=float), dq_rad_s=arr(msg.dq),
        effort_nm=arr(msg.effort), object_pose=arr(msg.object_pose()),
        contact_forces_n=arr(msg.forces), seq=msg.seq,
    )


class Verdict(Enum):
    """What to do with a parsed state."""

    USE = "use"  # act on it (tick the controller, if the bridge is alive)
    SKIP = "skip"  # a duplicate or a late copy: superseded, no answer
    STALE_STAMP = "stale_stamp"  # newer seq, older measurement: hold once, do not act


@dataclass(frozen=True, slots=True)
class Admission:
    verdict: Verdict
    new_stream: bool = False  # re-initialise the controller from this state
    error: InvalidMessageError | None = None  # why a STALE_STAMP state is refused


# The hot path's verdicts, made once (no allocation per state).
_USE = Admission(Verdict.USE)
_USE_NEW_STREAM = Admission(Verdict.USE, new_stream=True)
_SKIP = Admission(Verdict.SKIP)


class StateIntake:
    """Seq window, counters and bridge health (see the module docstring).

    Not locked: the daemon's tick thread is the only writer; status reads the fields.
    """

    def __init__(self, *, state_timeout_s: float, clock: Clock = time.monotonic,
                 reorder_window: int = REORDER_WINDOW) -> None:
        self.state_timeout_s = state_timeout_s
        self.reorder_window = reorder_window
        self._clock = clock
        self.bridge = BridgeHealth.STALE
        self.token_lost = False
        self.token_seen = False
        self.token_renewed = False  # a (new) bridge token appeared since the last state
        self.last_seq: int | None = None
        self.last_state: RobotState | None = None
        self.last_state_mono: float | None = None
        self.last_answer_mono: float | None = None
        self.state_gaps = 0
        self.states_skipped = 0
        self.invalid_states = 0
        self._last_invalid_event = -float("inf")

    @property
    def alive(self) -> bool:
        return self.bridge is BridgeHealth.ALIVE

    # ---------------------------------------------------------------- liveliness token

    def token_gone(self) -> None:
        self.token_lost = True

    def token_present(self) -> None:
        self.token_seen = True
        self.token_lost = False
        self.token_renewed = True

    # ---------------------------------------------------------------- states

    def admit(self, state: RobotState, received_at: float, superseded: int) -> Admission:
        """Judge ``state`` (received at ``received_at``, after ``superseded`` newer-than-last
        states were dropped unseen) against the seq window; record it when used."""
        self.states_skipped += superseded
        new_stream = False
        last = self.last_seq
        # While the bridge is stale, or after a (new) bridge token appeared, a lower seq
        # is a new stream; otherwise a slightly lower one is a late copy.
        restart_ok = not self.alive or self.token_renewed
        if last is not None:
            if state.seq == last or (state.seq < last and last - state.seq <= self.reorder_window
                                     and not restart_ok):
                # a duplicate, or an older state arriving late: never act on it twice,
                # never act on a state older than one already used
                self.states_skipped += 1
                return _SKIP
            if state.seq < last:
                new_stream = True
            else:
                prev = self.last_state
                if prev is not None and state.stamp_s < prev.stamp_s and self.alive:
                    self.last_seq = state.seq  # answered (with a hold): once only
                    return Admission(Verdict.STALE_STAMP, error=InvalidMessageError(
                        f"{state.stamp_s:.6f} s is older than the last state's "
                        f"{prev.stamp_s:.6f} s (seq {last})", field="stamp_s"))
                gap = state.seq - last - 1 - superseded
                if gap > 0:
                    self.state_gaps += gap
        else:
            new_stream = True
        self.token_renewed = False
        self.last_seq = state.seq
        self.last_state_mono = received_at
        self.last_state = state
        return _USE_NEW_STREAM if new_stream else _USE

    def revive(self) -> bool:
        """A fresh state arrived: ``stale`` → ``alive`` unless the token is gone; True
        when it turned alive now (the controller must re-initialise)."""
        if self.alive or self.token_lost:
            return False
        self.bridge = BridgeHealth.ALIVE
        return True

    def answered(self) -> None:
        """The daemon published its command for the last state used."""
        self.last_answer_mono = self._clock()

    def invalid(self) -> bool:
        """Count a rejected state; True when it deserves an event (at most one per
        :data:`INVALID_EVENT_PERIOD_S`)."""
        self.invalid_states += 1
        now = self._clock()
        if now - self._last_invalid_event > INVALID_EVENT_PERIOD_S:
            self._last_invalid_event = now
            return True
        return False

    # ---------------------------------------------------------------- freshness

    def age_s(self) -> float | None:
        """Age of the last state used [s] (None: none yet)."""
        return None if self.last_state_mono is None else self._clock() - self.last_state_mono

    def stale_reason(self, pending_since: float | None = None) -> str | None:
        """Why an ``alive`` bridge must now be declared lost (None: it is fine, or
        already stale); ``pending_since`` is when a state not yet processed arrived."""
        if not self.alive:
            return None
        ref = self.last_state_mono
        if ref is not None and self.last_answer_mono is not None:
            ref = max(ref, self.last_answer_mono)
        if pending_since is not None:  # received but not processed yet: fresh too
            ref = pending_since if ref is None else max(ref, pending_since)
        age = None if ref is None else self._clock() - ref
        if self.token_lost:
            return "bridge liveliness token went away"
        if age is None or age > self.state_timeout_s:
            return f"no fresh state for {age or 0.0:.3f} s (timeout {self.state_timeout_s} s)"
        return None

    def mark_stale(self) -> None:
        self.bridge = BridgeHealth.STALE
