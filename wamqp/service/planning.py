"""Planning for the daemon: the planner hook, goal planning threads, ``…/plan`` replies.

No Zenoh here. Planning takes seconds, so it never runs in a Zenoh callback thread
(the state intake and the other queryables share them): a goal with obstacles is
planned in a thread of its own (:class:`GoalPlanning`), a ``…/plan`` query is answered
from one (the daemon's). The hot path (state in → command out) never waits for it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from wamqp.control.types import Goal, RobotState
from wamqp.exceptions import PlanningError, WamqpError
from wamqp.service import protocol as wire

log = logging.getLogger(__name__)

#: The planner hook: ``planner(start_state, final_goal, obstacles) -> waypoints``.
#: ``obstacles`` are the wire dicts (``{"shape": "disc", "center_m": …, "radius_m": …}``);
#: the returned list of :class:`Goal` is tracked in turn, the last being the final goal.
#: Raise :class:`~wamqp.exceptions.PlanningError` when no route is found.
Planner = Callable[[RobotState | None, Goal, list[dict[str, Any]]], list[Goal]]


def plan_waypoints(planner: Planner, start: RobotState | None, goal: Goal,
                   obstacles: list[dict[str, Any]]) -> list[Goal]:
    """Run ``planner``; any refusal of it is a :class:`PlanningError` (``planning_failed``)
    keeping the planner's message and field."""
    try:
        waypoints = list(planner(start, goal, obstacles))
    except PlanningError:
        raise
    except WamqpError as err:
        raise PlanningError(err.message, field=err.field) from None
    if not waypoints:
        raise PlanningError("the planner returned no waypoints")
    return waypoints


def plan_reply(waypoints: list[Goal], planning_time_s: float,
               msgs: wire.Messages = wire.PLANAR) -> wire.PlanReply | wire.PlanReplyV2:
    """The ``…/plan`` reply listing ``waypoints``, in the message set ``msgs``'s version
    (poses in its wire order; the angle tolerance under its name)."""
    return msgs.plan(
        version=msgs.version,
        waypoints=[msgs.waypoint(**{
            "q": None if w.q_rad is None else [float(v) for v in w.q_rad],
            "object": None if w.object_pose is None else msgs.pose_to_wire(w.object_pose),
            "tolerance_q_rad": w.tolerance_q_rad, "tolerance_pos_m": w.tolerance_pos_m,
            msgs.angle_tolerance: w.tolerance_theta_rad}) for w in waypoints],
        planning_time_s=planning_time_s)


#: ``done(key, waypoints, error)``: a goal's planning ended with a route or an error.
Done = Callable[[Any, "list[Goal] | None", "Exception | None"], None]


class GoalPlanning:
    """Plans goals with obstacles off the caller's thread.

    :meth:`start` returns at once; the planner runs in a new thread (``spawn`` makes
    and starts it; tests pass one that runs inline) and ``done`` is called there with
    the route, or with the exception that ended planning (any exception: a planner
    bug aborts the goal, it does not kill the daemon).
    """

    def __init__(self, planner: Planner, done: Done, *,
                 spawn: Callable[[Callable[[], None], str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.planner = planner
        self.done = done
        self.clock = clock
        self._spawn = spawn or _thread

    def start(self, key: Any, name: str, start: RobotState | None, goal: Goal,
              obstacles: list[dict[str, Any]]) -> None:
        def run() -> None:
            t0 = self.clock()
            try:
                waypoints = plan_waypoints(self.planner, start, goal, obstacles)
            except Exception as err:
                self.done(key, None, err)
                return
            log.info("goal %s: planned %d waypoints in %.2f s", name, len(waypoints),
                     self.clock() - t0)
            self.done(key, waypoints, None)

        self._spawn(run, f"wamqp-plan-{name}")


def _thread(target: Callable[[], None], name: str) -> None:
    threading.Thread(target=target, name=name, daemon=True).start()
