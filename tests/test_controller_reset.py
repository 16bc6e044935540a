"""Where a controller's object pose starts (:meth:`Controller.reset`): measured; with
none measured (planar), the centre where the initial grasp's touching links sit at the
measured joints; else the grasp's equilibrium."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.control.types import Goal, RobotState
from wamqp.model.robot import load_robot
from wamqp.sim.quasistatic import QuasiStaticSim

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)
SIM = CFG.sim.model_copy(update={"publish_forces": False, "publish_object": False})
BLIND = CFG.model_copy(update={"sim": SIM})


def _pose(ctrl: Controller) -> np.ndarray:
    return ctrl.functions.memory.view(ctrl._memory, "pose").copy()


def test_blind_the_centre_comes_from_the_links_at_the_measured_joints() -> None:
    """On a quasi-static plant 5× stiffer than configured the grasp settles elsewhere
    than the model's equilibrium; reset with a blind state, the controller's centre is
    within 0.1 mm of the plant's (the equilibrium's is farther), and its first tick sees
    the plant's touching links."""
    plant = QuasiStaticSim(BLIND, robot=ROBOT, stiffness_scale=5.0)
    _, true_pose, forces = plant.true_state()
    state = plant.measure(0.0, seq=0)
    assert state.object_pose is None and state.contact_forces_n is None
    ctrl = Controller(BLIND, robot=ROBOT)
    grasp_pose = _pose(ctrl)  # constructed: the equilibrium's
    assert ctrl.initial_pose_source == "grasp"
    ctrl.reset(state)
    assert ctrl.initial_pose_source == "links"
    fitted = _pose(ctrl)
    err_fit = np.linalg.norm(fitted[:2] - true_pose[:2])
    err_grasp = np.linalg.norm(grasp_pose[:2] - true_pose[:2])
    assert err_fit < 1e-4 and err_fit < err_grasp, (err_fit, err_grasp)
    assert fitted[2] == grasp_pose[2]  # the angle is not seen by the links
    ctrl.set_goal(Goal(q_rad=np.asarray(CFG.grasp.q_init_rad)))
    cmd = ctrl.step(state)
    np.testing.assert_array_equal(np.asarray(cmd.diagnostics.active, bool),
                                  forces[:, 0] > 0.0)


def test_on_stock_mujoco_the_fitted_start_sees_the_loaded_links() -> None:
    """The matrix's seed 29 (×9.5 stiffer, blind): from the equilibrium's centre the
    first tick misses a link that carries 9.7 N; from the links' it sees all four."""
    pytest.importorskip("mujoco")
    from wamqp.experiments.robustness import draw_plant, make_matrix_plant

    seen = []
    for fitted in (False, True):
        plant = make_matrix_plant(CFG, draw_plant(29), blind=True)
        touching = plant.true_state()[2][:, 0] > 0.0
        state = plant.measure(0.0, seq=0)
        ctrl = Controller(CFG, robot=ROBOT)
        if fitted:
            ctrl.reset(state)
        ctrl.set_goal(Goal(q_rad=np.asarray(CFG.grasp.q_init_rad)))
        seen.append(np.asarray(ctrl.step(state).diagnostics.active, bool))
    assert touching.sum() == 4
    assert not np.array_equal(seen[0], touching)
    np.testing.assert_array_equal(seen[1], touching)


@pytest.mark.parametrize("how", ["far", "nan", "short"])
def test_joints_that_are_not_this_grasp_keep_the_equilibrium(how: str) -> None:
    """Joints far from the grasp (the fit would land > 1 cm away), non-finite or of the
    wrong size: the equilibrium's pose stays, nothing raises (the tick names a bad
    field itself)."""
    ctrl = Controller(BLIND, robot=ROBOT)
    before = _pose(ctrl)
    q = np.asarray(CFG.grasp.q_init_rad, float)
    bad = {"far": q + np.array([0.3, -0.3, 0.3, -0.3, 0.3, -0.3]),
           "nan": np.where(np.arange(q.size) == 2, np.nan, q), "short": q[:4]}[how]
    ctrl.reset(RobotState(0.0, bad))
    assert ctrl.initial_pose_source == "grasp"
    np.testing.assert_array_equal(_pose(ctrl), before)


def test_a_measured_pose_is_taken_as_it_is() -> None:
    ctrl = Controller(CFG, robot=ROBOT)
    pose = np.array([0.001, 0.302, 0.01])
    ctrl.reset(RobotState(0.0, np.asarray(CFG.grasp.q_init_rad), object_pose=pose))
    assert ctrl.initial_pose_source == "measured"
    np.testing.assert_array_equal(_pose(ctrl), pose)
