"""wamqp.model.pose (the tick graph's object poses) against Pinocchio's SE(3) maps."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from wamqp.model.pose import (
    integrate_pose_expression,
    pose_error_expression,
    quaternion_rotation,
    wrap_angle_function,
)


def _pose(rng: np.random.Generator) -> np.ndarray:
    quat = rng.normal(size=4)
    return np.concatenate([rng.normal(size=3), quat / np.linalg.norm(quat)])  # qx qy qz qw


def _rotation(pose: np.ndarray) -> np.ndarray:
    return pin.Quaternion(pose[6], *pose[3:6]).toRotationMatrix()  # (w, x, y, z)


def test_quaternion_rotation_is_pinocchios() -> None:
    rng = np.random.default_rng(0)
    quat = ca.SX.sym("q", 4)
    f = ca.Function("R", [quat], [quaternion_rotation(quat)])
    for _ in range(5):
        pose = _pose(rng)
        np.testing.assert_allclose(np.asarray(f(pose[3:])), _rotation(pose), atol=1e-12)
        # unnormalised input is normalised first
        np.testing.assert_allclose(np.asarray(f(3.0 * pose[3:])), _rotation(pose), atol=1e-12)


def test_spatial_pose_error_is_position_and_log3() -> None:
    rng = np.random.default_rng(1)
    a, b = ca.SX.sym("a", 7), ca.SX.sym("b", 7)
    f = ca.Function("e", [a, b], [pose_error_expression(a, b)])
    for _ in range(5):
        pose, goal = _pose(rng), _pose(rng)
        expected = np.concatenate([pose[:3] - goal[:3],
                                   pin.log3(_rotation(pose) @ _rotation(goal).T)])
        np.testing.assert_allclose(np.asarray(f(pose, goal)).ravel(), expected, atol=1e-9)
    assert np.asarray(f(pose, pose)).ravel() == pytest.approx(np.zeros(6), abs=1e-7)


def test_integrate_spatial_pose_is_the_world_frame_exponential() -> None:
    rng = np.random.default_rng(2)
    pose_sym, inc = ca.SX.sym("p", 7), ca.SX.sym("d", 6)
    f = ca.Function("i", [pose_sym, inc], [integrate_pose_expression(pose_sym, inc)])
    for scale in (1e-12, 1e-3, 0.5):
        pose, twist = _pose(rng), scale * rng.normal(size=6)
        out = np.asarray(f(pose, twist)).ravel()
        np.testing.assert_allclose(out[:3], pose[:3] + twist[:3], atol=1e-12)
        np.testing.assert_allclose(_rotation(out), pin.exp3(twist[3:]) @ _rotation(pose),
                                   atol=1e-10)
        assert np.linalg.norm(out[3:]) == pytest.approx(1.0, abs=1e-12)


def test_planar_pose_error_wraps_the_angle() -> None:
    a, b = ca.SX.sym("a", 3), ca.SX.sym("b", 3)
    f = ca.Function("e", [a, b], [pose_error_expression(a, b)])
    e = np.asarray(f([0.1, 0.2, 3.0], [0.0, 0.0, -3.0])).ravel()
    np.testing.assert_allclose(e, [0.1, 0.2, 6.0 - 2 * np.pi], atol=1e-12)
    wrap = wrap_angle_function()
    assert float(wrap(np.pi)) == pytest.approx(np.pi)
    assert float(wrap(-np.pi)) == pytest.approx(np.pi)  # (−π, π]
