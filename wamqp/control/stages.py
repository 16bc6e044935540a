"""The tick's math, written once, as CasADi expressions: contacts → maps → field → QP.

Every formula of the per-tick pipeline lives here, as named ``ca.Function`` stages
that a reader (and a test) can call one by one, and that :func:`build_tick` composes
into the one function a tick evaluates — generated as C (:mod:`wamqp.control.native`)
or evaluated by CasADi itself where no compiler exists. Shapes are fixed: all ``k``
candidate contacts are present, an inactive one is a 0/1 mask ``m_i`` on its rows
(zero rows of ``G``, ``J``, ``K``, neutral QP rows), so no branch depends on data.

Every stage also takes ``params``, the scene's numbers (stiffnesses, friction, dt,
window, weights, gains, limits; :func:`parameter_layout`), so the graph — and its C —
depends only on the robot and the field: another scene of the same robot needs no
new build.

Stages (``k`` candidates, ``n`` joints, per-contact pairs stacked ``(·_n, ·_t)``):

``contacts(q, pose, prev_active)``
    capsule–disc geometry (:func:`wamqp.model.symbolic.capsule_disc`, which
    :mod:`wamqp.model.contacts` evaluates): penetration ``δ = R + r − dist``,
    normal ``n`` (link → object), tangent ``t = rot90(n)``, link witness point
    ``c = s* + r n``, object lever ``−R n``; activation with hysteresis
    ``m = [δ > 0] ∨ (m_prev ∧ [δ > −h])``.
``prior_forces(measured, has_measured, penetration, active)``
    the forces that decide sliding: measured, else the compliance model
    ``(k_n max(δ, 0), 0)``; ``sliding = m [f_n > 0] [|f_t| ≥ 0.999 μ f_n]``,
    ``μ̃ = μ sign f_t``.
``maps(q, geometry, active, sliding, mu_sign)``
    (:mod:`wamqp.model.grasp`) ``G``, ``J``; ``K_c`` (sliding: ``[[k_n,0],[μ̃k_n,0]]``;
    the blocks of :mod:`wamqp.model.symbolic`),
    servo compliance in series ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹`` (``K⁻¹ = K_c⁻¹ +
    J K_θ⁻¹ Jᵀ`` when ``K_c`` is invertible, and finite when it is not); ``H = G K Gᵀ``,
    its 1-norm condition ``‖H‖₁ ‖adj H‖₁ / |det H|`` decided without a division
    (full rank iff ``‖H‖₁ ‖adj H‖₁ < c_max |det H|``); ``M = H⁻¹ G K J``,
    ``D = J − Gᵀ M`` (``J`` when rank is lost), ``F = K D``.
``forces(prior, has_measured, has_effort, effort, active, G, J, full_rank)``
    measured ▸ least squares of ``Jᵀ f = τ, G f = −w_ext`` (from the efforts) ▸ the
    model normal forces with least-norm tangential ones balancing the object (when
    the grasp has full rank). The least-squares solves are Tikhonov-regularised by
    ``ε = 1e−8 · mean diag(AᵀA)``: the least-norm solution to ``O(ε/σ²_min)`` (≈ 2e−6
    relative at the default grasp) while CasADi's symbolic (unpivoted) solve stays
    accurate — at 1e−10 it lost 2e−5 N on forces of 1e−9 N.
``field(q, pose, goal, M, F, K, active)``
    (:mod:`wamqp.field`) ``e_q``, ``e_o`` (angle wrapped), ``V``, ``a = W_q e_q + MᵀPe_o``,
    ``W = I + λ_f Fᵀ K_s⁻¹ F`` (``K_s`` the symmetric part), the field's ``u`` and ``ρ``
    (naive or perturbed), the at-goal flag and the distance to the goal.
``qp(q, forces, active, sliding, F, D, M, W, u, a, V)``
    the QP of :mod:`wamqp.control.qp` as dense ``H, g, C, l, u, lb, ub``.
``post(x, lb, ub, J, K, F, a, forces, squeeze)``
    clip to the box, ``χ = √(q̇ᵀ Fᵀ K_s⁻¹ F q̇ / (Jq̇)ᵀ K_s (Jq̇))`` (``squeeze = Fᵀ K_s⁻¹ F``
    from the field stage), ``aᵀq̇``, predicted forces ``f + dt F q̇``.

Spatial scenes (issue 11): the same stages configured with frames of 3 axes, twist 6
and poses ``(x, y, z, qx, qy, qz, qw)`` — :func:`contact_maps`, :func:`contact_rows`,
:func:`lyapunov_function`, :func:`field_velocity_function` and
:func:`integrate_pose_expression` take either size; :func:`spatial_contacts_function`
and :func:`spatial_maps_function` are the contacts and maps stages in 3-D, chosen by
:func:`build_stages` for a robot with ``dimension == 3`` (docs/method.md, "Spatial").

Matrices cross to numpy transposed (CasADi is column-major): a CasADi ``(c, r)``
output is the numpy ``(r, c)`` array. Units as in :mod:`wamqp.model.grasp`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.qp import INF, QPParams
from wamqp.exceptions import CompileError, ConfigError
from wamqp.field.fields import FIELDS
from wamqp.model.primitives import AXIS_SWITCH_COS, Primitive
from wamqp.model.robot import RobotModel
from wamqp.model.symbolic import (
    capsule_disc,
    capsule_primitive,
    jacobian_rows,
    normal_force,
    stiffness_block,
    wrench_column,
)

_TINY = 1e-12
#: Condition bound of ``H = G K Gᵀ`` above which the grasp counts as rank-deficient.
MAX_CONDITION = 1e8
#: κ of the perturbed field: the correction is capped at κ times the naive field's speed.
CORRECTION_CAP = 3.0
#: Relative Tikhonov weight of the force least-squares solves (see ``forces``).
LSQ_EPS = 1e-8
#: Relative Tikhonov weight of the squeeze form's ``K_s`` solve. A spatial sliding
#: contact has no stiffness along the tangent across its slip, so ``K_s`` is singular
#: there by construction; ``F`` has no row in that direction, so the form is the
#: pseudo-inverse's, and the regularisation only keeps the solve finite.
SQUEEZE_EPS = 1e-9
#: Largest constraint violation [N, rad/s, m/s] an in-graph solution may have and still
#: be used (DAQP's own primal tolerance is 1e-6; above this the bindings re-solve).
QP_FEASIBILITY_TOL = 1e-5




# -- kinematics ------------------------------------------------------------------------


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


def inertial_torque(robot: RobotModel, chain: SymbolicChain, dq: ca.SX, ddq: ca.SX) -> ca.SX:
    """``M(q) q̈ + c(q, q̇) + g(q)`` [N·m] (n×1): recursive Newton–Euler on the chain, in
    the world frame, with the Pinocchio model's inertias, gravity and armature as
    constants (what ``pin.rnea`` computes; tests/test_inertial_torque.py).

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
    ddq = (dq - prev) / ca.fmax(dt, _TINY)
    torque = effort - inertial_torque(robot, chain, dq, ddq)
    on = (has_dq > 0.5) * (P[playout.slices["effort_inertia"]] > 0.5) \
        * (ca.fabs(ca.sum1(torque)) < np.inf)
    return ca.Function(
        "wamqp_contact_torque", [q, dq, has_dq, dq_prev, has_prev, dt, effort, P],
        [ca.if_else(on, torque, effort)],
        ["q", "dq", "has_dq", "dq_prev", "has_dq_prev", "dt", "effort", "params"],
        ["torque"])


# -- small symbolic helpers -------------------------------------------------------------


