"""Run experiment cases (in worker processes) and reduce each run to its metrics.

Every run is the offline closed loop :func:`wamqp.sim.rollout.rollout` of a fresh
controller on a fresh plant; the metrics come from the plant's *true* state (not the
controller's estimates). Units: N, m, rad, s; the tables show mm / mrad.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.experiments.cases import METHODS, Case, make_goal, make_plant, scene_for
from wamqp.model.robot import load_robot
from wamqp.sim.rollout import rollout
from wamqp.sim.runlog import RunLog

C = TypeVar("C")
R = TypeVar("R")

#: Groups whose runs keep their time series (for the figures).
KEEP_SERIES = ("squeeze", "reach")


@dataclass
class Result:
    """Metrics of one run (true plant state), plus the run itself when kept."""

    case: Case
    outcome: str
    end_time_s: float  #: simulated time when the run ended [s]
    max_normal_force_n: float  #: largest f_n of any link [N]
    min_normal_force_n: float  #: smallest f_n of the links touching at t = 0 [N]
    final_max_normal_force_n: float  #: largest f_n at the end [N]
    in_window_fraction: float  #: ticks with every initially touching f_n in the window
    joint_error_rad: float  #: final max |q − q_goal| (joint goals), else NaN
    object_position_error_m: float  #: final ‖p − p_goal‖ (object goals), else NaN
    object_angle_error_rad: float  #: final |θ − θ_goal| (object goals), else NaN
    object_displacement_m: float  #: ‖p_end − p_0‖ [m]
    object_max_displacement_m: float  #: max over the run of ‖p − p_0‖ [m]
    wall_s: float  #: wall time of the run [s]
    log: RunLog | None = field(default=None, repr=False)
    min_clearance_m: float = float("nan")  #: obstacle runs: smallest clearance [m]
    plan_time_s: float = float("nan")  #: planned obstacle runs: planning wall time [s]
    waypoints: int = 0  #: planned obstacle runs: number of waypoints
    reason: str = ""  #: why a run failed, when the outcome alone does not say

    @property
    def succeeded(self) -> bool:
        return self.outcome == "succeeded"


def _base_cfg(config_path: str | None) -> SceneConfig:
    return load_config(config_path or default_config_path())


def run_case(case: Case, config_path: str | None = None) -> Result:
    """Run one case on the scene at ``config_path`` (default scene if None)."""
    if case.group == "obstacles":
        return run_obstacle_case(case)
    t0 = time.perf_counter()
    nominal = _base_cfg(config_path)
    robot = load_robot(nominal)
    goal = make_goal(nominal, case.goal, robot)
    cfg = scene_for(nominal, case.variation)
    log = closed_loop(cfg, case.plant, robot, goal, case.method, case.duration_s)
    return summarize(case, log, goal_q=goal.q_rad, goal_pose=goal.object_pose,
                     wall_s=time.perf_counter() - t0,
                     keep=case.group in KEEP_SERIES and case.variation == "nominal")


def closed_loop(cfg: SceneConfig, plant: str, robot, goal, method: str,
                duration_s: float) -> RunLog:
    """A fresh plant of kind ``plant`` on ``cfg`` and a fresh controller with ``method``
    (:data:`~wamqp.experiments.cases.METHODS`) on ``goal``, run for ``duration_s``."""
    sim = make_plant(cfg, plant, robot if plant == "quasistatic" else None)
    field_name, use_qp = METHODS[method]
    # the controller keeps the nominal model: it does not know of the variation, only
    # of its measurement flags (``[sim]`` is the bridge's table, not the model's)
    ctrl = Controller(cfg, robot=robot, field=field_name)
    ctrl.set_goal(goal)
    return rollout(ctrl, sim, duration_s, use_qp=use_qp)


def summarize(case: Case, log: RunLog, goal_q: np.ndarray | None, goal_pose: np.ndarray | None,
              wall_s: float = 0.0, keep: bool = False) -> Result:
    """Reduce a run to a :class:`Result` (see its fields for units)."""
    a = log.arrays()
    fn = a["forces_n"][:, :, 0]
    ft, in_window = log.initial_contact_forces()
    pose = a["object_pose"]
    disp = np.linalg.norm(pose[:, :2] - pose[0, :2], axis=1)
    q_err = (float(np.max(np.abs(a["q_rad"][-1] - goal_q))) if goal_q is not None
             else float("nan"))
    if goal_pose is not None:
        e = pose[-1] - goal_pose
        pos_err = float(np.linalg.norm(e[:2]))
        th_err = float(abs((e[2] + np.pi) % (2 * np.pi) - np.pi))
    else:
        pos_err = th_err = float("nan")
    return Result(
        case=case, outcome=log.outcome, end_time_s=float(a["t_s"][-1]),
        max_normal_force_n=float(fn.max()),
        min_normal_force_n=float(ft.min()) if ft.size else 0.0,
        final_max_normal_force_n=float(fn[-1].max()),
        in_window_fraction=float(in_window.mean()) if ft.size else 0.0,
        joint_error_rad=q_err, object_position_error_m=pos_err, object_angle_error_rad=th_err,
        object_displacement_m=float(disp[-1]), object_max_displacement_m=float(disp.max()),
        wall_s=wall_s, log=log if keep else None,
    )


def run_cases(cases: Iterable[C], workers: int | None = None,
              config_path: str | None = None,
              progress: Callable[[R], None] | None = None,
              run: Callable[[C, str | None], R] = run_case) -> list[R]:  # type: ignore[assignment]
    """Run ``cases`` with ``run(case, config_path)`` (default :func:`run_case`; a
    module-level function, it crosses into the workers) on ``workers`` processes
    (default: the CPU count, at most 2 per the project's budget), calling ``progress``
    after each; results in case order. A case needs ``duration_s`` and ``plant`` (for
    the scheduling)."""
    cases = list(cases)
    n = workers if workers is not None else min(2, os.cpu_count() or 1)
    out: dict[int, R] = {}
    if n <= 1:
        for i, c in enumerate(cases):
            out[i] = run(c, config_path)
            if progress:
                progress(out[i])
    else:
        # longest first, so that the pool does not end waiting on one long run
        order = sorted(range(len(cases)), key=lambda i: -_cost(cases[i]))
        with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(run, cases[i], config_path): i for i in order}
            for fut in as_completed(futures):
                i = futures[fut]
                out[i] = fut.result()
                if progress:
                    progress(out[i])
    return [out[i] for i in range(len(cases))]


def _cost(case: Any) -> float:
    """Rough relative wall cost of a case (for scheduling only)."""
    return case.duration_s * (1.5 if case.plant.startswith("mujoco") else 1.0)


def run_obstacle_case(case: Case) -> Result:
    """A planner scene (``goal = "scene:<name>"``), ``method`` ``direct`` (the controller
    straight to the goal) or ``planned`` (closed-loop RRT waypoints tracked in turn).

    Both run on the planner's own model (quasi-static plant at the planning rate) with
    :func:`wamqp.planner.planning.execute`, which stops at the first state closer than
    ``d_safe`` to an obstacle or with a force outside the window.
    """
    from wamqp.exceptions import PlanningError
    from wamqp.planner.planning import execute, plan
    from wamqp.planner.scenes import load_scene, scenes_dir

    t0 = time.perf_counter()
    scene = load_scene(scenes_dir() / f"{case.goal.split(':', 1)[1]}.toml")
    opt = scene.options
    plan_time = float("nan")
    n_wp = 1
    if case.method == "planned":
        try:
            result = plan(scene.cfg, scene.goal, scene.obstacles,
                          budget_iterations=scene.budget_iterations, seed=scene.seed,
                          options=opt)
        except PlanningError as err:
            k = len(scene.cfg.contacts.links)
            log = RunLog(list(scene.cfg.contacts.links), scene.cfg.grasp.force_min_n,
                         scene.cfg.grasp.force_max_n)
            log.append(0.0, np.asarray(scene.cfg.grasp.q_init_rad),
                       np.asarray(scene.cfg.object.pose_init), np.zeros((k, 2)), np.zeros(1))
            log.outcome = "planning_failed"
            r = summarize(case, log, None, scene.goal.object_pose,
                          wall_s=time.perf_counter() - t0)
            r.reason = str(err)
            return r
        plan_time, n_wp = result.plan_time_s, len(result.waypoints)
        ex = execute(result, result.waypoints, horizon_s=case.duration_s)
    else:
        ex = execute(scene.cfg, [scene.goal], obstacles=scene.obstacles, d_safe_m=opt.d_safe_m,
                     horizon_s=case.duration_s, rate_hz=opt.rate_hz)
    log = ex.log
    log.outcome = "succeeded" if ex.succeeded else "failed"
    r = summarize(case, log, None, scene.goal.object_pose, wall_s=time.perf_counter() - t0,
                  keep=False)
    r.min_clearance_m = ex.min_clearance_m
    r.plan_time_s = plan_time
    r.waypoints = n_wp
    r.reason = ex.reason
    return r

