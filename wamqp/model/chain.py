"""The robot's kinematic chain as CasADi expressions in ``q``.

:func:`symbolic_chain` walks Pinocchio's model (revolute and prismatic joints about a
principal axis) and gives every joint's world placement and motion axis symbolically;
:func:`capsule_segments` the contact links' capsule axes (end points [m]);
:func:`point_jacobian` the world-frame Jacobian ``∂p/∂q`` (3×n, [m/rad]) of a point
on a link. Checked against Pinocchio's own kinematics in ``tests/test_compiled.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from wamqp.exceptions import CompileError
from wamqp.model.robot import RobotModel


def _rodrigues(axis: np.ndarray, angle: ca.SX) -> ca.SX:
    """Rotation about a unit ``axis`` by ``angle`` (3×3 SX)."""
    a = axis / np.linalg.norm(axis)
    K = ca.SX(np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]))
    return ca.SX.eye(3) + ca.sin(angle) * K + (1.0 - ca.cos(angle)) * (K @ K)


_REVOLUTE = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0),
             "JointModelRZ": (0.0, 0.0, 1.0)}


_PRISMATIC = {"JointModelPX": (1.0, 0.0, 0.0), "JointModelPY": (0.0, 1.0, 0.0),
              "JointModelPZ": (0.0, 0.0, 1.0)}


@dataclass
class SymbolicChain:
    """World placements and motion axes of every joint, symbolic in ``q``."""

    rotation: list[ca.SX]  # per joint id: 3×3
    translation: list[ca.SX]  # per joint id: 3×1
    axis_world: list[ca.SX]  # per joint id: 3×1 (unit)
    revolute: list[bool]
    idx_q: list[int]


def symbolic_chain(robot: RobotModel, q: ca.SX) -> SymbolicChain:
    """Forward kinematics of the Pinocchio model as CasADi expressions.

    ``oMi[j] = oMi[parent(j)] · jointPlacements[j] · exp(axis_j q_j)``; raises
    :class:`CompileError` for joints other than 1-DOF revolute/prismatic
    (``pinocchio.casadi`` is not in the wheel, so the chain is built here).
    """
    model = robot.model
    rot: list[ca.SX] = [ca.SX.eye(3)]
    trans: list[ca.SX] = [ca.SX.zeros(3, 1)]
    axes: list[ca.SX] = [ca.SX.zeros(3, 1)]
    revolute: list[bool] = [False]
    idx: list[int] = [-1]
    for j in range(1, model.njoints):
        joint = model.joints[j]
        name = joint.shortname()
        if joint.nq != 1 or joint.nv != 1:
            raise CompileError(f"joint {model.names[j]!r} ({name}) is not 1-DOF")
        if name in _REVOLUTE or name == "JointModelRevoluteUnaligned":
            is_rev = True
        elif name in _PRISMATIC or name == "JointModelPrismaticUnaligned":
            is_rev = False
        else:
            raise CompileError(f"joint {model.names[j]!r} has unsupported type {name}")
        table = _REVOLUTE if is_rev else _PRISMATIC
        axis = np.array(table[name]) if name in table else np.asarray(
            joint.extract().axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        p = int(model.parents[j])
        place = model.jointPlacements[j]
        R_pj = rot[p] @ ca.SX(np.asarray(place.rotation))
        t_pj = trans[p] + rot[p] @ ca.SX(np.asarray(place.translation))
        qj = q[joint.idx_q]
        if is_rev:
            R_j, t_j = R_pj @ _rodrigues(axis, qj), t_pj
        else:
            R_j, t_j = R_pj, t_pj + (R_pj @ ca.SX(axis)) * qj
        rot.append(R_j)
        trans.append(t_j)
        axes.append(R_pj @ ca.SX(axis))
        revolute.append(is_rev)
        idx.append(int(joint.idx_v))
    return SymbolicChain(rot, trans, axes, revolute, idx)


def capsule_segments(robot: RobotModel, chain: SymbolicChain) -> list[tuple[ca.SX, ca.SX]]:
    """World endpoints (3×1 each) of every candidate capsule."""
    out = []
    for cap in robot.capsules:
        R, t = chain.rotation[cap.joint_id], chain.translation[cap.joint_id]
        out.append((t + R @ ca.SX(cap.p0_local_m), t + R @ ca.SX(cap.p1_local_m)))
    return out


def point_jacobian(robot: RobotModel, chain: SymbolicChain, capsule_index: int,
                   point: ca.SX) -> ca.SX:
    """Translational Jacobian (d×n) of a world point (d×1, d = 2 in the task plane or 3)
    rigidly attached to a capsule."""
    model = robot.model
    n = robot.n_joints
    jid = robot.capsules[capsule_index].joint_id
    d = point.numel()
    c3 = point if d == 3 else ca.vertcat(point[0], point[1], 0.0)
    cols: list[ca.SX] = [ca.SX.zeros(d, 1) for _ in range(n)]
    for sj in model.supports[jid]:
        sj = int(sj)
        if sj == 0:
            continue
        w = chain.axis_world[sj]
        v = ca.cross(w, c3 - chain.translation[sj]) if chain.revolute[sj] else w
        cols[chain.idx_q[sj]] = v[0:d]
    return ca.horzcat(*cols)
