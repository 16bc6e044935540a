"""What the experiments run: goals × methods × plants × variations, as plain records.

A :class:`Case` is small, frozen and picklable (it crosses into worker processes);
:func:`build` turns it into a scene config, a goal, a plant and the rollout options.

- **methods**: ``naive`` (naive field, no QP), ``perturbed_no_qp`` (perturbed field,
  its nominal velocity scaled into the limits, no QP), ``qp`` (perturbed field + QP:
  the controller);
- **plants**: ``quasistatic`` (our nonlinear statics), ``mujoco`` (stock MuJoCo contact:
  friction tangentially rigid while sticking), ``mujoco_skin`` (MuJoCo with the link
  capsules on tangentially compliant skins of ``contacts.tangential_stiffness_n_per_m``,
  the controller's contact law);
- **goals**: ``squeeze`` (the arms close: a joint goal), ``reach:<d>`` (the object
  moved ``d`` [m] along the squeeze-free direction, which rolls it: translation and
  rotation), ``pose:<dx>:<dy>:<dθ>`` (an object goal offset from the settled grasp
  [m, m, rad]);
- **variations** (:data:`VARIATIONS`): changes of the ``[sim]`` table the controller
  does not know of (stiffness mismatch, actuator lag, measurement noise) or that take
  measurements away from it (no measured forces, no measured object pose).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wamqp.config import SceneConfig, with_section_keys
from wamqp.control.types import Goal
from wamqp.model.robot import RobotModel
from wamqp.scenarios import reachable_object_goal, squeeze_goal

#: method → (field, use the QP); obstacle scenes use ``direct`` / ``planned`` instead
METHODS: dict[str, tuple[str, bool]] = {
    "naive": ("naive", False),
    "perturbed_no_qp": ("perturbed", False),
    "qp": ("perturbed", True),
}
OBSTACLE_METHODS: tuple[str, ...] = ("direct", "planned")

#: plant kinds, in table order
PLANTS: tuple[str, ...] = ("quasistatic", "mujoco", "mujoco_skin")

#: variation name → (``[sim]`` updates, label for the tables)
VARIATIONS: dict[str, tuple[dict[str, Any], str]] = {
    "nominal": ({}, "nominal"),
    "stiffness_x0.5": ({"stiffness_scale": 0.5}, "contact stiffness ×0.5"),
    "stiffness_x2": ({"stiffness_scale": 2.0}, "contact stiffness ×2"),
    "stiffness_x5": ({"stiffness_scale": 5.0}, "contact stiffness ×5"),
    "lag_30ms": ({"actuator_lag_s": 0.03}, "actuator lag 30 ms"),
    "lag_100ms": ({"actuator_lag_s": 0.1}, "actuator lag 100 ms"),
    "noise_1e-4": ({"joint_noise_rad": 1e-4}, "joint noise σ 0.1 mrad"),
    "noise_1e-3": ({"joint_noise_rad": 1e-3}, "joint noise σ 1 mrad"),
    "no_forces": ({"publish_forces": False}, "no measured forces"),
    "no_object": ({"publish_object": False}, "no measured object pose"),
    "no_forces_no_object": ({"publish_forces": False, "publish_object": False},
                            "neither forces nor pose"),
}


@dataclass(frozen=True)
class Case:
    """One closed-loop run. ``duration_s`` [s] is the simulated time limit."""

    group: str
    plant: str
    goal: str
    method: str = "qp"
    variation: str = "nominal"
    duration_s: float = 8.0

    @property
    def key(self) -> str:
        return f"{self.group}/{self.plant}/{self.goal}/{self.method}/{self.variation}"


def scene_for(cfg: SceneConfig, variation: str) -> SceneConfig:
    """``cfg`` with the variation's ``[sim]`` updates (validated)."""
    updates, _ = VARIATIONS[variation]
    if not updates:
        return cfg
    return with_section_keys(cfg, "sim", **updates)


def make_goal(cfg: SceneConfig, spec: str, robot: RobotModel | None = None) -> Goal:
    """The goal named by ``spec`` (module docstring), on the *nominal* scene."""
    kind, *args = spec.split(":")
    if kind == "squeeze" and not args:
        return squeeze_goal(cfg, robot)
    if kind == "reach" and len(args) == 1:
        return reachable_object_goal(cfg, float(args[0]), robot)
    if kind == "scene" and len(args) == 1:
        from wamqp.planner.scenes import load_scene, scenes_dir

        return load_scene(scenes_dir() / f"{args[0]}.toml").goal
    if kind == "pose" and len(args) == 3:
        base = reachable_object_goal(cfg, 0.0, robot).object_pose
        return Goal(object_pose=base + np.array([float(a) for a in args]))
    raise ValueError(f"unknown goal spec {spec!r}")


