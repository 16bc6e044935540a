"""Planner scenes: a scene config with ``[[obstacles]]`` plus a goal file beside it.

``config/scenes/<name>.toml`` is a complete scene config (loadable by
:func:`~wamqp.config.load_config`, which validates its ``[[obstacles]]`` tables with the
one obstacle schema, :data:`wamqp.planner.obstacles.ObstacleSpec`).
Because :class:`~wamqp.config.SceneConfig` forbids unknown keys, the goal and the
planner settings live in ``config/scenes/<name>.goal.toml``::

    [goal]
    object = [x_m, y_m, theta_rad]       # required
    q = [...]                            # optional joint goal [rad]
    tolerance_pos_m = 0.003              # optional (else service defaults)
    tolerance_theta_rad = 0.03
    tolerance_q_rad = 0.02

    [planner]                            # optional: PlannerOptions fields (over
                                         # planning.SPATIAL_DEFAULTS in a spatial scene)
    d_safe_m = 0.002
    budget_iterations = 200              # RRT iterations of `wamqp plan` (not seconds)
    seed = 0
    [planner.rrt]                        # optional: RRTOptions fields
    step_m = 0.012

A **spatial** scene (``dimension = 3``) has ``object = [x, y, z, qw, qx, qy, qz]`` (the
wire's order, as ``object.pose_init`` and ``wamqp goal --object``) and
its obstacles in the goal file, ``[[obstacles]]`` tables of
:mod:`wamqp.planner.spatial_obstacles` (spheres, boxes, capsules): the scene config's
``[[obstacles]]`` is the planar schema until protocol v2 unifies the two.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wamqp.config import SceneConfig, data_dir, load_config, read_scene_toml
from wamqp.control.types import Goal
from wamqp.exceptions import ConfigError
from wamqp.planner.obstacles import Obstacle, check_unit_quaternion, pose_from_wire
from wamqp.planner.planning import (
    DEFAULT_BUDGET_ITERATIONS,
    PlannerOptions,
    check_budget_iterations,
)
from wamqp.planner.rrt import RRTOptions
from wamqp.planner.spatial_obstacles import SpatialObstacle, parse_spatial_obstacles


@dataclass(frozen=True)
class Scene:
    """A loaded planner scene."""

    name: str
    path: Path
    cfg: SceneConfig
    goal: Goal
    obstacles: Sequence[Obstacle | SpatialObstacle]
    options: PlannerOptions
    budget_iterations: int
    seed: int


def scenes_dir() -> Path:
    """``config/scenes`` of the source tree (``wamqp/data/scenes`` when installed)."""
    return data_dir() / "scenes"


def scene_dimension(path: Path) -> int:
    """The ``dimension`` key of a scene file (2 when absent; its ``extends`` resolved),
    without loading the robot."""
    try:
        return int(read_scene_toml(path).get("dimension", 2))
    except (ConfigError, TypeError, ValueError):
        return 2


def scene_paths(directory: Path | None = None, dimension: int | None = 2) -> list[Path]:
    """Scene configs (``*.toml`` without ``.goal``), sorted by name.

    ``dimension``: only the planar (2, the default: the callers that run scenes on the
    planar plant) or the spatial (3) ones; ``None``: all.
    """
    d = directory or scenes_dir()
    return sorted(p for p in d.glob("*.toml") if not p.name.endswith(".goal.toml")
                  and (dimension is None or scene_dimension(p) == dimension))


def goal_path(scene_path: Path) -> Path:
    return scene_path.with_name(scene_path.stem + ".goal.toml")


def _vector(value: Any, n: int | None, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("must be a list of numbers", field=field) from None
    if arr.ndim != 1 or (n is not None and arr.shape != (n,)):
        raise ConfigError(f"must be a list of {n} numbers", field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError("must be finite", field=field)
    return arr


def _fields(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def load_scene(path: str | Path) -> Scene:
    """Load ``<name>.toml`` and ``<name>.goal.toml``; errors name the key."""
    path = Path(path)
    cfg = load_config(path)
    obstacles = [o.geometry() for o in cfg.obstacles]
    gp = goal_path(path)
    try:
        data = tomllib.loads(gp.read_text())
    except FileNotFoundError:
        raise ConfigError(f"no goal file {gp.name} next to the scene", field=str(gp)) from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", field=str(gp)) from None
    spatial = int(cfg.dimension) == 3
    for k in data:
        if k not in ("goal", "planner") and not (spatial and k == "obstacles"):
            raise ConfigError("unknown key", field=k)
    if spatial:
        obstacles = parse_spatial_obstacles(data.get("obstacles", []), "obstacles")
    g = data.get("goal")
    if not isinstance(g, dict) or "object" not in g:
        raise ConfigError("missing (needs object = [x_m, y_m, theta_rad], or "
                          "[x, y, z, qw, qx, qy, qz] in a spatial scene)", field="goal.object")
    allowed = {"object", "q", "tolerance_pos_m", "tolerance_theta_rad", "tolerance_q_rad"}
    for k in g:
        if k not in allowed:
            raise ConfigError("unknown key", field=f"goal.{k}")
    svc = cfg.service
    tol = {"tolerance_pos_m": svc.goal_tolerance_pos_m,
           "tolerance_theta_rad": svc.goal_tolerance_theta_rad,
           "tolerance_q_rad": svc.goal_tolerance_q_rad}
    for k in tol:
        if k in g:
            v = g[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise ConfigError("must be a positive number", field=f"goal.{k}")
            tol[k] = float(v)
    object_pose = _vector(g["object"], 7 if spatial else 3, "goal.object")
    if spatial:
        try:
            object_pose = pose_from_wire(check_unit_quaternion(list(object_pose)))
        except ValueError as err:
            raise ConfigError(str(err), field="goal.object") from None
    goal = Goal(object_pose=object_pose,
                q_rad=_vector(g["q"], None, "goal.q") if "q" in g else None, **tol)
    pl = dict(data.get("planner", {}))
    if "budget_s" in pl:
        raise ConfigError("no longer supported: the planner's budget is counted in RRT "
                          "iterations so that its answer does not depend on the machine's "
                          "speed; use budget_iterations = N", field="planner.budget_s")
    budget_iterations = check_budget_iterations(
        pl.pop("budget_iterations", DEFAULT_BUDGET_ITERATIONS), "planner.budget_iterations")
    seed = pl.pop("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f"must be a non-negative integer, got {seed!r}", field="planner.seed")
    rrt = dict(pl.pop("rrt", {}))
    for k in pl:
        if k not in _fields(PlannerOptions) or k == "rrt":
            raise ConfigError("unknown key", field=f"planner.{k}")
    for k in rrt:
        if k not in _fields(RRTOptions):
            raise ConfigError("unknown key", field=f"planner.rrt.{k}")
    options = PlannerOptions.for_scene(cfg, {**pl, "rrt": rrt})
    name = path.stem
    return Scene(name, path, cfg, goal, obstacles, options, budget_iterations, seed)
