"""Goal error and the control-Lyapunov function.

``V = ½ e_qᵀ W_q e_q + ½ e_oᵀ P e_o`` with ``e_q = q − q_g`` [rad] and
``e_o = x_o − x_g`` (angle wrapped to (−π, π]), ``P = w_o diag(1, 1, R²)`` so that
metres and radians of the disc's rim weigh alike. A goal without a joint target has
``W_q = 0``; one without an object target has ``P = 0``.

Since ``ė_o = M q̇``, the gradient of V in joint-velocity space is
``a = W_q e_q + Mᵀ P e_o`` and ``V̇ = aᵀ q̇``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap to (−π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(angle_rad), 2.0 * np.pi)


@dataclass(frozen=True)
class GoalWeights:
    """``W_q`` (n, n) and ``P`` (3, 3) of a goal; zero blocks for absent targets."""

    W_q: np.ndarray
    P: np.ndarray

    @classmethod
    def for_goal(cls, n_joints: int, has_q: bool, has_object: bool,
                 object_weight: float, disc_radius_m: float) -> GoalWeights:
        W_q = np.eye(n_joints) if has_q else np.zeros((n_joints, n_joints))
        P = (object_weight * np.diag([1.0, 1.0, disc_radius_m**2]) if has_object
             else np.zeros((3, 3)))
        return cls(W_q, P)


def goal_errors(q_rad: np.ndarray, object_pose: np.ndarray, q_goal: np.ndarray | None,
                pose_goal: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``(e_q, e_o)``; zeros for an absent target."""
    e_q = q_rad - q_goal if q_goal is not None else np.zeros_like(q_rad)
    if pose_goal is None:
        return e_q, np.zeros(3)
    e_o = object_pose - pose_goal
    e_o[2] = wrap_angle(e_o[2])
    return e_q, e_o


def lyapunov(e_q: np.ndarray, e_o: np.ndarray, weights: GoalWeights) -> float:
    """``V`` (dimensionless weights × rad² / m²)."""
    return 0.5 * float(e_q @ weights.W_q @ e_q + e_o @ weights.P @ e_o)


def lyapunov_gradient(e_q: np.ndarray, e_o: np.ndarray, M: np.ndarray,
                      weights: GoalWeights) -> np.ndarray:
    """``a = W_q e_q + Mᵀ P e_o`` (n,): ``V̇ = aᵀ q̇``."""
    return weights.W_q @ e_q + M.T @ (weights.P @ e_o)
