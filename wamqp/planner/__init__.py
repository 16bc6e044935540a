"""Closed-loop sampling-based waypoint generator (DESIGN §6, docs/planner.md).

``plan(cfg, goal, obstacles, budget_iterations=…, seed=…) -> Plan``;
``make_daemon_planner(cfg)`` is the daemon's planner hook (both in
:mod:`wamqp.planner.planning`).

The names are loaded on first use: :mod:`wamqp.planner.obstacles` (the obstacle schema
the wire protocol and the config also use) must be importable without the controller
and the plant behind the planner — a client or a bridge should not pay for those.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from wamqp.planner.planning import Plan, PlannerOptions, execute, make_daemon_planner, plan

__all__ = ["Plan", "PlannerOptions", "execute", "make_daemon_planner", "plan"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module("wamqp.planner.planning"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
