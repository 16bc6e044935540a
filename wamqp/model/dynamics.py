"""The arms' rigid-body torque in the tick graph: ``τ = M(q) q̈ + c(q, q̇) + g(q)``.

:func:`inertial_torque` is a recursive Newton–Euler pass over the symbolic chain
(:mod:`wamqp.model.chain`), link inertias from the URDF [kg, kg·m²], torques [N·m];
:func:`contact_torque_function` is the graph stage that removes it from the measured
efforts, so that ``τ_contact = τ_measured − τ_rigid`` feeds the force estimate from
efforts. Tested against ``pin.rnea``/``pin.crba`` (``tests/test_dynamics.py``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wamqp.model.chain import SymbolicChain, symbolic_chain
from wamqp.model.linalg import TINY
from wamqp.model.robot import RobotModel
from wamqp.parameters import Layout


def inertial_torque(robot: RobotModel, chain: SymbolicChain, dq: ca.SX, ddq: ca.SX) -> ca.SX:
    """``M(q) q̈ + c(q, q̇) + g(q)`` [N·m] (n×1): recursive Newton–Euler on the chain, in
    the world frame, with the Pinocchio model's inertias, gravity and armature as
    constants (what ``pin.rnea`` computes; tests/test_dynamics.py).

    Forward, from the base (``ω₀ = α₀ = 0``, origin acceleration ``a₀ = −g``): joint
    ``j`` with parent ``p``, world axis ``s``, origin ``o_j`` and ``r = o_j − o_p`` has
    ``a_j = a_p + α_p × r + ω_p × (ω_p × r)``; revolute ``ω_j = ω_p + s q̇_j``,
    ``α_j = α_p + s q̈_j + (ω_p × s) q̇_j``; prismatic ``ω_j = ω_p``, ``α_j = α_p``,
    ``a_j += s q̈_j + 2 (ω_p × s) q̇_j``. Body ``j`` (mass ``m``, centre ``c = R_j l``
    from ``o_j``, inertia ``I = R_j Ī R_jᵀ`` about it): ``f = m (a_j + α_j × c + ω_j ×
    (ω_j × c))``, ``n = I α_j + ω_j × I ω_j``. Backward, from the tips: the force ``F_j``
    and moment ``N_j`` about ``o_j`` of the subtree, ``F_p += F_j``, ``N_p += N_j +
    (o_j − o_p) × F_j``; ``τ_j = sᵀ N_j`` (revolute) or ``sᵀ F_j`` (prismatic), plus the
    armature's ``I_a q̈_j``.
    """
    model = robot.model
    nj = model.njoints
    zero = ca.SX.zeros(3, 1)
    omega, alpha = [zero] * nj, [zero] * nj
    acc = [ca.SX(-np.asarray(model.gravity.linear, dtype=float))] + [zero] * (nj - 1)
    force, moment = [zero] * nj, [zero] * nj
    for j in range(1, nj):
        p, iv, s = int(model.parents[j]), chain.idx_q[j], chain.axis_world[j]
        r = chain.translation[j] - chain.translation[p]
        w_p, al_p = omega[p], alpha[p]
        a = acc[p] + ca.cross(al_p, r) + ca.cross(w_p, ca.cross(w_p, r))
        ws = ca.cross(w_p, s)
        if chain.revolute[j]:
            omega[j], alpha[j] = w_p + s * dq[iv], al_p + s * ddq[iv] + ws * dq[iv]
        else:
            omega[j], alpha[j] = w_p, al_p
            a = a + s * ddq[iv] + 2.0 * ws * dq[iv]
        acc[j] = a
        body = model.inertias[j]
        if body.mass == 0.0 and not np.any(body.inertia):
            continue
        R = chain.rotation[j]
        c = R @ ca.SX(np.asarray(body.lever, dtype=float))
        w, al = omega[j], alpha[j]
        f = body.mass * (a + ca.cross(al, c) + ca.cross(w, ca.cross(w, c)))
        inertia = ca.SX(np.asarray(body.inertia, dtype=float))
        Iw = R @ (inertia @ (R.T @ w))
        force[j] = f
        moment[j] = R @ (inertia @ (R.T @ al)) + ca.cross(w, Iw) + ca.cross(c, f)
    tau: list[ca.SX] = [ca.SX(0.0)] * robot.n_joints
    armature = np.asarray(model.armature, dtype=float)
    for j in range(nj - 1, 0, -1):
        p, iv, s = int(model.parents[j]), chain.idx_q[j], chain.axis_world[j]
        tau[iv] = (ca.dot(s, moment[j]) if chain.revolute[j] else ca.dot(s, force[j])) \
            + float(armature[iv]) * ddq[iv]
        if p > 0:
            force[p] = force[p] + force[j]
            r = chain.translation[j] - chain.translation[p]
            moment[p] = moment[p] + moment[j] + ca.cross(r, force[j])
    return ca.vertcat(*tau)


def inertial_torque_function(robot: RobotModel) -> ca.Function:
    """:func:`inertial_torque` as a ``ca.Function`` of one flat vector ``(q, q̇, q̈)``
    (3n) → ``τ`` (n), for :func:`wamqp.model.symbolic.evaluate` (offline users:
    :class:`wamqp.model.effort.ArmDynamics`)."""
    n = robot.n_joints
    x = ca.SX.sym("x", 3 * n)
    tau = inertial_torque(robot, symbolic_chain(robot, x[:n]), x[n:2 * n], x[2 * n:])
    return ca.Function("wamqp_inertial_torque", [x], [ca.densify(tau)], ["x"], ["tau"])


def contact_torque_function(robot: RobotModel, chain: SymbolicChain, q: ca.SX, P: ca.SX,
                            playout: Layout) -> ca.Function:
    """The ``contact_torque`` stage: the efforts less the arms' inertial torque.

    ``(q, dq, has_dq, dq_prev, has_dq_prev, dt, effort, params) → torque``: ``τ − M(q)
    q̈ − c(q, q̇) − g(q)`` (:func:`inertial_torque`), ``q̈ = (q̇ − q̇_prev) / dt`` the
    backward difference over the measured tick ``dt`` [s] (zero without a previous
    ``q̇``); the efforts unchanged without a measured ``q̇``, with
    ``params.effort_inertia = 0`` (``controller.effort_inertia``), or where the result is
    not finite. A servo's effort is the whole torque it applies; the quasi-static
    estimate of the ``forces`` stage would read the arms' own dynamics as contact force
    (docs/method.md, Robustness).
    """
    n = robot.n_joints
    sym = ca.SX.sym
    dq, dq_prev, effort = sym("dq", n), sym("dq_prev", n), sym("effort", n)
    has_dq, has_prev, dt = sym("has_dq"), sym("has_dq_prev"), sym("dt")
    prev = ca.if_else(has_prev > 0.5, dq_prev, dq)
    ddq = (dq - prev) / ca.fmax(dt, TINY)
    torque = effort - inertial_torque(robot, chain, dq, ddq)
    on = (has_dq > 0.5) * (P[playout.slices["effort_inertia"]] > 0.5) \
        * (ca.fabs(ca.sum1(torque)) < np.inf)
    return ca.Function(
        "wamqp_contact_torque", [q, dq, has_dq, dq_prev, has_prev, dt, effort, P],
        [ca.if_else(on, torque, effort)],
        ["q", "dq", "has_dq", "dq_prev", "has_dq_prev", "dt", "effort", "params"],
        ["torque"])
