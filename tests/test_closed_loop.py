"""Closed loop on the quasi-static plant (default grasp, preload 2.5–3.1 N).

The squeeze goal is the paper's jamming case: the naive field drives the arms into
the object and the normal forces exceed f_max; the QP controller keeps every force
inside [f_min, f_max] at every tick and stops with "no jamming-free progress". A
goal along the grasp's free direction is reached with forces inside the window.
"""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.scenarios import reachable_object_goal, squeeze_goal
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import run_goal


def _normal(log) -> np.ndarray:
    return np.asarray(log.forces_n)[:, :, 0]


def _reversal_fraction(log) -> float:
    """Share of ticks whose command points against the previous one (chatter)."""
    dq = np.asarray(log.dq_rad_s)
    return float(np.mean(np.einsum("ij,ij->i", dq[1:], dq[:-1]) < 0.0))


def test_naive_field_jams_on_the_squeeze_goal(cfg, robot) -> None:
    goal = squeeze_goal(cfg, robot)
    log = run_goal(cfg, goal, duration_s=2.0, field="naive", use_qp=False,
                   plant=QuasiStaticSim(cfg, robot=robot))
    fn = _normal(log)
    assert fn.max() > 2.0 * cfg.grasp.force_max_n
    moved = np.linalg.norm(log.object_pose[-1][:2] - log.object_pose[0][:2])
    assert moved < 0.01  # the object barely moves while the squeeze builds up


def test_qp_controller_keeps_forces_and_reports_stall(cfg, robot) -> None:
    goal = squeeze_goal(cfg, robot)
    log = run_goal(cfg, goal, duration_s=6.0, plant=QuasiStaticSim(cfg, robot=robot))
    fn = _normal(log)
    touching = fn[0] > 0
    assert log.outcome == "jam_avoided_no_progress"
    assert fn.max() <= cfg.grasp.force_max_n
    assert fn[:, touching].min() >= cfg.grasp.force_min_n
    assert np.abs(log.q_rad[-1] - goal.q_rad).max() > 0.05  # it did not force its way there
    # near a jam the field fades its correction instead of chattering between ticks
    assert _reversal_fraction(log) < 0.05


@pytest.mark.parametrize("distance_m", [0.02, 0.03])
def test_reachable_goal_is_reached_with_forces_in_window(cfg, robot, distance_m) -> None:
    goal = reachable_object_goal(cfg, distance_m=distance_m, robot=robot)
    log = run_goal(cfg, goal, duration_s=8.0, plant=QuasiStaticSim(cfg, robot=robot))
    assert log.outcome == "succeeded"
    err = np.asarray(log.object_pose[-1]) - goal.object_pose
    assert np.linalg.norm(err[:2]) <= goal.tolerance_pos_m
    assert abs(err[2]) <= goal.tolerance_theta_rad
    fn = _normal(log)
    touching = fn[0] > 0
    assert fn.max() <= cfg.grasp.force_max_n
    assert fn[:, touching].min() >= cfg.grasp.force_min_n
    assert _reversal_fraction(log) < 0.05


class _AbsorbingPlant(QuasiStaticSim):
    """A plant whose servos never move (they absorb every command): the QP's model
    promises a decrease of V that the measurements never show."""

    def step(self, dq_cmd_rad_s: np.ndarray, dt_s: float):  # type: ignore[override]
        return super().step(np.zeros_like(np.asarray(dq_cmd_rad_s, float)), dt_s)


@pytest.mark.parametrize("fraction", [0.05, 0.0])
def test_a_goal_the_plant_absorbs_stalls_on_measured_progress(cfg, robot, fraction) -> None:
    controller = cfg.controller.model_copy(update={"stall_progress_fraction": fraction})
    cfg = cfg.model_copy(update={"controller": controller})
    goal = reachable_object_goal(cfg, distance_m=0.02, robot=robot)
    log = run_goal(cfg, goal, duration_s=4.0, plant=_AbsorbingPlant(cfg, robot=robot))
    slack = np.asarray(log.lyapunov_slack)
    assert np.mean(slack > cfg.controller.stall_slack_rad_s) < 0.5  # the promise held on
    if fraction > 0.0:
        assert log.outcome == "jam_avoided_no_progress"
        window_s = cfg.controller.stall_progress_window_s
        assert log.t_s[-1] == pytest.approx(window_s, abs=0.05)
    else:  # the slack alone never ends it
        assert log.outcome != "jam_avoided_no_progress"
