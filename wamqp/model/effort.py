"""The part of the measured joint efforts that the contacts take: efforts minus the
arms' own inertial torque.

A servo's published effort ``τ`` [N·m] is the whole torque it applies; the arm's
dynamics take ``M(q) q̈ + c(q, q̇)`` of it and the contacts the rest,

    Jᵀ f = τ − M(q) q̈ − c(q, q̇),

(gravity off: the task plane is horizontal). The quasi-static estimate
``[Jᵀ; G] f = [τ; −w_ext]`` reads the inertial part as contact force; on stock MuJoCo
the stiff contacts keep the arms vibrating and the residual reaches 0.5 N·m on a base
joint, several newtons at a link (docs/method.md, Robustness). Without a measured
``q̈``, the acceleration is the backward difference of two measured velocities,
``q̈ ≈ (q̇_k − q̇_{k−1}) / dt`` (the mean over the tick, which an instantaneous
effort does not exactly pair with).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wamqp.model.robot import RobotModel


class ArmDynamics:
    """The arms' rigid-body dynamics (its own Pinocchio data: safe beside the robot's
    kinematics)."""

    def __init__(self, robot: RobotModel) -> None:
        self.model = robot.model
        self.data = robot.model.createData()

    def inertial_torque_nm(self, q_rad: np.ndarray, dq_rad_s: np.ndarray,
                           ddq_rad_s2: np.ndarray) -> np.ndarray:
        """``M(q) q̈ + c(q, q̇)`` [N·m] by recursive Newton–Euler. Gravity is
        Pinocchio's default, along −z: the joints of a planar scene move in x–y (checked
        at load), so it exerts no torque on them."""
        # rnea returns a fresh array (not a view of data.tau): no copy needed
        return pin.rnea(self.model, self.data, np.asarray(q_rad, float),
                        np.asarray(dq_rad_s, float), np.asarray(ddq_rad_s2, float))

    def contact_torque_nm(self, *, q_rad: np.ndarray, dq_rad_s: np.ndarray,
                          dq_prev_rad_s: np.ndarray, dt_s: float,
                          effort_nm: np.ndarray) -> np.ndarray:
        """``τ − M(q) q̈ − c(q, q̇)`` with ``q̈`` the backward difference over ``dt_s``
        [s] (module docstring): the torque the contact forces balance, ``Jᵀ f``."""
        ddq = (np.asarray(dq_rad_s, float) - dq_prev_rad_s) / dt_s
        return effort_nm - self.inertial_torque_nm(q_rad, dq_rad_s, ddq)