def _smoothstep(x: ca.SX, low: float, high: float) -> ca.SX:
    """C¹ ramp: 0 below ``low``, 1 above ``high`` (as :func:`wamqp.field.fields.smoothstep`)."""
    s = ca.fmin(ca.fmax((x - low) / (high - low), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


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


def _pairs(mask: ca.SX, d: int = 2) -> ca.SX:
    """``(m_0, m_0, m_1, m_1, …)``: a per-contact mask on the stacked pairs (``d`` each)."""
    return ca.vec(ca.repmat(mask.T, d, 1))


#: Systems of this size and larger are solved by a call node (see :func:`_solve`).
LOOP_SOLVE_SIZE = 9
_SOLVE: dict[tuple[int, int], ca.Function] = {}


def _solve(A: ca.SX, b: ca.SX) -> ca.SX:
    """``A⁻¹ b`` for a square ``A`` (n×n) and ``b`` (n×m).

    From ``n = LOOP_SOLVE_SIZE`` on, one SX call node to an MX function solving with
    CasADi's ``qr`` linear solver (Householder QR on the dense pattern), ``never_inline``
    and cached per ``(n, m)``: its generated C is CasADi's loop code, shared by every
    solve of that shape. ``ca.solve`` on SX unrolls the elimination into O(n³)
    straight-line instructions per solve (a 12×12 system with 6 columns: ≈ 6 500), and
    the generated tick's size is what a real tick pays for, reloading it into a cold
    instruction cache (docs/performance.md, issue 9). Below that size the unrolled code
    is small and faster than the loops (and the call's copies of its arguments).
    """
    n, m = A.shape[0], b.shape[1]
    if n < LOOP_SOLVE_SIZE:
        return ca.solve(A, b)
    f = _SOLVE.get((n, m))
    if f is None:
        A_mx, b_mx = ca.MX.sym("A", n, n), ca.MX.sym("b", n, m)
        f = ca.Function(f"wamqp_solve_{n}x{m}", [A_mx, b_mx], [ca.solve(A_mx, b_mx, "qr")],
                        ["A", "b"], ["x"], {"never_inline": True})
        _SOLVE[(n, m)] = f
    return f(ca.densify(A), ca.densify(b))


def _gram(A: ca.SX) -> ca.SX:
    """``A Aᵀ`` with each entry once (``A @ A.T`` on SX builds both triangles: 2052
    against 1224 instructions for the forces stage's 9×12)."""
    rows = A.shape[0]
    G = ca.SX(rows, rows)
    for i in range(rows):
        for j in range(i, rows):
            G[i, j] = G[j, i] = ca.dot(A[i, :].T, A[j, :].T)
    return G


def _least_squares(A: ca.SX, b: ca.SX, column_mask: ca.SX) -> ca.SX:
    """Least-norm solution of ``A x ≈ b`` over the masked columns; 0 on the others.

    ``x = (AᵀA + εI)⁻¹ Aᵀ b = Aᵀ (AAᵀ + εI)⁻¹ b`` (push-through identity): the smaller
    of the two systems is solved, since the symbolic solve's code grows with its size.
    Masked-out columns of ``A`` are zero, so they add nothing to ``AAᵀ``.
    """
    rows, cols = A.shape
    scale = ca.fmax(ca.sumsqr(A) / cols, _TINY)  # trace(AᵀA) / columns
    if rows < cols:
        y = _solve(_gram(A) + LSQ_EPS * scale * ca.SX.eye(rows), b)
        return column_mask * (A.T @ y)
    reg = ca.diag(LSQ_EPS * scale * column_mask + (1.0 - column_mask))
    return column_mask * _solve(_gram(A.T) + reg, A.T @ b)


def _adjugate3(H: ca.SX) -> ca.SX:
    """Adjugate of a 3×3 matrix (``H adj H = det H · I``)."""
    rows = []
    for i in range(3):
        row = []
        for j in range(3):
            r = [x for x in range(3) if x != j]
            c = [x for x in range(3) if x != i]
            minor = H[r[0], c[0]] * H[r[1], c[1]] - H[r[0], c[1]] * H[r[1], c[0]]
            row.append(((-1) ** (i + j)) * minor)
        rows.append(ca.horzcat(*row))
    return ca.vertcat(*rows)


def _norm1(A: ca.SX) -> ca.SX:
    """Matrix 1-norm (largest absolute column sum)."""
    return ca.mmax(ca.sum1(ca.fabs(A)))


_LYAPUNOV: dict[tuple[int, int], ca.Function] = {}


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
    R, R_g = _quaternion_rotation(pose[3:7]), _quaternion_rotation(pose_goal[3:7])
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


def lyapunov_function(n: int, dimension: int = 2) -> ca.Function:
    """Goal errors, ``V`` and ``a`` of :mod:`wamqp.field.lyapunov` as one ``ca.Function``.

    ``(q, pose, q_goal, pose_goal, has_q, has_o, wq, p, M) → (e_q, e_o, V, a)`` with
    ``e_q = has_q (q − q_g)``, ``e_o = has_o (x − x_g)`` (angle wrapped to (−π, π]),
    ``V = ½ (e_qᵀ W_q e_q + e_oᵀ P e_o)``, ``a = W_q e_q + Mᵀ P e_o``; ``wq``, ``p`` the
    diagonals of ``W_q``, ``P``. The tick's ``field`` stage inlines it; the functions of
    :mod:`wamqp.field.lyapunov` evaluate it. ``dimension = 3``: poses
    ``(x, y, z, qx, qy, qz, qw)``, ``e_o`` (6) by :func:`pose_error_expression`, ``M`` 6×n.
    """
    cached = _LYAPUNOV.get((n, dimension))
    if cached is not None:
        return cached
    sym = ca.SX.sym
    size, w = (3, 3) if dimension == 2 else (7, 6)  # pose entries, twist rows
    q, pose, q_goal = sym("q", n), sym("pose", size), sym("q_goal", n)
    pose_goal = sym("pose_goal", size)
    has_q, has_o, wq, p, M = sym("has_q"), sym("has_o"), sym("wq", n), sym("p", w), sym("M", w, n)
    e_q = has_q * (q - q_goal)
    e_o = has_o * pose_error_expression(pose, pose_goal)
    V = 0.5 * (ca.dot(e_q, wq * e_q) + ca.dot(e_o, p * e_o))
    a = wq * e_q + M.T @ (p * e_o)
    f = ca.Function("wamqp_lyapunov", [q, pose, q_goal, pose_goal, has_q, has_o, wq, p, M],
                    [e_q, e_o, V, a],
                    ["q", "pose", "q_goal", "pose_goal", "has_q", "has_o", "wq", "p", "M"],
                    ["e_q", "e_o", "V", "a"])
    _LYAPUNOV[(n, dimension)] = f
    return f


_METRICS: dict[tuple[int, int], tuple[ca.Function, ca.Function]] = {}


def metric_functions(rows: int, n: int) -> tuple[ca.Function, ca.Function]:
    """``(squeeze_form, incompatibility)`` for ``rows`` stacked contact pairs, ``n`` joints.

    ``squeeze_form(F, K, mask) → Fᵀ (K_s + εI)⁻¹ F`` with ``K_s`` the symmetric part of
    ``K`` and the rows where ``mask = 0`` left out (identity on that diagonal: their ``F``
    rows are zero); ``ε = SQUEEZE_EPS · tr|K_s| / rows`` keeps the solve finite where
    ``K_s`` is singular (a spatial sliding contact: its null direction carries no ``F``);
    ``incompatibility(u, J, K, Q) → χ = √(uᵀQu / (Ju)ᵀ K_s (Ju))`` clipped to
    [0, 1], with ``Q`` the squeeze form. The tick's ``field`` and ``post`` stages inline
    them; :func:`wamqp.model.grasp.squeeze_metric` and
    :func:`~wamqp.model.grasp.incompatibility` evaluate them.
    """
    cached = _METRICS.get((rows, n))
    if cached is not None:
        return cached
    sym = ca.SX.sym
    F, K, mask = sym("F", rows, n), sym("K", rows, rows), sym("mask", rows)
    Ks = 0.5 * (K + K.T)
    eps = SQUEEZE_EPS * ca.fmax(ca.sum1(ca.fabs(ca.diag(Ks))) / rows, _TINY)
    Q = F.T @ _solve(Ks + ca.diag(1.0 - mask) + eps * ca.SX.eye(rows), F)
    form = ca.Function("wamqp_squeeze_form", [F, K, mask], [0.5 * (Q + Q.T)],
                       ["F", "K", "mask"], ["Q"])
    u, J, Qin = sym("u", n), sym("J", rows, n), sym("Q", n, n)
    ju = J @ u
    den = ca.dot(ju, Ks @ ju)
    num = ca.dot(u, Qin @ u)  # ḟᵀ K_s⁻¹ ḟ with ḟ = F u
    chi = ca.if_else(den <= 1e-300, 0.0,
                     ca.sqrt(ca.fmin(ca.fmax(num / ca.fmax(den, 1e-300), 0.0), 1.0)))
    incompat = ca.Function("wamqp_incompatibility", [u, J, K, Qin], [chi],
                           ["u", "J", "K", "Q"], ["chi"])
    _METRICS[(rows, n)] = (form, incompat)
    return form, incompat


_FIELD_VELOCITY: dict[tuple[int, int], ca.Function] = {}


def field_velocity_function(n: int, twist: int = 3) -> ca.Function:
    """The fields of :mod:`wamqp.field.fields` for ``n`` joints, as one ``ca.Function``.

    ``(a, V, M, W, gain, decay, rho_low, rho_high, pinv_damping, correction_cap) →
    (u, u0, rho, lam, correction, progress_possible)``: ``u0 = −k a`` is the naive
    field, ``u`` the perturbed one (see that module's docstring for the formulas). The
    tick's ``field`` stage inlines it; :func:`wamqp.field.fields.perturbed_field`
    evaluates it. ``twist``: rows of ``M`` (3 in the plane, 6 in 3-D).
    """
    cached = _FIELD_VELOCITY.get((n, twist))
    if cached is not None:
        return cached
    sym = ca.SX.sym
    a, V, M, W = sym("a", n), sym("V"), sym("M", twist, n), sym("W", n, n)
    gain, decay, rho_low, rho_high = sym("gain"), sym("decay"), sym("rho_low"), sym("rho_high")
    damping, cap = sym("pinv_damping"), sym("correction_cap")
    u0 = -gain * a
    Winv_Mt_a = _solve(W, ca.horzcat(M.T, a))  # one factorisation of W for both
    WinvMt, Winv_a = Winv_Mt_a[:, :twist], Winv_Mt_a[:, twist]
    P_m = _solve(M @ WinvMt + damping * ca.SX.eye(twist), WinvMt.T).T @ M  # M_W⁺ M
    u0m = P_m @ u0
    u0r = u0 - u0m
    den = ca.dot(u0, W @ u0)
    rho = ca.if_else(den <= 0.0, 0.0,
                     ca.sqrt(ca.fmax(ca.dot(u0r, W @ u0r), 0.0) / ca.fmax(den, 1e-300)))
    u_ref = u0m + (1.0 - _smoothstep(rho, rho_low, rho_high)) * u0r
    d = P_m @ Winv_a
    ad = ca.dot(a, d)
    need = ca.dot(a, u_ref) + decay * V
    scale = ca.fmax(ca.dot(a, a), 1e-300)
    d_norm = ca.norm_2(d)
    ok = ca.logic_and(ad > 1e-12 * scale, d_norm > 0.0)
    lam = ca.fmax(0.0, need / ca.if_else(ok, ad, 1.0))
    lam_max = cap * gain * ca.sqrt(scale) / ca.fmax(d_norm, 1e-300)
    # beyond λ_max, λ → λ_max²/λ: continuous at the cap, and vanishing for a hopeless demand
    lam_faded = ca.if_else(lam <= lam_max, lam, lam_max * lam_max / ca.fmax(lam, 1e-300))
    lam_out = ca.if_else(ok, lam_faded, 0.0)
    correction = -lam_out * d
    possible = ca.if_else(ok, lam <= lam_max, need <= 0.0)
    f = ca.Function(
        "wamqp_field_velocity",
        [a, V, M, W, gain, decay, rho_low, rho_high, damping, cap],
        [u_ref + correction, u0, rho, lam_out, correction, possible],
        ["a", "V", "M", "W", "gain", "decay", "rho_low", "rho_high", "pinv_damping",
         "correction_cap"],
        ["u", "u0", "rho", "lam", "correction", "progress_possible"])
    _FIELD_VELOCITY[(n, twist)] = f
    return f


def contact_maps(robot: RobotModel, chain: SymbolicChain, frames: list[list[ca.SX]],
                 link_points: list[ca.SX], levers: list[ca.SX], active: ca.SX,
                 stiffness_blocks: list[ca.SX], kth: ca.SX) -> tuple[ca.SX, ...]:
    """``G, J, K, H, M, D, F, full_rank, cond`` of masked contacts in any dimension.

    Contact *i* has the unit axes ``frames[i]`` (normal first; ``d = 2`` in the task
    plane, ``(n, t1, t2)`` in 3-D), the link witness point and object lever (d×1), the
    mask ``active[i]`` and its contact stiffness block ``K_c,i`` (d×d, already masked).
    The twist has ``w = 3`` (plane) or ``6`` rows: ``G_i`` columns ``(a, r × a)`` per
    axis ``a``, ``J_i`` rows ``aᵀ J_p``. ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹``,
    ``H = G K Gᵀ``, ``M = H⁻¹ G K J`` (0 when rank is lost), ``D = J − Gᵀ M``, ``F = K D``.
    Rank: with ``w = 3`` the 1-norm condition ``‖H‖₁ ‖adj H‖₁ / |det H|`` decided
    without a division (full rank iff ``‖H‖₁ ‖adj H‖₁ < c_max |det H|``); with ``w = 6``
    ``‖H‖₁ ‖(H + εI)⁻¹‖₁`` with ``ε = 1e−14 ‖H‖₁`` (finite for a singular ``H``, where it
    is ≈ 1e14 ≫ ``c_max``).
    """
    d = len(frames[0])
    w = 3 if d == 2 else 6
    G_cols, J_rows = [], []
    rows = d * len(frames)
    Kc = ca.SX.zeros(rows, rows)
    for i, axes in enumerate(frames):
        m_i = active[i]
        Jp = point_jacobian(robot, chain, i, link_points[i])
        G_cols += [m_i * wrench_column(a, levers[i]) for a in axes]
        J_rows.append(m_i * jacobian_rows(axes, Jp))
        Kc[d * i:d * i + d, d * i:d * i + d] = stiffness_blocks[i]
    G = ca.horzcat(*G_cols)
    J = ca.vertcat(*J_rows)
    # K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹ = K_c − K_c J (K_θ + Jᵀ K_c J)⁻¹ Jᵀ K_c (Woodbury): a
    # system of n joints instead of one of d·k contact rows
    JtKc = J.T @ Kc
    K = Kc - (Kc @ J) @ _solve(ca.diag(kth) + JtKc @ J, JtKc)
    GK = G @ K
    H = GK @ G.T
    if w == 3:
        adj = _adjugate3(H)
        det = H[0, 0] * adj[0, 0] + H[0, 1] * adj[1, 0] + H[0, 2] * adj[2, 0]
        norms = _norm1(H) * _norm1(adj)
        full_rank = norms < MAX_CONDITION * ca.fabs(det)
        # the 1-norm condition, reported (capped at INF; INF also when det H is exactly 0)
        nonzero = ca.fabs(det) > 0.0
        cond = ca.if_else(nonzero, ca.fmin(norms / ca.if_else(nonzero, ca.fabs(det), 1.0),
                                           INF), INF)
    else:
        h1 = _norm1(H)
        eps = 1e-14 * ca.fmax(h1, _TINY)
        estimate = h1 * _norm1(_solve(H + eps * ca.SX.eye(w), ca.SX.eye(w)))
        full_rank = estimate < MAX_CONDITION
        cond = ca.fmin(estimate, INF)
    H_safe = ca.if_else(full_rank, H, ca.SX.eye(w))
    M = full_rank * _solve(H_safe, GK @ J)
    D = J - G.T @ M
    F = K @ D
    return G, J, K, H, M, D, F, full_rank, cond


def spatial_maps_function(robot: RobotModel) -> ca.Function:
    """The maps stage of a spatial robot (``dimension = 3``) as one ``ca.Function``.

    ``(q, frame, link_point, lever, active, sliding, slip, params) → (G, J, K, H, M, F,
    D, full_rank, cond)``: ``frame`` (k×9, rows ``n, t1, t2`` of each contact, numpy
    order), ``link_point`` and ``lever`` (k×3), ``slip`` (k×2) the sliding friction
    ``μ̃ d`` in ``(t1, t2)``; sticking ``K_c,i = diag(k_n, k_t, k_t)``, sliding
    ``[[k_n,0,0], [μ̃ d₁ k_n,0,0], [μ̃ d₂ k_n,0,0]]``. The same :func:`contact_maps` as
    the planar maps stage, configured with 3-D frames (docs/method.md, "Spatial").
    """
    n, k = robot.n_joints, robot.n_capsules
    sym = ca.SX.sym
    playout = parameter_layout(n, robot.dimension)
    P = sym("params", playout.size)
    kn, kt = P[playout.slices["kn"]], P[playout.slices["kt"]]
    kth = P[playout.slices["kth"]]
    q = sym("q", n)
    frame, link, lever = sym("frame", 9 * k), sym("link_point", 3 * k), sym("lever", 3 * k)
    act, slide, slip = sym("active", k), sym("sliding", k), sym("slip", 2 * k)
    chain = symbolic_chain(robot, q)
    frames, links, levers, blocks = [], [], [], []
    for i in range(k):
        m_i, sl = act[i], slide[i]
        frames.append([frame[9 * i + 3 * j:9 * i + 3 * j + 3] for j in range(3)])
        links.append(link[3 * i:3 * i + 3])
        levers.append(lever[3 * i:3 * i + 3])
        blocks.append(m_i * stiffness_block(kn, kt, sl, [slip[2 * i], slip[2 * i + 1]]))
    out = contact_maps(robot, chain, frames, links, levers, act, blocks, kth)
    return ca.Function(
        "wamqp_spatial_maps", [q, frame, link, lever, act, slide, slip, P], list(out),
        ["q", "frame", "link_point", "lever", "active", "sliding", "slip", "params"],
        ["G", "J", "K", "H", "M", "D", "F", "full_rank", "cond"])


def _quaternion_rotation(quat: ca.SX) -> ca.SX:
    """Rotation matrix of a quaternion ``(qx, qy, qz, qw)`` (normalised here)."""
    x, y, z, w = (quat[i] / ca.norm_2(quat) for i in range(4))
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)))


