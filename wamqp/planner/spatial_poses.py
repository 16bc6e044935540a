"""Object poses in SE(3) for the spatial planner: metric, interpolation, sampling.

A pose is ``[x, y, z, qx, qy, qz, qw]`` (position [m], unit quaternion; the spatial
``object_pose`` convention). The planner's metric is

    d(a, b) = √(‖p_a − p_b‖² + (w ℓ ∠(R_a, R_b))²)      [m]

with ``∠ = ‖log(R_aᵀ R_b)‖`` the rotation angle [rad] and ``ℓ`` the object's
characteristic length (:attr:`wamqp.model.primitives.Primitive.characteristic_length_m`,
the one the controller's pose weight uses), ``w`` the planner's ``theta_weight``.
Interpolation is linear in position and geodesic in rotation
(``R_a exp(s log(R_aᵀ R_b))``, i.e. slerp). Samples: position uniform in a box,
rotation the slerp between start and goal at a uniform fraction, turned by a rotation
vector uniform in the ball of radius ``margin_rad`` — a fixed number of draws per
sample, so the random stream does not depend on edge outcomes.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def rotation_of(pose: np.ndarray) -> np.ndarray:
    """Rotation matrix of a pose (quaternion normalised)."""
    qx, qy, qz, qw = np.asarray(pose, dtype=float)[3:7]
    return pin.Quaternion(qw, qx, qy, qz).normalized().toRotationMatrix()


def pose_of(position_m: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``[x, y, z, qx, qy, qz, qw]`` from a position and a rotation matrix."""
    return np.concatenate([np.asarray(position_m, dtype=float),
                           pin.Quaternion(np.asarray(rotation, dtype=float)).coeffs()])


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation between two poses' orientations [rad] (in [0, π])."""
    return float(np.linalg.norm(pin.log3(rotation_of(a).T @ rotation_of(b))))


def spatial_pose_distance(a: np.ndarray, b: np.ndarray, length_m: float,
                          weight: float) -> float:
    """The planner's SE(3) metric (module docstring) [m]."""
    dp = np.asarray(a, dtype=float)[:3] - np.asarray(b, dtype=float)[:3]
    return float(np.sqrt(dp @ dp + (weight * length_m * rotation_angle(a, b)) ** 2))


def interpolate(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    """Pose ``s`` of the way from ``a`` to ``b`` (linear position, geodesic rotation)."""
    pa, pb = np.asarray(a, dtype=float)[:3], np.asarray(b, dtype=float)[:3]
    Ra = rotation_of(a)
    R = Ra @ pin.exp3(s * pin.log3(Ra.T @ rotation_of(b)))
    return pose_of(pa + s * (pb - pa), R)


def sample_pose(rng: np.random.Generator, start: np.ndarray, goal: np.ndarray, *,
                margin_m: float, margin_rad: float) -> np.ndarray:
    """A pose in the box spanned by ``start`` and ``goal`` ± ``margin_m`` with the
    rotation of the start–goal slerp at a uniform fraction turned by at most
    ``margin_rad`` (uniform in the ball of rotation vectors); 8 draws, always."""
    s0, g0 = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    lo = np.minimum(s0[:3], g0[:3]) - margin_m
    hi = np.maximum(s0[:3], g0[:3]) + margin_m
    position = rng.uniform(lo, hi)
    frac = rng.uniform()
    direction = rng.standard_normal(3)
    radius = margin_rad * rng.uniform() ** (1.0 / 3.0)
    omega = radius * direction / max(float(np.linalg.norm(direction)), 1e-12)
    R = pin.exp3(omega) @ rotation_of(interpolate(s0, g0, frac))
    return pose_of(position, R)
