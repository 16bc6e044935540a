"""Closed-loop sampling-based waypoint generator (DESIGN §6, docs/planner.md).

``plan(cfg, goal, obstacles, budget_iterations=…, seed=…) -> Plan``; ``make_daemon_planner(cfg)``
is the daemon's planner hook.
"""

from wamqp.planner.plan import Plan, PlannerOptions, execute, make_daemon_planner, plan

__all__ = ["Plan", "PlannerOptions", "execute", "make_daemon_planner", "plan"]