def spatial_contacts_function(robot: RobotModel, prim: Primitive) -> ca.Function:
    """The contacts stage of a spatial robot against a sphere or box, one ``ca.Function``.

    ``(q, pose, prev_active, prev_axis, params) → (penetration, active, frame,
    link_point, lever, axis)``: ``pose = (x, y, z, qx, qy, qz, qw)``; the geometry of
    :func:`wamqp.model.symbolic.capsule_primitive` (closed forms, which
    :func:`wamqp.model.primitives.capsule_primitive_geometry` evaluates), activation
    with hysteresis as in the plane, the tangent basis from the world axis
    ``prev_axis`` (one-hot, k×3) kept until ``|n·e| > 0.9``
    (:func:`wamqp.model.primitives.tangent_axis`), ``axis`` the one used.
    A cylinder is a :class:`CompileError` for now (its closed form is an iteration).
    """
    if prim.shape not in ("sphere", "box"):
        raise CompileError(f"no in-graph contact geometry for a {prim.shape!r} yet")
    n, k = robot.n_joints, robot.n_capsules
    sym = ca.SX.sym
    playout = parameter_layout(n, robot.dimension)
    P = sym("params", playout.size)
    q, pose = sym("q", n), sym("pose", 7)
    prev, prev_axis = sym("prev_active", k), sym("prev_axis", 3 * k)
    chain = symbolic_chain(robot, q)
    segments = capsule_segments(robot, chain)
    geometry = _capsule_geometry_loop(k, prim)
    pen, frame, link, lever, axis = geometry(
        ca.horzcat(*(a for a, _ in segments)), ca.horzcat(*(b for _, b in segments)),
        ca.DM(np.asarray(robot.radius_m, dtype=float)).T, pose[0:3],
        ca.vec(_quaternion_rotation(pose[3:7])), ca.reshape(prev_axis, 3, k))
    delta = pen.T
    active = ca.fmax(delta > 0.0, prev * (delta > -P[playout.slices["hysteresis"]]))
    names = ["penetration", "active", "frame", "link_point", "lever", "axis"]
    return ca.Function("wamqp_spatial_contacts", [q, pose, prev, prev_axis, P],
                       [delta, active, ca.vec(frame), ca.vec(link), ca.vec(lever),
                        ca.vec(axis)],
                       ["q", "pose", "prev_active", "prev_axis", "params"], names)


