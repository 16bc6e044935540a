"""Property-based tests of the controller (hypothesis).

Random but well-formed states near the default grasp — joint perturbations, object
poses off the equilibrium, forces anywhere from none to far outside the window, with
or without the optional fields — must never raise, never give a non-finite command,
and always respect the velocity limits; anything the controller cannot trust holds.
The controller under test is the daemon's: ``make_controller(cfg)`` with the config's
``controller.backend``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from wamqp.control.controller import Controller
from wamqp.control.factory import make_controller
from wamqp.control.types import Mode, RobotState, TickStatus
from wamqp.scenarios import reachable_object_goal, squeeze_goal

finite = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)
FIXTURES_OK = [HealthCheck.function_scoped_fixture]


@pytest.fixture(scope="module")
def controllers(cfg, robot):
    reach = make_controller(cfg, robot=robot)
    reach.set_goal(reachable_object_goal(cfg, robot=robot))
    squeeze = make_controller(cfg, robot=robot)
    squeeze.set_goal(squeeze_goal(cfg, robot))
    return {"reach": reach, "squeeze": squeeze}


@st.composite
def near_grasp_states(draw, q0: np.ndarray, pose0: np.ndarray, f0: np.ndarray):
    dq = draw(arrays(float, 6, elements=st.floats(-0.05, 0.05)))
    dpose = draw(arrays(float, 3, elements=st.floats(-0.005, 0.005)))
    with_pose = draw(st.booleans())
    force_mode = draw(st.sampled_from(["measured", "effort", "model"]))
    forces = f0 * draw(st.floats(0.0, 20.0)) + draw(
        arrays(float, (6, 2), elements=st.floats(-5.0, 5.0)))
    forces[:, 0] = np.abs(forces[:, 0])
    effort = draw(arrays(float, 6, elements=st.floats(-20.0, 20.0)))
    return RobotState(
        stamp_s=draw(st.floats(0.0, 100.0)),
        q_rad=q0 + dq,
        dq_rad_s=draw(arrays(float, 6, elements=finite)),
        effort_nm=effort if force_mode == "effort" else None,
        object_pose=pose0 + dpose if with_pose else None,
        contact_forces_n=forces if force_mode == "measured" else None,
    )


def _check(ctrl: Controller, state: RobotState) -> None:
    cmd = ctrl.step(state)
    assert cmd.dq_rad_s.shape == (ctrl.n_joints,)
    assert np.all(np.isfinite(cmd.dq_rad_s))
    assert np.all(np.abs(cmd.dq_rad_s) <= ctrl.velocity_max_rad_s + 1e-9)
    if cmd.mode == Mode.HOLD:
        assert np.all(cmd.dq_rad_s == 0.0)
    assert isinstance(cmd.diagnostics.status, TickStatus)


@settings(max_examples=150, deadline=None, suppress_health_check=FIXTURES_OK)
@given(data=st.data())
def test_well_formed_states_near_the_grasp(controllers, grasp, data) -> None:
    which = data.draw(st.sampled_from(["reach", "squeeze"]))
    state = data.draw(near_grasp_states(grasp.q_rad, grasp.object_pose, grasp.forces_n))
    _check(controllers[which], state)


@settings(max_examples=100, deadline=None, suppress_health_check=FIXTURES_OK)
@given(q=arrays(float, 6, elements=anything), pose=arrays(float, 3, elements=anything))
def test_garbage_numbers_hold(controllers, q, pose) -> None:
    ctrl = controllers["reach"]
    cmd = ctrl.step(RobotState(0.0, q, object_pose=pose))
    assert np.all(np.isfinite(cmd.dq_rad_s))
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(pose))):
        assert cmd.mode == Mode.HOLD and cmd.diagnostics.status == TickStatus.BAD_INPUT


@settings(max_examples=60, deadline=None, suppress_health_check=FIXTURES_OK)
@given(q=arrays(float, 6, elements=st.floats(-3.0, 3.0)),
       pose=arrays(float, 3, elements=st.floats(-0.5, 0.5)))
def test_anywhere_in_the_joint_space(controllers, q, pose) -> None:
    """Far from the grasp: contacts lost or deep — hold or move, never NaN or raise."""
    _check(controllers["reach"], RobotState(0.0, q, object_pose=pose))
