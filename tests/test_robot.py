"""Robot kinematics: capsules from the URDF, point Jacobians against finite differences."""

from __future__ import annotations

import numpy as np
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


def test_point_jacobian_matches_finite_differences(robot: RobotModel) -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-2.0, 2.0, robot.n_joints)
        kin = robot.kinematics(q)
        idx = np.arange(robot.n_capsules)
        s = rng.uniform(0, 1, robot.n_capsules)
        # points fixed on the links: a fraction s along each capsule
        pts = kin.seg_a_m + s[:, None] * (kin.seg_b_m - kin.seg_a_m)
        jac = kin.point_jacobian(idx, pts)
        h = 1e-6
        fd = np.zeros_like(jac)
        for j in range(robot.n_joints):
            dq = np.zeros(robot.n_joints)
            dq[j] = h
            kp, km = robot.kinematics(q + dq), robot.kinematics(q - dq)
            pp = kp.seg_a_m + s[:, None] * (kp.seg_b_m - kp.seg_a_m)
            pm = km.seg_a_m + s[:, None] * (km.seg_b_m - km.seg_a_m)
            fd[:, :, j] = (pp - pm) / (2 * h)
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
    with pytest.raises(ConfigError, match="task plane"):
        robot.check_planar(np.array([0.3]))


def test_link_without_collision_cylinder_is_rejected(tmp_path) -> None:
    urdf = tmp_path / "bare.urdf"
    urdf.write_text("""<robot name="t"><link name="world"/><link name="l1"/>
 <joint name="j1" type="revolute"><parent link="world"/><child link="l1"/>
 <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>""")
    with pytest.raises(ConfigError) as err:
        RobotModel(urdf, ["l1"])
    assert err.value.field == "contacts.links.0"