_GEOMETRY_LOOP: dict[tuple, ca.Function] = {}


def _capsule_geometry_loop(k: int, prim: Primitive) -> ca.Function:
    """:func:`~wamqp.model.symbolic.capsule_primitive` of ``k`` capsules as one call
    node: ``(a (3×k), b (3×k), r (1×k), p (3), vec R (9), previous axes (3×k)) →
    (penetration (1×k), frame (9×k), link point, lever, axis (3×k each))``, column ``i``
    capsule ``i``. A ``never_inline`` function mapping the one-capsule geometry over
    the capsules, so its generated C is one loop over them: the closed-form box
    distance unrolled once instead of ``k`` times (≈ 2 900 instructions each;
    docs/performance.md, Baxter)."""
    key = (k, prim.shape, float(prim.radius_m), tuple(np.ravel(prim.half_extents_m)))
    cached = _GEOMETRY_LOOP.get(key)
    if cached is not None:
        return cached
    sym = ca.SX.sym
    a, b, r, p, Rv, e = sym("a", 3), sym("b", 3), sym("r"), sym("p", 3), sym("R", 9), sym("e", 3)
    c = capsule_primitive(a, b, r, p, ca.reshape(Rv, 3, 3), e, shape=prim.shape,
                          radius_m=prim.radius_m, half_extents_m=prim.half_extents_m,
                          switch_cos=AXIS_SWITCH_COS)
    one = ca.Function("wamqp_capsule_geometry", [a, b, r, p, Rv, e],
                      [c.penetration, c.frame, c.link_point, c.lever, c.axis])
    mapped = one.map("wamqp_capsule_geometry_map", "serial", k, [3, 4], [])
    mx = [ca.MX.sym(name, rows, cols) for name, rows, cols in (
        ("a", 3, k), ("b", 3, k), ("r", 1, k), ("p", 3, 1), ("R", 9, 1), ("e", 3, k))]
    f = ca.Function("wamqp_capsule_geometry_loop", mx, mapped(*mx),
                    {"never_inline": True})
    _GEOMETRY_LOOP[key] = f
    return f


def _sel(m: ca.SX, value: ca.SX | float, off: float) -> ca.SX:
    return ca.if_else(m > 0.5, value, off)


def friction_facets(dimension: int, facets: int = 4) -> list[tuple[np.ndarray, float]]:
    """Friction rows ``(c, κ)``: ``cᵀ f_t ≤ κ μ_s f_n`` per row. In the plane the cone is
    the two rows ``±f_t ≤ μ_s f_n``; in 3-D the inscribed pyramid of
    :func:`wamqp.model.spatial_maps.friction_pyramid` (``κ = cos(π/m)``)."""
    if dimension == 2:
        return [(np.array([1.0]), 1.0), (np.array([-1.0]), 1.0)]
    from wamqp.model.spatial_maps import friction_pyramid

    return [(row[1:], float(-row[0])) for row in friction_pyramid(facets, 1.0)]


def contact_rows(C: ca.SX, lo: list, up: list, base: int, col: int, n: int, m_i: ca.SX,
                 roll: ca.SX, f_i: ca.SX, F_i: ca.SX, D_i: ca.SX,
                 facets: list[tuple[np.ndarray, float]], *, dt: ca.SX, beta: ca.SX,
                 mu_s: ca.SX, vc: ca.SX, force_min: ca.SX, force_max: ca.SX) -> int:
    """The QP rows of one contact from ``base`` (its slack in column ``col``); the count.

    ``f_i`` its force ``(f_n, f_t…)`` (d), ``F_i``, ``D_i`` its rows of ``F`` and ``D``
    (d×n); ``m_i`` the active mask, ``roll`` active and not sliding. Rows, in order: the
    normal window as barriers (``Δh ≥ −β h − s`` for ``h = f_n − f_min`` and
    ``f_max − f_n``); one row per friction facet for rolling contacts (a sliding one
    sits on the cone's edge), ``cᵀ(f_t + dt F_t q̇) ≤ κ μ_s (f_n + dt F_n q̇)`` as a
    barrier; the deformation rates, normal always, tangential when rolling.
    """
    fn, Fn = f_i[0], F_i[0, :]
    C[base, :n] = dt * Fn
    C[base, col] = m_i
    lo[base] = _sel(m_i, -beta * (fn - force_min), -INF)
    C[base + 1, :n] = dt * Fn
    C[base + 1, col] = -m_i
    up[base + 1] = _sel(m_i, beta * (force_max - fn), INF)
    d = f_i.numel()
    for j, (c, kappa) in enumerate(facets):
        r = base + 2 + j
        ct_F = sum(float(c[a]) * F_i[1 + a, :] for a in range(d - 1))
        ct_f = sum(float(c[a]) * f_i[1 + a] for a in range(d - 1))
        C[r, :n] = roll * dt * (ct_F - kappa * mu_s * Fn)
        C[r, col] = -roll
        up[r] = _sel(roll, beta * (kappa * mu_s * fn - ct_f), INF)
    r0 = base + 2 + len(facets)
    for a in range(d):
        mask = m_i if a == 0 else roll
        C[r0 + a, :n] = mask * D_i[a, :]
        lo[r0 + a] = _sel(mask, -vc, -INF)
        up[r0 + a] = _sel(mask, vc, INF)
    return 2 + len(facets) + d