def goal_label(spec: str) -> str:
    """Human-readable goal name for the tables."""
    kind, *args = spec.split(":")
    if kind == "reach":
        return f"free direction {float(args[0]) * 100:+.0f} cm"
    if kind == "scene":
        return f"scene {args[0]}"
    if kind == "pose":
        dx, dy, dth = (float(a) for a in args)
        return f"Δ({dx * 1000:+.0f} mm, {dy * 1000:+.0f} mm, {dth * 1000:+.0f} mrad)"
    return spec


def make_plant(cfg: SceneConfig, kind: str, robot: RobotModel | None = None) -> Any:
    """A fresh plant of ``kind`` on ``cfg`` (its ``[sim]`` table included)."""
    if kind == "quasistatic":
        from wamqp.sim.quasistatic import QuasiStaticSim

        return QuasiStaticSim(cfg, robot=robot)
    if kind in ("mujoco", "mujoco_skin"):
        from wamqp.sim.mujoco_plant import MujocoPlant

        return MujocoPlant(cfg, tangential_skin=kind == "mujoco_skin")
    raise ValueError(f"unknown plant {kind!r}")


# ---------------------------------------------------------------------- the sets

#: The object goals: along the free direction (a rolling motion: translation and
#: rotation), both signs, 1–3 cm; a pure rotation of 50 mrad (reachable on the
#: quasi-static model); a pure 1 cm translation in x, *not* in the reachable set (the
#: controller should stop with "no jamming-free progress" rather than squeeze).
REACH_GOALS: tuple[str, ...] = (
    "reach:0.01", "reach:-0.01", "reach:0.02", "reach:-0.02", "reach:0.03", "reach:-0.03",
    "pose:0:0:0.05", "pose:0.01:0:0",
)

#: Robustness goals (the squeeze shows the force window, the reach shows progress).
ROBUST_GOALS: tuple[str, ...] = ("reach:0.02", "squeeze")
ROBUST_PLANTS: tuple[str, ...] = ("quasistatic", "mujoco_skin")


def obstacle_cases(duration_s: float = 10.0) -> list[Case]:
    """Direct vs planned run of every planner scene in ``config/scenes`` (empty when the
    planner package or the scenes are not there)."""
    try:
        from wamqp.planner.scenes import scene_paths
    except ImportError:
        return []
    return [Case("obstacles", "quasistatic", f"scene:{p.stem}", m, duration_s=duration_s)
            for p in scene_paths() for m in ("direct", "planned")]


def full_set() -> list[Case]:
    """The full experiment set (a few minutes on 2 cores)."""
    # the QP runs get 8 s (on MuJoCo + skins the squeeze stalls only after ≈ 7.8 s);
    # the baselines without QP end at the goal or run into the limit: 5 s show it
    cases = [Case("squeeze", p, "squeeze", m, duration_s=8.0 if m == "qp" else 5.0)
             for p in PLANTS for m in METHODS]
    cases += [Case("reach", p, g, "qp", duration_s=8.0) for p in PLANTS for g in REACH_GOALS]
    cases += [Case("reach", p, "reach:0.02", m, duration_s=5.0)
              for p in ("quasistatic", "mujoco_skin") for m in ("naive", "perturbed_no_qp")]
    cases += [Case("robustness", p, g, "qp", v, duration_s=6.0)
              for p in ROBUST_PLANTS for g in ROBUST_GOALS for v in VARIATIONS
              if v != "nominal"]
    cases += obstacle_cases()
    return cases


def quick_set() -> list[Case]:
    """The ``--quick`` set (about a minute on 2 loaded cores): the squeeze on the
    quasi-static and skinned MuJoCo plants (naive vs QP) and on stock MuJoCo (QP), the
    2 cm reach on the quasi-static and skinned MuJoCo plants, one robustness case."""
    cases = [Case("squeeze", p, "squeeze", m, duration_s=2.0)
             for p in ("quasistatic", "mujoco_skin") for m in ("naive", "qp")]
    cases.append(Case("squeeze", "mujoco", "squeeze", "qp", duration_s=2.0))
    cases += [Case("reach", p, "reach:0.02", "qp", duration_s=3.0)
              for p in ("quasistatic", "mujoco_skin")]
    cases.append(Case("robustness", "quasistatic", "reach:0.02", "qp", "no_forces",
                      duration_s=3.0))
    return cases
