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

from wamqp.field.graph import lyapunov_function
from wamqp.model.pose import wrap_angle_function


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap to (−π, π] (elementwise; :func:`wamqp.model.pose.wrap_angle_function`)."""
    x = np.asarray(angle_rad, dtype=float)
    flat = x.reshape(1, -1)
    out = np.asarray(wrap_angle_function().map(max(flat.shape[1], 1))(flat), dtype=float)
    return out.reshape(x.shape) if x.ndim else float(out.ravel()[0])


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
    q = np.asarray(q_rad, dtype=float)
    out = _evaluate(q, np.asarray(object_pose, dtype=float), q_goal, pose_goal,
                    np.zeros(q.size), np.zeros(3), np.zeros((3, q.size)))
    return out["e_q"], out["e_o"]


def lyapunov(e_q: np.ndarray, e_o: np.ndarray, weights: GoalWeights) -> float:
    """``V`` (dimensionless weights × rad² / m²); diagonal weights, as
    :meth:`GoalWeights.for_goal` makes them."""
    n = np.size(e_q)
    return float(_from_errors(e_q, e_o, np.zeros((3, n)), weights)["V"][0])


def lyapunov_gradient(e_q: np.ndarray, e_o: np.ndarray, M: np.ndarray,
                      weights: GoalWeights) -> np.ndarray:
    """``a = W_q e_q + Mᵀ P e_o`` (n,): ``V̇ = aᵀ q̇``."""
    return _from_errors(e_q, e_o, M, weights)["a"]


def _from_errors(e_q: np.ndarray, e_o: np.ndarray, M: np.ndarray,
                 weights: GoalWeights) -> dict[str, np.ndarray]:
    """The graph's V and a at given errors (errors as "state", zero goals; the angle
    error is already wrapped, and wrapping is idempotent)."""
    e_q = np.asarray(e_q, dtype=float)
    return _evaluate(e_q, np.asarray(e_o, dtype=float), np.zeros(e_q.size), np.zeros(3),
                     np.diag(weights.W_q), np.diag(weights.P), np.asarray(M, dtype=float))


def _evaluate(q: np.ndarray, pose: np.ndarray, q_goal: np.ndarray | None,
              pose_goal: np.ndarray | None, wq: np.ndarray, p: np.ndarray,
              M: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`wamqp.field.graph.lyapunov_function` on numpy values."""
    f = lyapunov_function(q.size)
    res = f(q=q, pose=pose, q_goal=np.zeros(q.size) if q_goal is None else q_goal,
            pose_goal=np.zeros(3) if pose_goal is None else pose_goal,
            has_q=float(q_goal is not None), has_o=float(pose_goal is not None),
            wq=wq, p=p, M=M)
    return {key: np.asarray(value, dtype=float).ravel() for key, value in res.items()}