# -- the stages -------------------------------------------------------------------------


@dataclass
class Stages:
    """The named stages of one scene (see the module docstring) and their sizes."""

    n: int
    k: int
    contacts: ca.Function
    prior_forces: ca.Function
    maps: ca.Function
    forces: ca.Function
    pose: ca.Function
    field: ca.Function
    qp: ca.Function
    post: ca.Function
    #: Layout of the ``params`` input every stage takes (see :func:`parameter_layout`).
    params: Layout
    fields: dict[str, ca.Function] = field(default_factory=dict)
    #: 2 (task plane) or 3 (spatial); the QP's variables and rows.
    dimension: int = 2
    nv: int = 0
    ni: int = 0
    #: The efforts less the arms' inertial torque (:func:`contact_torque_function`).
    contact_torque: ca.Function | None = None


def parameter_layout(n: int, dimension: int = 2) -> Layout:
    """The scene's numbers, an input of every stage (so one build serves every scene of
    the same robot and field: another stiffness, rate or window needs no new C).

    ``R_obj`` is the disc's radius in the plane and the object's characteristic length
    ``ℓ`` in 3-D; ``w_ext`` and ``twist_max`` have the twist's size (3 or 6); in 3-D
    ``w_ext`` includes the object's weight."""
    w = 3 if dimension == 2 else 6
    return Layout.of([
        ("kn", ()), ("kt", ()), ("mu", ()), ("kth", (n,)), ("R_obj", ()), ("w_ext", (w,)),
        ("hysteresis", ()), ("dt", ()), ("force_min", ()), ("force_max", ()),
        ("force_desired", ()), ("mu_safe", ()), ("vc", ()), ("twist_max", (w,)),
        ("decay", ()), ("beta", ()), ("wf", ()), ("eps_v", ()), ("slack_f", ()),
        ("slack_V", ()), ("squeeze_w", ()), ("gain", ()), ("pinv_damping", ()),
        ("rho_low", ()), ("rho_high", ()), ("v_max", (n,)), ("q_min", (n,)),
        ("q_max", (n,)), ("effort_inertia", ())])


def parameter_values(cfg: SceneConfig, params: QPParams, velocity_max_rad_s: np.ndarray,
                     q_min_rad: np.ndarray, q_max_rad: np.ndarray) -> np.ndarray:
    """The ``params`` vector of a scene, in :func:`parameter_layout`'s order."""
    n = int(np.asarray(velocity_max_rad_s).size)
    con, ctl = cfg.contacts, cfg.controller
    length, w_ext, twist = cfg.object.radius_m, cfg.object.wrench_ext, params.object_twist_max
    if cfg.dimension == 3:
        from wamqp.model.primitives import primitive_from_config
        from wamqp.model.spatial_maps import gravity_wrench

        length = primitive_from_config(cfg.object).characteristic_length_m
        w_ext = gravity_wrench(cfg.object.mass_kg, cfg.object.gravity_m_s2) + cfg.wrench_ext
        # (v_x, v_y, ω) of the plane: every translation within max(v_x, v_y), rotation ω
        v, om = max(twist[0], twist[1]), twist[2]
        twist = (v, v, v, om, om, om)
    values = {
        "kn": con.normal_stiffness_n_per_m, "kt": con.tangential_stiffness_n_per_m,
        "mu": con.friction_mu,
        "kth": np.broadcast_to(np.asarray(cfg.robot.joint_stiffness_nm_per_rad, float), (n,)),
        "R_obj": length, "w_ext": w_ext,
        "hysteresis": con.hysteresis_m, "dt": params.dt_s, "force_min": params.force_min_n,
        "force_max": params.force_max_n, "force_desired": params.force_desired_n,
        "mu_safe": params.friction_mu_safe, "vc": params.contact_velocity_max_m_s,
        "twist_max": twist, "decay": params.decay_per_s,
        "beta": params.force_barrier_gain, "wf": params.force_regulation_weight,
        "eps_v": params.velocity_regularization, "slack_f": params.force_slack_weight,
        "slack_V": params.lyapunov_slack_weight, "squeeze_w": ctl.squeeze_metric_weight,
        "gain": ctl.gain_per_s, "pinv_damping": ctl.pinv_damping, "rho_low": ctl.rho_low,
        "rho_high": ctl.rho_high, "v_max": velocity_max_rad_s, "q_min": q_min_rad,
        "q_max": q_max_rad, "effort_inertia": float(ctl.effort_inertia)}
    lay = parameter_layout(n, cfg.dimension)
    out = np.zeros(lay.size)
    for name, value in values.items():
        out[lay.slices[name]] = np.ravel(np.asarray(value, dtype=float))
    return out


