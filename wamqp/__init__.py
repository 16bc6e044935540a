"""wamqp — jamming-aware whole-arm manipulation control.

The public Python API is the names in ``__all__``; examples/ uses nothing else::

    import wamqp

    cfg = wamqp.load_config(wamqp.default_config_path())
    goal = wamqp.reachable_object_goal(cfg, distance_m=0.02)
    run = wamqp.run_offline(cfg, goal, duration_s=5.0)      # -> RunLog
    print(run.outcome, run.max_normal_force_n)

- scene: :func:`load_config`, :func:`parse_config`, :func:`default_config_path`,
  :class:`SceneConfig` (validated, checked against its URDF);
- control: :func:`make_controller` → a controller with ``set_goal(Goal)`` and
  ``step(RobotState) -> Command``; :class:`Goal`, :class:`RobotState`, :class:`Command`,
  :class:`TickStatus`;
- goals: :func:`reachable_object_goal` (along the squeeze-free direction),
  :func:`free_direction`, :func:`squeeze_goal`;
- offline runs: :func:`run_offline` → :class:`RunLog` (:func:`save_runlog`,
  :func:`load_runlog`, :func:`plot_run`), :class:`QuasiStaticSim` as a plant;
- planning: :func:`plan` → :class:`Plan`;
- a running daemon: :class:`DaemonClient` (``send_goal``, ``wait``, ``cancel``,
  ``status``), raising :class:`ClientError` subclasses (:class:`NoAnswerError`,
  :class:`RequestError`, :class:`GoalRejectedError`);
- errors: :class:`WamqpError` and its subclasses, each naming the offending field.

Layers, each a subpackage: :mod:`wamqp.model` (robot, contacts, grasp maps),
:mod:`wamqp.field` (Lyapunov function, velocity fields), :mod:`wamqp.control` (the
per-tick QP), :mod:`wamqp.sim` (quasi-static and MuJoCo plants), :mod:`wamqp.planner`
(closed-loop RRT), :mod:`wamqp.service` (Zenoh daemon, bridges, protocol).

Everything but the exceptions is imported on first use, so ``import wamqp`` does not
load Pinocchio, Zenoh, CasADi or matplotlib.
"""

from __future__ import annotations

import importlib

from wamqp.exceptions import (
    BridgeLostError,
    ClientError,
    CompileError,
    ConfigError,
    DaemonUnreachableError,
    EquilibriumError,
    GoalRejectedError,
    GraspRankError,
    InvalidGoalError,
    InvalidJointsError,
    InvalidMessageError,
    ModelError,
    NoAnswerError,
    PlanningError,
    PlanningUnavailableError,
    RequestError,
    SolverError,
    UnknownGoalError,
    UnsupportedVersionError,
    WamqpError,
)

__version__ = "0.1.0"

#: ``typing.TYPE_CHECKING`` without importing typing (a third of ``import wamqp``'s time)
TYPE_CHECKING = False

#: public name → module that defines it (imported on first attribute access)
_LAZY: dict[str, str] = {
    "SceneConfig": "wamqp.config",
    "default_config_path": "wamqp.config",
    "load_config": "wamqp.config",
    "parse_config": "wamqp.config",
    "make_controller": "wamqp.control.factory",
    "Command": "wamqp.control.types",
    "Goal": "wamqp.control.types",
    "RobotState": "wamqp.control.types",
    "TickStatus": "wamqp.control.types",
    "free_direction": "wamqp.scenarios",
    "reachable_object_goal": "wamqp.scenarios",
    "squeeze_goal": "wamqp.scenarios",
    "run_offline": "wamqp.offline",
    "QuasiStaticSim": "wamqp.sim.quasistatic",
    "RunLog": "wamqp.sim.runlog",
    "load_runlog": "wamqp.sim.runlog",
    "save_runlog": "wamqp.sim.runlog",
    "plot_run": "wamqp.plotting",
    "Plan": "wamqp.planner.planning",
    "plan": "wamqp.planner.planning",
    "DaemonClient": "wamqp.service.api_client",
}

# Spelled out (not built from _LAZY) so linters and IDEs read it; test_api checks both agree.
__all__ = [
    "BridgeLostError",
    "ClientError",
    "Command",
    "CompileError",
    "ConfigError",
    "DaemonClient",
    "DaemonUnreachableError",
    "EquilibriumError",
    "Goal",
    "GoalRejectedError",
    "GraspRankError",
    "InvalidGoalError",
    "InvalidJointsError",
    "InvalidMessageError",
    "ModelError",
    "NoAnswerError",
    "Plan",
    "PlanningError",
    "PlanningUnavailableError",
    "QuasiStaticSim",
    "RequestError",
    "RobotState",
    "RunLog",
    "SceneConfig",
    "SolverError",
    "TickStatus",
    "UnknownGoalError",
    "UnsupportedVersionError",
    "WamqpError",
    "default_config_path",
    "free_direction",
    "load_config",
    "load_runlog",
    "make_controller",
    "parse_config",
    "plan",
    "plot_run",
    "reachable_object_goal",
    "run_offline",
    "save_runlog",
    "squeeze_goal",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'wamqp' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


if TYPE_CHECKING:
    from typing import Any

    from wamqp.config import SceneConfig, default_config_path, load_config, parse_config
    from wamqp.control.factory import make_controller
    from wamqp.control.types import Command, Goal, RobotState, TickStatus
    from wamqp.offline import run_offline
    from wamqp.planner.planning import Plan, plan
    from wamqp.plotting import plot_run
    from wamqp.scenarios import free_direction, reachable_object_goal, squeeze_goal
    from wamqp.service.api_client import DaemonClient
    from wamqp.sim.quasistatic import QuasiStaticSim
    from wamqp.sim.runlog import RunLog, load_runlog, save_runlog
