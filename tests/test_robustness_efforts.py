"""Blind ticks estimate the contact forces from the efforts less the arms' own inertial
torque (Controller._correct_effort, wamqp.model.effort): on a randomised stock-MuJoCo
plant of the robustness matrix the estimate follows the true forces.

Measured on seed 1's plant (k×2.07, μ 0.46, k_p×0.71, k_d×0.53, 23 ms dead time), the
+2 cm reach, 250 blind ticks: before the correction the largest normal-force error per
tick had a median of 17.7 N (p95 34.8 N); with it 0.5 N (p95 2.1 N). The estimate is
checked under the motion of the controller without the servo's pending motion
(``controller.pending_leak_s = 0``, the default, pinned here): with it (2 s) the same
reach moves faster and its errors are a median 3.4 N, p95 9.1 N (docs/method.md,
Robustness).
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.control.types import RobotState
from wamqp.experiments.cases import make_goal
from wamqp.experiments.robustness import draw_plant, make_matrix_plant
from wamqp.model.robot import load_robot

pytestmark = pytest.mark.timeout(300)

CFG = load_config(default_config_path())


def test_blind_force_estimate_follows_the_true_forces_on_a_random_plant() -> None:
    robot = load_robot(CFG)
    ctl = CFG.controller.model_validate({**CFG.controller.model_dump(), "pending_leak_s": 0.0})
    cfg = CFG.model_copy(update={"controller": ctl})
    plant = make_matrix_plant(cfg, draw_plant(1), blind=True)
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(make_goal(cfg, "reach:0.02", robot))
    errors = []
    for i in range(250):
        s = plant.measure(i * ctrl.dt_s, seq=i)
        assert s.contact_forces_n is None and s.object_pose is None
        cmd = ctrl.step(s)
        true = plant.true_state()[2][:, 0]
        est = np.asarray(cmd.diagnostics.forces_n)[:, 0]
        touching = true > 0.0
        errors.append(float(np.max(np.abs(est[touching] - true[touching]))))
        plant.step(cmd.dq_rad_s, ctrl.dt_s)
    assert np.median(errors) < 2.0 and np.percentile(errors, 95) < 6.0, (
        np.median(errors), np.percentile(errors, 95))


def test_the_correction_needs_two_velocities_and_leaves_measured_forces_alone() -> None:
    robot = load_robot(CFG)
    ctrl = Controller(CFG, robot=robot)
    n = ctrl.n_joints
    q = np.asarray(CFG.grasp.q_init_rad)
    effort = np.linspace(-1.0, 1.0, n)
    sl = ctrl._effort_slice
    # first blind tick at rest: no acceleration known, no velocity: the effort as is
    ctrl.step(RobotState(stamp_s=0.0, q_rad=q, dq_rad_s=np.zeros(n), effort_nm=effort))
    np.testing.assert_allclose(ctrl._state[sl], effort, atol=1e-12)
    # a velocity step over one tick is an acceleration: the inertial torque comes off
    dq = np.full(n, 0.01)
    ctrl.step(RobotState(stamp_s=ctrl.dt_s, q_rad=q, dq_rad_s=dq, effort_nm=effort))
    expect = effort - ctrl._arm.inertial_torque_nm(q, dq, dq / ctrl.dt_s)
    np.testing.assert_allclose(ctrl._state[sl], expect, atol=1e-12)
    # with measured forces the efforts are not used: loaded unchanged
    other = copy.deepcopy(ctrl)
    forces = np.zeros((ctrl.k, 2))
    other.step(RobotState(stamp_s=2 * ctrl.dt_s, q_rad=q, dq_rad_s=2 * dq, effort_nm=effort,
                          contact_forces_n=forces))
    np.testing.assert_allclose(other._state[sl], effort, atol=1e-12)


def test_the_correction_is_off_when_the_config_says_the_arms_are_massless() -> None:
    from wamqp.experiments.runner import told_about

    cfg = told_about(CFG, "quasistatic")
    assert not cfg.controller.effort_inertia and CFG.controller.effort_inertia
    assert told_about(CFG, "mujoco") is CFG
    ctrl = Controller(cfg, robot=load_robot(CFG))
    n = ctrl.n_joints
    q = np.asarray(CFG.grasp.q_init_rad)
    effort = np.linspace(-1.0, 1.0, n)
    for i, dq in enumerate((np.zeros(n), np.full(n, 0.01))):
        ctrl.step(RobotState(stamp_s=i * ctrl.dt_s, q_rad=q, dq_rad_s=dq, effort_nm=effort))
        np.testing.assert_allclose(ctrl._state[ctrl._effort_slice], effort, atol=1e-12)
