"""Blind ticks estimate the contact forces from the efforts less the arms' own inertial
torque (the tick graph's ``contact_torque`` stage; its own tests are in
tests/test_inertial_torque.py): on a randomised stock-MuJoCo plant of the robustness
matrix the estimate follows the true forces.

Measured on seed 1's plant (k×2.07, μ 0.46, k_p×0.71, k_d×0.53, 23 ms dead time), the
+2 cm reach, 250 blind ticks: before the correction the largest normal-force error per
tick had a median of 17.7 N (p95 34.8 N); with it 0.5 N (p95 2.1 N).
"""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.experiments.cases import make_goal
from wamqp.experiments.robustness import draw_plant, make_matrix_plant
from wamqp.model.robot import load_robot

pytestmark = pytest.mark.timeout(300)

CFG = load_config(default_config_path())


def test_blind_force_estimate_follows_the_true_forces_on_a_random_plant() -> None:
    robot = load_robot(CFG)
    plant = make_matrix_plant(CFG, draw_plant(1), blind=True)
    ctrl = Controller(CFG, robot=robot)
    ctrl.set_goal(make_goal(CFG, "reach:0.02", robot))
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