def build_stages(robot: RobotModel, field_name: str, primitive: Primitive | None = None,
                 facets: int = 4) -> Stages:
    """The stage functions of one robot and field; the scene's numbers are the input
    ``params`` of every stage (:func:`parameter_values`).

    A spatial robot (``robot.dimension == 3``) takes the object ``primitive`` (sphere or
    box) and the friction pyramid's ``facets``: the same stages with frames of 3 axes,
    twist 6, poses ``(x, y, z, qx, qy, qz, qw)`` (docs/method.md, "Spatial").
    """
    if field_name not in FIELDS:
        raise ConfigError(f"must be one of {FIELDS}, got {field_name!r}", field="controller.field")
    n, k = robot.n_joints, robot.n_capsules
    spatial = robot.dimension == 3
    if spatial and primitive is None:
        raise CompileError("a spatial robot's tick needs the object primitive")
    d, w, ps = (3, 6, 7) if spatial else (2, 3, 3)  # frame axes, twist rows, pose entries
    sym = ca.SX.sym
    playout = parameter_layout(n, robot.dimension)
    P = sym("params", playout.size)

    def par(name: str) -> ca.SX:
        return P[playout.slices[name]]

    kn, kt, mu, kth = par("kn"), par("kt"), par("mu"), par("kth")
    R_obj, w_ext, dt = par("R_obj"), par("w_ext"), par("dt")

    # contacts ------------------------------------------------------------------
    q = sym("q", n)
    pose = sym("pose", ps)
    prev = sym("prev_active", k)
    chain = symbolic_chain(robot, q)
    if spatial:
        contacts = spatial_contacts_function(robot, primitive)
    else:
        center = pose[0:2]
        pen, act, nrm_l, tan_l, link_l, lev_l = [], [], [], [], [], []
        for i, (a3, b3) in enumerate(capsule_segments(robot, chain)):
            geo = capsule_disc(a3[0:2], b3[0:2], float(robot.radius_m[i]), center, R_obj)
            delta = geo.penetration
            pen.append(delta)
            act.append(ca.fmax(delta > 0.0, prev[i] * (delta > -par("hysteresis"))))
            nrm_l.append(geo.normal)
            tan_l.append(geo.tangent)
            link_l.append(geo.link_point)
            lev_l.append(geo.lever)
        penetration, active = ca.vertcat(*pen), ca.vertcat(*act)
        normal, tangent = ca.vertcat(*nrm_l), ca.vertcat(*tan_l)
        link_point, lever = ca.vertcat(*link_l), ca.vertcat(*lev_l)
        contacts = ca.Function(
            "wamqp_contacts", [q, pose, prev, P],
            [penetration, active, normal, tangent, link_point, lever],
            ["q", "pose", "prev_active", "params"],
            ["penetration", "active", "normal", "tangent", "link_point", "lever"])

    # forces that decide sliding ------------------------------------------------------
    measured = sym("measured", d * k)
    has_measured = sym("has_measured")
    pen_in, act_in = sym("penetration", k), sym("active", k)
    model_fn = act_in * normal_force(kn, pen_in)
    model_f = ca.vec(ca.horzcat(model_fn, ca.SX.zeros(k, d - 1)).T)
    prior = ca.if_else(has_measured > 0.5, measured, model_f)
    fn_p = prior[0::d]
    if spatial:
        ft1, ft2 = prior[1::3], prior[2::3]
        ft_norm = ca.sqrt(ft1 * ft1 + ft2 * ft2)
        sliding = act_in * (fn_p > 0.0) * (ft_norm >= 0.999 * mu * fn_p)
        moving = ft_norm > 0.0
        safe = ca.if_else(moving, ft_norm, 1.0)
        slide_dir = mu * ca.vec(ca.horzcat(moving * ft1 / safe, moving * ft2 / safe).T)
        slide_name = "slip"
    else:
        ft_p = prior[1::2]
        sliding = act_in * (fn_p > 0.0) * (ca.fabs(ft_p) >= 0.999 * mu * fn_p)
        slide_dir = mu * ca.sign(ft_p)
        slide_name = "mu_sign"
    prior_forces = ca.Function(
        "wamqp_prior_forces", [measured, has_measured, pen_in, act_in, P],
        [prior, sliding, slide_dir],
        ["measured", "has_measured", "penetration", "active", "params"],
        ["forces", "sliding", slide_name])

    # maps ----------------------------------------------------------------------
    slide_in = sym("sliding", k)
    if spatial:
        maps = spatial_maps_function(robot)
    else:
        nrm_in, tan_in = sym("normal", 2 * k), sym("tangent", 2 * k)
        link_in, lev_in = sym("link_point", 2 * k), sym("lever", 2 * k)
        musign_in = sym("mu_sign", k)
        frames, links, levers, blocks = [], [], [], []
        for i in range(k):
            m_i, sl = act_in[i], slide_in[i]
            frames.append([nrm_in[2 * i:2 * i + 2], tan_in[2 * i:2 * i + 2]])
            links.append(link_in[2 * i:2 * i + 2])
            levers.append(lev_in[2 * i:2 * i + 2])
            blocks.append(m_i * stiffness_block(kn, kt, sl, [musign_in[i]]))
        G, J, K, H, M, D, F, full_rank, cond = contact_maps(robot, chain, frames, links,
                                                             levers, act_in, blocks, kth)
        maps = ca.Function(
            "wamqp_maps", [q, nrm_in, tan_in, link_in, lev_in, act_in, slide_in, musign_in,
                           P],
            [G, J, K, H, M, F, D, full_rank, cond],
            ["q", "normal", "tangent", "link_point", "lever", "active", "sliding",
             "mu_sign", "params"],
            ["G", "J", "K", "H", "M", "F", "D", "full_rank", "cond"])

    # forces ---------------------------------------------------------------------
    prior_in = sym("prior", d * k)
    has_effort, effort = sym("has_effort"), sym("effort", n)
    G_in, J_in = sym("G", w, d * k), sym("J", d * k, n)
    full_in = sym("full_rank")
    pair_mask = _pairs(act_in, d)
    f_eff = _least_squares(ca.vertcat(J_in.T, G_in), ca.vertcat(effort, -w_ext), pair_mask)
    fn_model = prior_in[0::d]
    tangential = [d * i + a for i in range(k) for a in range(1, d)]
    ft_bal = _least_squares(G_in[:, tangential], -w_ext - G_in[:, 0::d] @ fn_model,
                            _pairs(act_in, d - 1))
    f_blind = ca.vec(ca.horzcat(fn_model, full_in * ca.reshape(ft_bal, d - 1, k).T).T)
    f_est = ca.if_else(has_effort > 0.5, f_eff, f_blind)
    f_out = ca.if_else(has_measured > 0.5, prior_in, f_est)
    forces = ca.Function(
        "wamqp_forces", [prior_in, has_measured, has_effort, effort, act_in, G_in, J_in,
                         full_in, P],
        [f_out], ["prior", "has_measured", "has_effort", "effort", "active", "G", "J",
                  "full_rank", "params"], ["forces"])

    # object pose: measured, else integrated with the last full-rank M ----------------
    pose_meas, has_pose = sym("pose_measured", ps), sym("has_pose")
    pose_prev, q_prev = sym("pose_prev", ps), sym("q_prev", n)
    M_prev, has_M = sym("M_prev", w, n), sym("has_M")
    integrated = integrate_pose_expression(pose_prev, has_M * (M_prev @ (q - q_prev)))
    pose_est = ca.Function(
        "wamqp_pose", [q, pose_meas, has_pose, pose_prev, q_prev, M_prev, has_M, P],
        [ca.if_else(has_pose > 0.5, pose_meas, integrated)],
        ["q", "pose_measured", "has_pose", "pose_prev", "q_prev", "M_prev", "has_M", "params"],
        ["pose"])

    # field ----------------------------------------------------------------------
    q_goal, x_goal = sym("q_goal", n), sym("pose_goal", ps)
    wq, pdiag = sym("wq", n), sym("p", w)
    has_q, has_o = sym("has_q"), sym("has_o")
    tol = sym("tolerances", 3)  # joint [rad], position [m], angle [rad]
    M_in, F_in, K_in = sym("M", w, n), sym("F", d * k, n), sym("K", d * k, d * k)
    lv = lyapunov_function(n, robot.dimension)(
        q=q, pose=pose, q_goal=q_goal, pose_goal=x_goal, has_q=has_q, has_o=has_o, wq=wq,
        p=pdiag, M=M_in)
    e_q, e_o, V, a_grad = lv["e_q"], lv["e_o"], lv["V"], lv["a"]
    squeeze_form, incompatibility = metric_functions(d * k, n)
    squeeze = squeeze_form(F_in, K_in, pair_mask)  # Fᵀ K_s⁻¹ F
    W = ca.SX.eye(n) + par("squeeze_w") * squeeze
    fv = field_velocity_function(n, w)(
        a=a_grad, V=V, M=M_in, W=W, gain=par("gain"), decay=par("decay"),
        rho_low=par("rho_low"), rho_high=par("rho_high"), pinv_damping=par("pinv_damping"),
        correction_cap=CORRECTION_CAP)
    u_naive, u_pert, rho = fv["u0"], fv["u"], fv["rho"]
    at_q = 1.0 - has_q + has_q * (ca.mmax(ca.fabs(e_q)) <= tol[0])
    if spatial:
        e_p, e_r = e_o[0:3], e_o[3:6]
        at_o = 1.0 - has_o + has_o * (ca.norm_2(e_p) <= tol[1]) * (ca.norm_2(e_r) <= tol[2])
        distance = ca.sqrt(ca.dot(e_q, e_q) + ca.dot(e_p, e_p) + R_obj ** 2 * ca.dot(e_r, e_r))
    else:
        at_o = (1.0 - has_o + has_o * (ca.norm_2(e_o[0:2]) <= tol[1])
                * (ca.fabs(e_o[2]) <= tol[2]))
        distance = ca.sqrt(ca.dot(e_q, e_q) + ca.dot(e_o[0:2], e_o[0:2])
                           + (R_obj * e_o[2]) ** 2)
    field_in = [q, pose, q_goal, x_goal, wq, pdiag, has_q, has_o, tol, M_in, F_in, K_in, act_in,
                P]
    field_in_names = ["q", "pose", "q_goal", "pose_goal", "wq", "p", "has_q", "has_o",
                      "tolerances", "M", "F", "K", "active", "params"]
    field_out_names = ["e_q", "e_o", "V", "a", "W", "u", "rho", "at_goal", "distance",
                       "squeeze"]
    fields = {
        name: ca.Function(f"wamqp_field_{name}", field_in,
                          [e_q, e_o, V, a_grad, W, u, r, at_q * at_o, distance, squeeze],
                          field_in_names, field_out_names)
        for name, u, r in (("naive", u_naive, ca.SX(0.0)), ("perturbed", u_pert, rho))}

    # QP (wamqp.control.qp) --------------------------------------------------------
    friction = friction_facets(d, facets)
    per_contact = 2 + len(friction) + d
    nv, ni = n + k + 1, per_contact * k + 1 + w
    f_in = sym("forces", d * k)
    D_in, W_in, u_in, a_in = sym("D", d * k, n), sym("W", n, n), sym("u", n), sym("a", n)
    V_in = sym("V")
    Fn = F_in[0::d, :]
    fn_all = f_in[0::d]
    wf = par("wf")
    Hq = W_in + par("eps_v") * ca.SX.eye(n) + (wf * dt * dt) * (Fn.T @ Fn)
    gq = -(W_in @ u_in) + (wf * dt) * (Fn.T @ (act_in * (fn_all - par("force_desired"))))
    Hqp = ca.SX.zeros(nv, nv)
    Hqp[:n, :n] = Hq
    Hqp[n:, n:] = ca.SX.eye(k + 1)
    gqp = ca.vertcat(gq, par("slack_f") * ca.SX.ones(k, 1), par("slack_V"))
    C = ca.SX.zeros(ni, nv)
    lo: list[ca.SX] = [ca.SX(-INF)] * ni
    up: list[ca.SX] = [ca.SX(INF)] * ni
    mu_s, vc, beta = par("mu_safe"), par("vc"), par("beta")
    force_min, force_max = par("force_min"), par("force_max")
    for i in range(k):
        m_i = act_in[i]
        contact_rows(C, lo, up, per_contact * i, n + i, n, m_i, m_i * (1.0 - slide_in[i]),
                     f_in[d * i:d * i + d], F_in[d * i:d * i + d, :], D_in[d * i:d * i + d, :],
                     friction, dt=dt, beta=beta, mu_s=mu_s, vc=vc, force_min=force_min,
                     force_max=force_max)
    row = per_contact * k
    a_norm = ca.norm_2(a_in)
    big = a_norm > 1e-12
    safe_norm = ca.if_else(big, a_norm, 1.0)
    C[row, :n] = (big * a_in / safe_norm).T  # convergence row, normalised to rad/s
    C[row, n + k] = -big
    up[row] = ca.if_else(big, -par("decay") * V_in / safe_norm, INF)
    C[row + 1:row + 1 + w, :n] = M_in  # object twist
    for r in range(w):
        lo[row + 1 + r] = -par("twist_max")[r]
        up[row + 1 + r] = par("twist_max")[r]
    v_max = par("v_max")
    lower = ca.fmin(ca.fmax(-v_max, (par("q_min") - q) / dt), 0.0)
    upper = ca.fmax(ca.fmin(v_max, (par("q_max") - q) / dt), 0.0)
    lb = ca.vertcat(lower, ca.SX.zeros(k + 1, 1))
    ub = ca.vertcat(upper, INF * ca.SX.ones(k + 1, 1))
    qp = ca.Function(
        "wamqp_qp", [q, f_in, act_in, slide_in, F_in, D_in, M_in, W_in, u_in, a_in, V_in, P],
        [Hqp, gqp, C, ca.vertcat(*lo), ca.vertcat(*up), lb, ub],
        ["q", "forces", "active", "sliding", "F", "D", "M", "W", "u", "a", "V", "params"],
        ["H", "g", "C", "lo", "up", "lb", "ub"])

    # after the solve --------------------------------------------------------------
    x_in, lb_in, ub_in = sym("x", nv), sym("lb", nv), sym("ub", nv)
    dq = ca.fmin(ca.fmax(x_in[:n], lb_in[:n]), ub_in[:n])
    squeeze_in = sym("squeeze", n, n)  # Fᵀ K_s⁻¹ F from the field stage
    fdot = F_in @ dq
    chi = incompatibility(dq, J_in, K_in, squeeze_in)
    post = ca.Function(
        "wamqp_post", [x_in, lb_in, ub_in, J_in, K_in, F_in, a_in, f_in, squeeze_in, P],
        [dq, chi, ca.dot(a_in, dq), f_in + dt * fdot, x_in[n:n + k], x_in[n + k]],
        ["x", "lb", "ub", "J", "K", "F", "a", "forces", "squeeze", "params"],
        ["dq", "chi", "lyapunov_rate", "predicted", "force_slack", "lyapunov_slack"])

    return Stages(n, k, contacts, prior_forces, maps, forces, pose_est, fields[field_name],
                  qp, post, playout, fields, dimension=robot.dimension, nv=nv, ni=ni,
                  contact_torque=contact_torque_function(robot, chain, q, P, playout))


