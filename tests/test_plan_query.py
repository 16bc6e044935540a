"""``…/plan``: a plan without execution, and the ``planning`` state of a goal.

The daemon runs in this process with a stand-in planner (so the test controls how
long planning takes and what it returns); the bridge is a real ``wamqp sim
--lockstep`` process on 127.0.0.1. Waits are for events (the stand-in planner is held
on an event until the test has looked), never timed.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

from service_helpers import CFG, KEYS, STATE_TIMEOUT_S, WAIT_S, Rig, reachable

from wamqp import scenarios
from wamqp.control.controller import Controller
from wamqp.control.types import Goal
from wamqp.exceptions import PlanningError
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.daemon import Daemon, DaemonOptions

DISC = {"shape": "disc", "center_m": [0.4, 0.4], "radius_m": 0.05}


def test_plan_query_returns_waypoints_and_goals_show_planning(tmp_path: Path) -> None:
    release = threading.Event()
    calls: list[list[dict]] = []

    def planner(start: object, goal: Goal, obstacles: list[dict]) -> list[Goal]:
        calls.append(obstacles)
        if obstacles and obstacles[0]["radius_m"] > 1.0:
            raise PlanningError("no jamming-free collision-free path found in 0.1 s")
        if obstacles and obstacles[0]["radius_m"] == 0.06:
            release.wait(WAIT_S)  # hold the goal in `planning` until the test looks
        return [scenarios.reachable_object_goal(CFG, distance_m=0.0125), goal]

    r = Rig(tmp_path)
    session = zs.open_session(zs.SessionOptions(mode="peer", listen=[r.endpoint]))
    daemon = Daemon(CFG, Controller(CFG), session,
                    DaemonOptions.from_config(CFG, state_timeout_s=STATE_TIMEOUT_S), planner)
    try:
        daemon.start()
        r.start_bridge()
        r.connect()
        r.wait_ready()
        # a plan, not executed: two waypoints, the last one the goal itself
        ok, rep = r.query(KEYS.plan, json.dumps({"object": reachable(),
                                                  "obstacles": [DISC]}).encode())
        assert ok, rep
        plan = wire.PlanReply.model_validate(rep)
        assert len(plan.waypoints) == 2
        assert plan.waypoints[-1].object == reachable()
        assert plan.waypoints[0].tolerance_pos_m > 0 and plan.planning_time_s >= 0
        assert calls == [[DISC]]
        assert r.status().state is wire.GoalState.IDLE  # nothing was executed
        # errors name what went wrong
        walled = {"object": reachable(), "obstacles": [{**DISC, "radius_m": 2.0}]}
        ok, rep = r.query(KEYS.plan, json.dumps(walled).encode())
        assert not ok and rep["error_code"] == "planning_failed", rep
        ok, rep = r.query(KEYS.plan, b'{"object": [0.0, 0.3]}')
        assert not ok and rep["error_code"] == "invalid_goal" and rep["field"] == "object", rep
        ok, rep = r.query(KEYS.plan, json.dumps({"object": [0.5, 0.3, 0.0]}).encode())
        assert not ok and rep["field"] == "object", rep  # outside the object workspace
        # a goal with obstacles is `planning` while the planner runs, then executes
        ok, rep = r.goal(id="slow", object=reachable(), obstacles=[{**DISC, "radius_m": 0.06}],
                         timeout_s=300)
        assert ok and rep["state"] == "planning", rep
        # the daemon serves status while the planner is still held: planning runs in
        # its own thread (a status answered only after the release would not say so)
        assert r.status("slow").state is wire.GoalState.PLANNING
        assert not release.is_set()
        release.set()
        end = r.wait_terminal("slow", 240)
        assert end.state is wire.GoalState.SUCCEEDED, end
    finally:
        release.set()
        daemon.stop()
        r.close()
        zs.close_session(session)
