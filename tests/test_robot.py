"""Robot kinematics: capsules from the URDF, point Jacobians against finite differences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from wamqp.exceptions import ConfigError, ModelError
from wamqp.model.robot import RobotModel


def test_capsules_come_from_the_urdf(robot: RobotModel) -> None:
    assert robot.n_joints == 6
    assert robot.link_names[:3] == ["a_link1", "a_link2", "a_link3"]
    np.testing.assert_allclose(robot.radius_m, 0.02)
    kin = robot.kinematics(np.zeros(6))
    lengths = np.linalg.norm(kin.seg_b_m - kin.seg_a_m, axis=1)
    np.testing.assert_allclose(lengths, [0.25, 0.20, 0.15] * 2, atol=1e-12)
    np.testing.assert_allclose(kin.seg_a_m[0], [-0.25, 0.0], atol=1e-12)
    np.testing.assert_allclose(kin.seg_a_m[3], [0.25, 0.0], atol=1e-12)


def _jacobian_and_fd(robot: RobotModel, q: np.ndarray, s: np.ndarray):
    """Point Jacobians of points a fraction ``s`` along each capsule, and their FD."""
    kin = robot.kinematics(q)
    pts = kin.seg_a_m + s[:, None] * (kin.seg_b_m - kin.seg_a_m)
    jac = kin.point_jacobian(np.arange(robot.n_capsules), pts)
    h = 1e-6
    fd = np.zeros_like(jac)
    for j in range(robot.n_joints):
        dq = np.zeros(robot.n_joints)
        dq[j] = h
        kp, km = robot.kinematics(q + dq), robot.kinematics(q - dq)
        pp = kp.seg_a_m + s[:, None] * (kp.seg_b_m - kp.seg_a_m)
        pm = km.seg_a_m + s[:, None] * (km.seg_b_m - km.seg_a_m)
        fd[:, :, j] = (pp - pm) / (2 * h)
    return kin, jac, fd


def test_point_jacobian_matches_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-2.0, 2.0, robot.n_joints)
        _, jac, fd = _jacobian_and_fd(robot, q, rng.uniform(0, 1, robot.n_capsules))
        np.testing.assert_allclose(jac, fd, atol=1e-8)


def test_wrong_size_q_is_a_model_error(robot: RobotModel) -> None:
    with pytest.raises(ModelError) as err:
        robot.kinematics(np.zeros(5))
    assert err.value.field == "q"


def test_non_planar_urdf_is_rejected(tmp_path) -> None:
    urdf = tmp_path / "tilted.urdf"
    urdf.write_text("""<robot name="t"><link name="world"/>
 <link name="l1"><collision><origin xyz="0.1 0 0" rpy="0 1.5707963 0"/>
 <geometry><cylinder radius="0.02" length="0.2"/></geometry></collision></link>
 <joint name="j1" type="revolute"><parent link="world"/><child link="l1"/>
 <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""")
    robot = RobotModel(urdf, ["l1"])
    with pytest.raises(ConfigError, match="task plane") as err:
        robot.check_planar(np.array([0.3]))
    assert err.value.field == "dimension"


def test_link_without_collision_cylinder_is_rejected(tmp_path) -> None:
    urdf = tmp_path / "bare.urdf"
    urdf.write_text("""<robot name="t"><link name="world"/><link name="l1"/>
 <joint name="j1" type="revolute"><parent link="world"/><child link="l1"/>
 <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""")
    with pytest.raises(ConfigError) as err:
        RobotModel(urdf, ["l1"])
    assert err.value.field == "contacts.links.0"


BAXTER_URDF = "example-robot-data/robots/baxter_description/urdf/baxter.urdf"
BAXTER_LOCKED = {"head_pan": 0.0, "l_gripper_l_finger_joint": 0.0,
                 "l_gripper_r_finger_joint": 0.0, "r_gripper_l_finger_joint": 0.0,
                 "r_gripper_r_finger_joint": 0.0}
BAXTER_LINKS = ["left_upper_elbow_visual", "left_upper_forearm_visual", "left_wrist",
                "right_upper_elbow_visual", "right_upper_forearm_visual", "right_wrist"]


@pytest.fixture(scope="module")
def baxter() -> RobotModel:
    from wamqp.model.robot import package_dirs

    urdf = next(Path(d) / BAXTER_URDF for d in package_dirs() if (Path(d) / BAXTER_URDF).is_file())
    return RobotModel(urdf, BAXTER_LINKS, dimension=3, locked_joints=BAXTER_LOCKED,
                      package_dirs=package_dirs())


def test_locked_joints_leave_the_arms(baxter: RobotModel) -> None:
    assert baxter.n_joints == 14
    assert baxter.joint_names[:2] == ["left_s0", "left_s1"]
    assert "head_pan" not in baxter.joint_names
    np.testing.assert_allclose(baxter.radius_m, 0.06)
    kin = baxter.kinematics(np.zeros(14))
    assert kin.seg_a_m.shape == (6, 3) and kin.dimension == 3
    # the upper arm's cylinder is 2 × 0.1365 m long
    np.testing.assert_allclose(np.linalg.norm(kin.seg_b_m[0] - kin.seg_a_m[0]), 0.273)


def test_spatial_point_jacobian_matches_fd_and_pinocchio(baxter: RobotModel) -> None:
    rng = np.random.default_rng(1)
    model, data = baxter.model, baxter.data
    for _ in range(3):
        q = rng.uniform(-1.0, 1.0, 14)
        kin, jac, fd = _jacobian_and_fd(baxter, q, rng.uniform(0, 1, baxter.n_capsules))
        np.testing.assert_allclose(jac, fd, atol=1e-8)
        # Pinocchio's own LOCAL_WORLD_ALIGNED frame Jacobian at each link's frame origin
        baxter.kinematics(q)
        pin.updateFramePlacements(model, data)
        for i, link in enumerate(BAXTER_LINKS):
            fid = model.getFrameId(link)
            ref = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            mine = kin.point_jacobian(np.array([i]), data.oMf[fid].translation[None])[0]
            np.testing.assert_allclose(mine, ref, atol=1e-12)


def test_unknown_locked_joint_names_the_key(tmp_path) -> None:
    from wamqp.model.robot import package_dirs

    urdf = next(Path(d) / BAXTER_URDF for d in package_dirs() if (Path(d) / BAXTER_URDF).is_file())
    with pytest.raises(ConfigError) as err:
        RobotModel(urdf, BAXTER_LINKS, dimension=3, locked_joints={"neck": 0.0})
    assert err.value.field == "robot.locked_joints.neck"
    with pytest.raises(ConfigError) as err:
        RobotModel(urdf, BAXTER_LINKS, dimension=3, locked_joints={"head_pan": 3.0})
    assert err.value.field == "robot.locked_joints.head_pan"