# -- the composed tick -------------------------------------------------------------------


@dataclass
class Layout:
    """Offsets of the named pieces of one flat vector (numpy order, matrices row-major)."""

    slices: dict[str, slice]
    shapes: dict[str, tuple[int, ...]]
    size: int

    @classmethod
    def of(cls, pieces: list[tuple[str, tuple[int, ...]]]) -> Layout:
        slices, shapes, off = {}, {}, 0
        for name, shape in pieces:
            size = int(np.prod(shape)) if shape else 1
            slices[name] = slice(off, off + size)
            shapes[name] = shape
            off += size
        return cls(slices, shapes, off)

    def view(self, buf: np.ndarray, name: str) -> np.ndarray:
        """The piece ``name`` of ``buf`` as a numpy view of its shape."""
        return buf[self.slices[name]].reshape(self.shapes[name] or (1,))


def _flat(x: ca.MX) -> ca.MX:
    """Row-major flattening (numpy order) of a CasADi matrix."""
    return ca.vec(x.T)


def _unflat(v: ca.MX, shape: tuple[int, ...]) -> ca.MX:
    if len(shape) <= 1:
        return v
    r, c = shape
    return ca.reshape(v, c, r).T


@dataclass
class TickFunctions:
    """The composed tick and its buffer layouts.

    ``tick(state, goal, memory, params) → (report, memory_next, qp)`` solves the QP
    in-graph with CasADi's ``daqp`` conic; ``tick_given(state, goal, memory, params, x)``
    is the same graph with the QP solution ``x`` given (the fallback solvers and
    cross-checks use it: with ``x = 0`` for the QP data, then with their solution).
    """

    stages: Stages
    tick: ca.Function
    tick_given: ca.Function
    state: Layout
    goal: Layout
    memory: Layout
    report: Layout
    qp: Layout


def forces_switch_function(stages: Stages) -> ca.Function:
    """``(which, *forces inputs, q, dq, has_dq, dq_prev, has_dq_prev, dt) → forces``: the
    ``forces`` stage as a switch of three.

    ``which`` 0: the measured forces (the stage's pass-through), 1: the estimate from
    the efforts less the arms' inertial torque (the ``contact_torque`` stage of the
    ``effort`` input and the trailing ones), 2: the blind one — each the stage with its
    flags fixed, so SX drops the branches it does not take. The stage itself is
    branch-free; switched, a tick neither runs nor loads into its instruction cache the
    code of the estimates (and the Newton–Euler) it does not use (docs/performance.md,
    issue 9).
    """
    fi = stages.forces.sx_in()
    ti = stages.contact_torque.sx_in()[:6]  # q, dq, has_dq, dq_prev, has_dq_prev, dt
    inputs = [*fi, *ti]
    torque = stages.contact_torque(*ti, fi[3], fi[8])

    def fixed(name: str, has_effort: float, effort: ca.SX) -> ca.Function:
        return ca.Function(name, inputs,
                           [stages.forces(fi[0], 0.0, has_effort, effort, *fi[4:])])

    return ca.Function.conditional(
        "wamqp_forces_switch",
        [ca.Function("wamqp_forces_measured", inputs, [fi[0]]),
         fixed("wamqp_forces_effort", 1.0, torque)],
        fixed("wamqp_forces_blind", 0.0, fi[3]))


