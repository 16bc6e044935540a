"""The part of the measured joint efforts that the contacts take: efforts minus the
arms' own inertial torque, for offline users (:mod:`wamqp.experiments.identify`).

A servo's published effort ``τ`` [N·m] is the whole torque it applies; the arm's
dynamics take ``M(q) q̈ + c(q, q̇) + g(q)`` of it and the contacts the rest,

    Jᵀ f = τ − M(q) q̈ − c(q, q̇) − g(q),

(``g`` is zero in the plane: the task plane is horizontal). The quasi-static estimate
``[Jᵀ; G] f = [τ; −w_ext]`` reads the inertial part as contact force; on stock MuJoCo
the stiff contacts keep the arms vibrating and the residual reaches 0.5 N·m on a base
joint, several newtons at a link (docs/method.md, Robustness). Without a measured
``q̈``, the acceleration is the backward difference of two measured velocities,
``q̈ ≈ (q̇_k − q̇_{k−1}) / dt`` (the mean over the tick, which an instantaneous
effort does not exactly pair with).

The formulas are the tick graph's (:func:`wamqp.model.dynamics.inertial_torque`, the
``contact_torque`` stage), evaluated here by CasADi; the controller's tick runs them
inside its one native call.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wamqp.model.chain import symbolic_chain
from wamqp.model.dynamics import contact_torque_function, inertial_torque_function
from wamqp.model.robot import RobotModel
from wamqp.model.symbolic import evaluate
from wamqp.parameters import parameter_layout


class ArmDynamics:
    """The arms' rigid-body dynamics as the tick graph computes them."""

    def __init__(self, robot: RobotModel) -> None:
        n = robot.n_joints
        self._inertial = inertial_torque_function(robot)
        layout = parameter_layout(n, robot.dimension)
        q, params = ca.SX.sym("q", n), ca.SX.sym("params", layout.size)
        self._contact = contact_torque_function(robot, symbolic_chain(robot, q), q, params,
                                                layout)
        self._params = np.zeros(layout.size)
        self._params[layout.slices["effort_inertia"]] = 1.0

    def inertial_torque_nm(self, q_rad: np.ndarray, dq_rad_s: np.ndarray,
                           ddq_rad_s2: np.ndarray) -> np.ndarray:
        """``M(q) q̈ + c(q, q̇) + g(q)`` [N·m] by recursive Newton–Euler (gravity is
        Pinocchio's default, along −z: no torque on the joints of a planar scene, which
        move in x–y, checked at load)."""
        return evaluate(self._inertial, np.concatenate(
            [np.asarray(x, dtype=float).ravel() for x in (q_rad, dq_rad_s, ddq_rad_s2)]))

    def contact_torque_nm(self, *, q_rad: np.ndarray, dq_rad_s: np.ndarray,
                          dq_prev_rad_s: np.ndarray, dt_s: float,
                          effort_nm: np.ndarray) -> np.ndarray:
        """``τ − M(q) q̈ − c(q, q̇) − g(q)`` with ``q̈`` the backward difference over
        ``dt_s`` [s] (module docstring): the torque the contact forces balance, ``Jᵀ f``
        (the efforts as they are where that is not finite)."""
        out = self._contact(q_rad, dq_rad_s, 1.0, dq_prev_rad_s, 1.0, dt_s, effort_nm,
                            self._params)
        return np.asarray(out, dtype=float).ravel()
