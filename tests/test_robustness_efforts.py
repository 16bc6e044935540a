"""Blind ticks estimate the contact forces from the efforts less the arms' own inertial
torque (the tick graph's ``contact_torque`` stage; its own tests are in
tests/test_dynamics.py): on a randomised stock-MuJoCo plant of the robustness
matrix the estimate follows the true forces.

Measured on seed 1's plant (k×2.07, μ 0.46, k_p×0.71, k_d×0.53, 23 ms dead time), the
+2 cm reach, 250 blind ticks: before the correction the largest normal-force error per
tick had a median of 17.7 N (p95 34.8 N); with it 0.5 N (p95 2.1 N). The estimate is
checked under the motion of the controller without the servo's pending motion
(``controller.pending_leak_s = 0``, the default, pinned here): with it (2 s) the same
reach moves faster and its errors are a median 3.4 N, p95 9.1 N (docs/method.md,
Robustness). The same holds for the sliding test on the estimate
(``controller.effort_sliding``, default on, pinned off here): the reach it lets
through moves more, with errors of a median 1.8 N, p95 7.2 N.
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
    ctl = CFG.controller.model_validate({**CFG.controller.model_dump(), "pending_leak_s": 0.0,
                                         "effort_sliding": False})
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


def _blind_sliding(effort_sliding: bool, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """``(sliding, touching)`` of one blind tick (q, q̇ and efforts only) at the
    quasi-static plant's grasp, whose memory holds a last estimate with every touching
    contact at ``|f_t| = ratio · f_n`` and a slip speed of 1 cm/s (above 2 mm/s)."""
    from wamqp.control.types import RobotState
    from wamqp.scenarios import reachable_object_goal
    from wamqp.sim.quasistatic import QuasiStaticSim

    robot = load_robot(CFG)
    ctl = CFG.controller.model_validate({**CFG.controller.model_dump(),
                                         "effort_sliding": effort_sliding})
    cfg = CFG.model_copy(update={"controller": ctl})
    plant = QuasiStaticSim(cfg, robot=robot)
    q, _, forces = plant.true_state()
    touching = forces[:, 0] > 0.0
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    state = RobotState(0.0, q, dq_rad_s=np.zeros_like(q), effort_nm=plant.effort_nm)
    ctrl.step(state)
    mem = ctrl.functions.memory
    est = forces.copy()
    est[:, 1] = np.where(touching, ratio * forces[:, 0], 0.0)
    mem.view(ctrl._memory, "f_est")[:] = est
    mem.view(ctrl._memory, "slip")[:] = 0.01
    ctrl.step(RobotState(ctrl.dt_s, q, dq_rad_s=np.zeros_like(q), effort_nm=plant.effort_nm))
    return ctrl.functions.report.view(ctrl._report, "sliding") > 0.5, touching


def test_blind_sliding_test_reads_the_last_estimate() -> None:
    """With no forces measured the sliding test reads the last tick's estimate from the
    efforts (``controller.effort_sliding``): a contact whose estimate is outside the
    configured cone (0.8 > μ = 0.5) and slips is sliding. Off, the test reads the
    compliance model's forces, whose tangential part is zero: nothing ever slides while
    the QP's cone rows hold the estimate's tangential force (docs/method.md)."""
    sliding, touching = _blind_sliding(True, 0.8)
    assert touching.sum() >= 4
    np.testing.assert_array_equal(sliding, touching)
    inside, _ = _blind_sliding(True, 0.3)  # inside the cone: sticking
    assert not inside.any()
    off, _ = _blind_sliding(False, 0.8)
    assert not off.any()


def test_blind_reaches_that_the_model_forces_aborted_now_succeed() -> None:
    """Seeds 3–9 of the matrix, the +2 cm reach, blind (one closed loop on stock MuJoCo
    is chaotic, so a count, not one run): with the sliding test on the model's forces
    the estimate reaches the force abort (1.5 f_max = 37.5 N) in 6 of the 7 (measured
    2026-12-17); on the estimate all 7 succeed."""
    from wamqp.experiments.robustness import MatrixCase, run_matrix_case

    ctl = CFG.controller.model_validate({**CFG.controller.model_dump(), "effort_sliding": False})
    off_cfg = CFG.model_copy(update={"controller": ctl})
    forced = succeeded = 0
    for seed in range(3, 10):
        case = MatrixCase(draw_plant(seed), "reach:0.02", "qp", "blind")
        forced += run_matrix_case(case, nominal=off_cfg).outcome == "path_tolerance_violated"
        succeeded += run_matrix_case(case, nominal=CFG).outcome == "succeeded"
    assert forced >= 5, forced
    assert succeeded >= 6, succeeded