def build_tick(stages: Stages) -> TickFunctions:
    """Compose the stages into one tick with the QP solved in-graph (see TickFunctions)."""
    n, k = stages.n, stages.k
    nv, ni = stages.nv, stages.ni
    spatial = stages.dimension == 3
    d, w, ps = (3, 6, 7) if spatial else (2, 3, 3)  # frame axes, twist rows, pose entries
    # dq and dt [s] (the measured tick) difference the velocities for the efforts' tick
    state = Layout.of([("q", (n,)), ("pose", (ps,)), ("forces", (k, d)), ("effort", (n,)),
                       ("dq", (n,)), ("has_pose", ()), ("has_forces", ()), ("has_effort", ()),
                       ("has_dq", ()), ("dt", ())])
    goal = Layout.of([("q_goal", (n,)), ("pose_goal", (ps,)), ("wq", (n,)), ("p", (w,)),
                      ("has_q", ()), ("has_o", ()), ("tolerances", (3,))])
    # lam: the last in-graph solve's multipliers (box, then rows), its warm start; in 3-D
    # the contacts' tangent axes (one-hot) carry their hysteresis; dq: the last q̇
    axes = [("axis", (k, 3))] if spatial else []
    memory = Layout.of([("active", (k,)), ("pose", (ps,)), ("q", (n,)), ("M", (w, n)),
                        ("has_M", ()), *axes, ("dq", (n,)), ("has_dq", ()),
                        ("lam", (nv + ni,))])
    report = Layout.of([
        ("dq", (n,)), ("u", (n,)), ("forces", (k, d)), ("predicted", (k, d)),
        ("active", (k,)), ("sliding", (k,)), ("pose", (ps,)), ("force_slack", (k,)),
        ("full_rank", ()), ("cond", ()), ("at_goal", ()), ("distance", ()), ("V", ()),
        ("rho", ()), ("chi", ()), ("lyapunov_rate", ()), ("lyapunov_slack", ()),
        ("qp_violation", ()), ("x_sum", ()), ("memory_sum", ()), ("force_slack_max", ()),
        ("report_sum", ())])
    qp_layout = Layout.of([("H", (nv, nv)), ("g", (nv,)), ("C", (ni, nv)), ("lo", (ni,)),
                           ("up", (ni,)), ("lb", (nv,)), ("ub", (nv,))])

    s_in, g_in, m_in, p_in = (ca.MX.sym(name, lay.size) for name, lay in
                              (("state", state), ("goal", goal), ("memory", memory),
                               ("params", stages.params)))
    x_given = ca.MX.sym("x", nv)

    def piece(v: ca.MX, lay: Layout, name: str) -> ca.MX:
        sl = lay.slices[name]
        return _unflat(v[sl.start:sl.stop], lay.shapes[name])

    S = {name: piece(s_in, state, name) for name in state.slices}
    Gl = {name: piece(g_in, goal, name) for name in goal.slices}
    Mm = {name: piece(m_in, memory, name) for name in memory.slices}
    q = S["q"]
    pose = stages.pose(q=q, pose_measured=S["pose"], has_pose=S["has_pose"],
                       pose_prev=Mm["pose"], q_prev=Mm["q"], M_prev=Mm["M"],
                       has_M=Mm["has_M"], params=p_in)["pose"]
    if spatial:
        c = stages.contacts(q=q, pose=pose, prev_active=Mm["active"],
                            prev_axis=_flat(Mm["axis"]), params=p_in)
    else:
        c = stages.contacts(q=q, pose=pose, prev_active=Mm["active"], params=p_in)
    pf = stages.prior_forces(measured=_flat(S["forces"]), has_measured=S["has_forces"],
                             penetration=c["penetration"], active=c["active"], params=p_in)
    if spatial:
        mp = stages.maps(q=q, frame=c["frame"], link_point=c["link_point"], lever=c["lever"],
                         active=c["active"], sliding=pf["sliding"], slip=pf["slip"],
                         params=p_in)
    else:
        mp = stages.maps(q=q, normal=c["normal"], tangent=c["tangent"],
                         link_point=c["link_point"], lever=c["lever"], active=c["active"],
                         sliding=pf["sliding"], mu_sign=pf["mu_sign"], params=p_in)
    forces_switch = forces_switch_function(stages)
    which = ca.if_else(S["has_forces"] > 0.5, 0, ca.if_else(S["has_effort"] > 0.5, 1, 2))
    f = forces_switch(which, pf["forces"], S["has_forces"], S["has_effort"], S["effort"],
                      c["active"], mp["G"], mp["J"], mp["full_rank"], p_in, q, S["dq"],
                      S["has_dq"], Mm["dq"], Mm["has_dq"], S["dt"])
    fd = stages.field(q=q, pose=pose, q_goal=Gl["q_goal"], pose_goal=Gl["pose_goal"],
                      wq=Gl["wq"], p=Gl["p"], has_q=Gl["has_q"], has_o=Gl["has_o"],
                      tolerances=Gl["tolerances"], M=mp["M"], F=mp["F"], K=mp["K"],
                      active=c["active"], params=p_in)
    qd = stages.qp(q=q, forces=f, active=c["active"], sliding=pf["sliding"], F=mp["F"],
                   D=mp["D"], M=mp["M"], W=fd["W"], u=fd["u"], a=fd["a"], V=fd["V"],
                   params=p_in)
    qp_out = ca.densify(ca.vertcat(*(_flat(qd[name]) for name in qp_layout.slices)))
    memory_model = ca.vertcat(c["active"], pose, q, _flat(mp["M"]), mp["full_rank"],
                              *([c["axis"]] if spatial else []), S["dq"], S["has_dq"])

    def remember(lam: ca.MX) -> ca.MX:
        # a non-finite multiplier (failed solve) restarts the next solve cold, never NaN
        return ca.densify(ca.vertcat(memory_model, ca.if_else(ca.fabs(lam) < INF, lam, 0.0)))

    def finish(x: ca.MX, memory_next: ca.MX) -> ca.MX:
        po = stages.post(x=x, lb=qd["lb"], ub=qd["ub"], J=mp["J"], K=mp["K"], F=mp["F"],
                         a=fd["a"], forces=f, squeeze=fd["squeeze"], params=p_in)
        cx = qd["C"] @ x
        violation = ca.mmax(ca.vertcat(qd["lo"] - cx, cx - qd["up"], qd["lb"] - x,
                                       x - qd["ub"], 0.0))
        pieces = {
            "dq": po["dq"], "u": fd["u"], "forces": f, "predicted": po["predicted"],
            "active": c["active"], "sliding": pf["sliding"], "pose": pose,
            "force_slack": po["force_slack"], "full_rank": mp["full_rank"],
            "cond": mp["cond"], "at_goal": fd["at_goal"], "distance": fd["distance"],
            "V": fd["V"], "rho": fd["rho"], "chi": po["chi"],
            "lyapunov_rate": po["lyapunov_rate"], "lyapunov_slack": po["lyapunov_slack"],
            "qp_violation": violation,
            # NaN if any entry of x is (C's fmin/fmax would hide it in the clipped q̇)
            "x_sum": ca.sum1(x),
            # NaN/inf if the carried state is
            "memory_sum": ca.sum1(memory_next),
            "force_slack_max": ca.mmax(po["force_slack"]) if k else ca.MX(0.0)}
        body = ca.vertcat(*(pieces[name] for name in report.slices if name != "report_sum"))
        # NaN/inf if any entry is: the one scalar a tick reads to trust the whole report
        return ca.densify(ca.vertcat(body, ca.sum1(body)))

    Hs, As = ca.Sparsity.dense(nv, nv), ca.Sparsity.dense(ni, nv)
    solver = ca.conic("wamqp_daqp", "daqp", {"h": Hs, "a": As},
                      {"error_on_fail": False, "print_problem": False})
    lam0 = Mm["lam"]
    sol = solver(h=ca.densify(qd["H"]), g=qd["g"], a=ca.densify(qd["C"]), lba=qd["lo"],
                 uba=qd["up"], lbx=qd["lb"], ubx=qd["ub"], lam_x0=lam0[:nv],
                 lam_a0=lam0[nv:])
    names_in = ["state", "goal", "memory", "params"]
    names_out = ["report", "memory_next", "qp"]
    mem_solved = remember(ca.vertcat(sol["lam_x"], sol["lam_a"]))
    mem_given = remember(ca.MX.zeros(nv + ni, 1))  # no multipliers: the next solve is cold
    tick = ca.Function("wamqp_tick", [s_in, g_in, m_in, p_in],
                       [finish(sol["x"], mem_solved), mem_solved, qp_out], names_in, names_out)
    tick_given = ca.Function("wamqp_tick_given", [s_in, g_in, m_in, p_in, x_given],
                             [finish(x_given, mem_given), mem_given, qp_out],
                             [*names_in, "x"], names_out)
    return TickFunctions(stages, tick, tick_given, state, goal, memory, report, qp_layout)
