"""Object poses in the tick graph: SE(2) ``(x, y, θ)`` and SE(3) ``(x, y, z, qx, qy, qz, qw)``.

The goal error ``e_o`` (planar: angle wrapped to (−π, π]; spatial: position difference
and the rotation vector ``log(R R_gᵀ)^∨`` [rad]), the pose after a twist increment
(world-frame rotation, unit quaternion renormalised), and the quaternion's rotation
matrix, as CasADi expressions; the numpy twins used for analysis are
:mod:`wamqp.model.spatial_maps`'s ``pose_error`` and ``integrate_pose``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

_WRAP: list[ca.Function] = []


def wrap_angle_function() -> ca.Function:
    """``wrap(x) = π − mod(π − x, 2π)`` ∈ (−π, π] as a scalar ``ca.Function``."""
    if not _WRAP:
        x = ca.SX.sym("x")
        _WRAP.append(ca.Function("wamqp_wrap_angle", [x], [_wrap_angle(x)]))
    return _WRAP[0]


def _wrap_angle(x: ca.SX) -> ca.SX:
    """``π − mod(π − x, 2π)`` with numpy's ``mod`` (result in (−π, π])."""
    m = ca.fmod(np.pi - x, 2.0 * np.pi)
    m = ca.if_else(m < 0.0, m + 2.0 * np.pi, m)
    return np.pi - m


def _log3(R: ca.SX) -> ca.SX:
    """Rotation vector ``log(R)^∨`` (3×1) of a rotation matrix (as ``pinocchio.log3``;
    the small-angle branch uses ``θ/sin θ ≈ 1 + θ²/6``; not meant for ``θ`` near π)."""
    c = ca.fmin(ca.fmax(0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0), -1.0), 1.0)
    theta = ca.acos(c)
    v = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    small = theta < 1e-4
    factor = ca.if_else(small, 1.0 + theta * theta / 6.0,
                        theta / ca.if_else(small, 1.0, ca.sin(theta)))
    return factor * v


def pose_error_expression(pose: ca.SX, pose_goal: ca.SX) -> ca.SX:
    """``e_o``: planar ``(Δx, Δy, wrap Δθ)`` for 3-entry poses; spatial
    ``(p − p_g, log(R R_gᵀ)^∨)`` for ``(x, y, z, qx, qy, qz, qw)`` poses (as
    :func:`wamqp.model.spatial_maps.pose_error`)."""
    if pose.numel() == 3:
        e_raw = pose - pose_goal
        return ca.vertcat(e_raw[0], e_raw[1], _wrap_angle(e_raw[2]))
    R, R_g = quaternion_rotation(pose[3:7]), quaternion_rotation(pose_goal[3:7])
    return ca.vertcat(pose[0:3] - pose_goal[0:3], _log3(R @ R_g.T))


def integrate_pose_expression(pose: ca.SX, increment: ca.SX) -> ca.SX:
    """The pose after a twist increment: planar ``x + Δx``; spatial ``p + Δp`` and the
    quaternion of ``exp(Δθ) R`` (world-frame rotation increment, as
    :func:`wamqp.model.spatial_maps.integrate_pose`), ``(qx, qy, qz, qw)`` order."""
    if pose.numel() == 3:
        return pose + increment
    dth = increment[3:6]
    angle = ca.norm_2(dth)
    small = angle < 1e-9
    half_sinc = ca.if_else(small, 0.5 - angle * angle / 48.0,
                           ca.sin(0.5 * angle) / ca.if_else(small, 1.0, angle))
    dv, dw = half_sinc * dth, ca.cos(0.5 * angle)  # the increment's quaternion
    v, w = pose[3:6], pose[6]
    qv = dw * v + w * dv + ca.cross(dv, v)
    qw = dw * w - ca.dot(dv, v)
    quat = ca.vertcat(qv, qw)
    return ca.vertcat(pose[0:3] + increment[0:3], quat / ca.norm_2(quat))


def quaternion_rotation(quat: ca.SX) -> ca.SX:
    """Rotation matrix of a quaternion ``(qx, qy, qz, qw)`` (normalised here)."""
    x, y, z, w = (quat[i] / ca.norm_2(quat) for i in range(4))
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))
