"""Compiled per-tick model map: CasADi symbolic → C (gcc -O2) → ctypes, zero-copy.

The numpy tick spends most of its model time in Python/numpy call overhead on tiny
arrays (k = 6 contacts, n = 6 joints). Here the whole map from the measured state to
the QP data is one branch-free symbolic expression, generated as C once at start-up
and called through ``ctypes`` on preallocated numpy buffers:

``tick_map(q, pose, prev_active, forces, q_goal, pose_goal, wq, p, has_q, has_o)`` →
penetrations, active mask (hysteresis), sliding flags, 1-norm condition of
``H = G K Gᵀ``, ``G, J, K, K⁻¹, M, F, W``, ``e_q, e_o, V, a``, the field's ``u`` and
``ρ``, and the QP's ``H, g, C, l, u, lb, ub`` written *directly into*
:class:`~wamqp.control.qp.GraspQP`'s arrays. A second function ``tick_post(dq, …)``
gives ``χ``, ``aᵀq̇`` and the predicted forces after the solve.

- The kinematic chain is built symbolically from the Pinocchio model
  (``model.jointPlacements``, ``model.parents``, the joint axes; revolute or
  prismatic joints — ``pinocchio.casadi`` is not in the wheel), so nothing assumes six
  joints or two arms.
- Fixed shape: all ``k`` candidates are present; an inactive contact is a 0/1 mask on
  its rows (zero rows of ``G``, ``J``, ``K_c``, neutral QP rows) — the same numbers as
  the numpy path's active-only matrices, padded.
- Sticking contacts only: ``K⁻¹ = K_c⁻¹ + J K_θ⁻¹ Jᵀ`` in closed form. A tick with a
  sliding contact, without measured contact forces, or with ``H`` anywhere near
  rank-deficient (1-norm condition not certainly below ``max_condition / 3``) runs
  the numpy path instead, so the answers are the numpy path's answers.
- Constants (stiffnesses, limits, gains, dt) are baked into the C code; the cache key
  is the SHA-256 of the generated source and the compiler command, so another scene
  builds another library. Without a C compiler (or with any build error) the
  controller runs the numpy path and says why in :attr:`FastController.compile_error`.

Memory layout: CasADi is column-major, numpy row-major, so every matrix crosses the
boundary transposed (a CasADi ``(c, r)`` output is the numpy ``(r, c)`` array).
Units as in :mod:`wamqp.model.grasp` and :mod:`wamqp.control.qp`.
"""

from __future__ import annotations

import copy
import ctypes
import hashlib
import inspect
import math
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.qp import INF, QPParams
from wamqp.control.types import Command, Diagnostics, RobotState, TickStatus
from wamqp.exceptions import SolverError
from wamqp.field.fields import perturbed_field
from wamqp.model.robot import RobotModel

_TINY = 1e-12
#: ``full_rank`` threshold of :func:`wamqp.model.grasp.grasp_maps` (2-norm condition).
MAX_CONDITION = 1e8
CFLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")


class CompileError(RuntimeError):
    """The C fast path could not be built (no compiler, unsupported joint, build error)."""


def default_cache_dir() -> Path:
    """``$WAMQP_CACHE_DIR`` or ``$XDG_CACHE_HOME/wamqp`` or ``~/.cache/wamqp``."""
    env = os.environ.get("WAMQP_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "wamqp"


def find_compiler() -> str | None:
    """``$CC``, else ``gcc``, else ``cc`` on the PATH; ``None`` when there is none."""
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return cc
    return shutil.which("gcc") or shutil.which("cc")


# -- symbolic model -----------------------------------------------------------------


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
    :class:`CompileError` for joints other than 1-DOF revolute/prismatic.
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
                   point_xy: ca.SX) -> ca.SX:
    """Translational Jacobian (2×n) of a world point rigidly attached to a capsule."""
    model = robot.model
    n = robot.n_joints
    jid = robot.capsules[capsule_index].joint_id
    c3 = ca.vertcat(point_xy[0], point_xy[1], 0.0)
    cols: list[ca.SX] = [ca.SX.zeros(2, 1) for _ in range(n)]
    for sj in model.supports[jid]:
        sj = int(sj)
        if sj == 0:
            continue
        w = chain.axis_world[sj]
        v = ca.cross(w, c3 - chain.translation[sj]) if chain.revolute[sj] else w
        cols[chain.idx_q[sj]] = v[0:2]
    return ca.horzcat(*cols)


@dataclass
class TickSymbols:
    """The two CasADi functions and the names/shapes of their inputs and outputs."""

    tick_map: ca.Function
    tick_post: ca.Function


def _smoothstep(x: ca.SX, low: float, high: float) -> ca.SX:
    s = ca.fmin(ca.fmax((x - low) / (high - low), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _wrap_angle(x: ca.SX) -> ca.SX:
    """``π − mod(π − x, 2π)`` with numpy's ``mod`` (result in [0, 2π))."""
    m = ca.fmod(np.pi - x, 2.0 * np.pi)
    m = ca.if_else(m < 0.0, m + 2.0 * np.pi, m)
    return np.pi - m


def _field_correction_cap() -> float | None:
    """κ of :func:`~wamqp.field.fields.perturbed_field` as the controller calls it.

    The controller passes no ``correction_cap``, so the function's default applies;
    read it from the signature so the compiled map follows the numpy field.
    """
    param = inspect.signature(perturbed_field).parameters.get("correction_cap")
    if param is None or param.default is inspect.Parameter.empty:
        return None
    return float(param.default)


def build_tick_functions(robot: RobotModel, cfg: SceneConfig, params: QPParams,
                         field: str, velocity_max_rad_s: np.ndarray,
                         q_min_rad: np.ndarray, q_max_rad: np.ndarray) -> TickSymbols:
    """Symbolic ``tick_map`` and ``tick_post`` for one scene (see module docstring)."""
    n, k = robot.n_joints, robot.n_capsules
    nv, ni = n + k + 1, 6 * k + 4
    con, ctl = cfg.contacts, cfg.controller
    kn, kt, mu = con.normal_stiffness_n_per_m, con.tangential_stiffness_n_per_m, con.friction_mu
    kth = np.broadcast_to(np.asarray(cfg.robot.joint_stiffness_nm_per_rad, dtype=float), (n,))
    R_obj = cfg.object.radius_m
    dt = params.dt_s

    q = ca.SX.sym("q", n)
    pose = ca.SX.sym("pose", 3)
    prev = ca.SX.sym("prev_active", k)
    forces = ca.SX.sym("forces", 2 * k)  # (f_n0, f_t0, f_n1, …) measured
    q_goal = ca.SX.sym("q_goal", n)
    x_goal = ca.SX.sym("pose_goal", 3)
    wq = ca.SX.sym("wq", n)  # diagonal of W_q
    pdiag = ca.SX.sym("p", 3)  # diagonal of P
    has_q = ca.SX.sym("has_q")
    has_o = ca.SX.sym("has_o")
    tol = ca.SX.sym("tolerances", 3)  # goal tolerances: joint [rad], position [m], angle [rad]

    chain = symbolic_chain(robot, q)
    segs = capsule_segments(robot, chain)
    center = pose[0:2]

    pen, act, slide = [], [], []
    normals, tangents, levers, link_pts = [], [], [], []
    for i, (a3, b3) in enumerate(segs):
        a, b = a3[0:2], b3[0:2]
        r_i = float(robot.radius_m[i])
        ab = b - a
        ap = center - a
        denom = ca.fmax(ca.dot(ab, ab), _TINY)
        s = ca.fmin(ca.fmax(ca.dot(ap, ab) / denom, 0.0), 1.0)
        closest = a + s * ab
        d = center - closest
        dist = ca.sqrt(ca.dot(d, d))
        degenerate = dist < _TINY
        safe = ca.if_else(degenerate, 1.0, dist)
        left = ca.vertcat(-ab[1], ab[0])
        left = left / ca.fmax(ca.norm_2(left), _TINY)
        nrm = ca.if_else(degenerate, left, d / safe)
        tan = ca.vertcat(-nrm[1], nrm[0])
        delta = R_obj + r_i - dist
        on = delta > 0.0
        m_i = ca.fmax(on, prev[i] * (delta > -con.hysteresis_m))
        fn, ft = forces[2 * i], forces[2 * i + 1]
        slide.append(m_i * (fn > 0.0) * (ca.fabs(ft) >= 0.999 * mu * fn))
        pen.append(delta)
        act.append(m_i)
        normals.append(nrm)
        tangents.append(tan)
        link_pts.append(closest + r_i * nrm)
        object_pt = center - R_obj * nrm
        levers.append(object_pt - center)

    def cross2(u: ca.SX, v: ca.SX) -> ca.SX:
        return u[0] * v[1] - u[1] * v[0]

    G_cols, J_rows, kc, kc_inv = [], [], [], []
    for i in range(k):
        m_i, nrm, tan, lev = act[i], normals[i], tangents[i], levers[i]
        G_cols.append(m_i * ca.vertcat(nrm, cross2(lev, nrm)))
        G_cols.append(m_i * ca.vertcat(tan, cross2(lev, tan)))
        Jp = point_jacobian(robot, chain, i, link_pts[i])
        J_rows.append(m_i * (nrm.T @ Jp))
        J_rows.append(m_i * (tan.T @ Jp))
        kc += [m_i * kn, m_i * kt]
        kc_inv += [m_i / kn, m_i / kt]
    G = ca.horzcat(*G_cols)  # 3 × 2k
    J = ca.vertcat(*J_rows)  # 2k × n
    Kc = ca.diag(ca.vertcat(*kc))
    S = (J @ ca.diag(ca.SX(1.0 / kth))) @ J.T
    A = ca.SX.eye(2 * k) + S @ Kc
    K = ca.solve(A.T, Kc.T).T  # K = K_c (I + S K_c)⁻¹ (as the numpy path)
    K_inv = ca.diag(ca.vertcat(*kc_inv)) + S  # on the active block; F is 0 elsewhere
    GK = G @ K
    H = GK @ G.T
    M = ca.solve(H, GK @ J)
    F = K @ (J - G.T @ M)
    H_inv = ca.solve(H, ca.SX.eye(3))
    cond1 = ca.mmax(ca.sum1(ca.fabs(H))) * ca.mmax(ca.sum1(ca.fabs(H_inv)))
    W = ca.SX.eye(n) + ctl.squeeze_metric_weight * (F.T @ (K_inv @ F))
    W = 0.5 * (W + W.T)

    e_q = has_q * (q - q_goal)
    e_o_raw = pose - x_goal
    e_o = has_o * ca.vertcat(e_o_raw[0], e_o_raw[1], _wrap_angle(e_o_raw[2]))
    V = 0.5 * (ca.dot(e_q, wq * e_q) + ca.dot(e_o, pdiag * e_o))
    a_grad = wq * e_q + M.T @ (pdiag * e_o)

    gain = ctl.gain_per_s
    correction_cap = _field_correction_cap()
    if field == "naive":
        u = -gain * a_grad
        rho = ca.SX(0.0)
    else:
        u0 = -gain * a_grad
        WinvMt = ca.solve(W, M.T)
        A3 = M @ WinvMt + ctl.pinv_damping * ca.SX.eye(3)
        pinv = ca.solve(A3, WinvMt.T).T
        P_m = pinv @ M
        u0m = P_m @ u0
        u0r = u0 - u0m
        den = ca.dot(u0, W @ u0)
        rr = u0 - P_m @ u0
        rho = ca.if_else(den <= 0.0, 0.0,
                         ca.sqrt(ca.fmax(ca.dot(rr, W @ rr), 0.0) / ca.fmax(den, 1e-300)))
        u_ref = u0m + (1.0 - _smoothstep(rho, ctl.rho_low, ctl.rho_high)) * u0r
        dvec = P_m @ ca.solve(W, a_grad)
        ad = ca.dot(a_grad, dvec)
        need = ca.dot(a_grad, u_ref) + ctl.decay_per_s * V
        scale = ca.fmax(ca.dot(a_grad, a_grad), 1e-300)
        d_norm = ca.norm_2(dvec)
        ok = ca.logic_and(ad > 1e-12 * scale, d_norm > 0.0)
        lam = ca.fmax(0.0, need / ad)
        if correction_cap is not None:
            # cap of perturbed_field: beyond λ_max, λ → λ_max²/λ
            lam_max = correction_cap * gain * ca.sqrt(scale) / ca.fmax(d_norm, 1e-300)
            lam = ca.if_else(lam <= lam_max, lam, lam_max * lam_max / ca.fmax(lam, 1e-300))
        lam = ca.if_else(ok, lam, 0.0)
        u = u_ref - lam * dvec

    # -- QP data (see wamqp.control.qp.GraspQP.assemble) ---------------------------
    Fn = F[0::2, :]
    Ft = F[1::2, :]
    fn_all = forces[0::2]
    wf = params.force_regulation_weight
    Hq = W + params.velocity_regularization * ca.SX.eye(n)
    gq = -(W @ u)
    if wf > 0.0:
        Hq = Hq + (wf * dt * dt) * (Fn.T @ Fn)
        gq = gq + (wf * dt) * (Fn.T @ (fn_all - params.force_desired_n))
    Hfull = ca.SX.zeros(nv, nv)
    Hfull[:n, :n] = Hq
    Hfull[n:, n:] = ca.SX.eye(k + 1)
    gfull = ca.vertcat(gq, params.force_slack_weight * ca.SX.ones(k, 1),
                       params.lyapunov_slack_weight)
    D = J - G.T @ M
    C = ca.SX.zeros(ni, nv)
    lo = [ca.SX(-INF)] * ni
    up = [ca.SX(INF)] * ni
    mu_s, vc = params.friction_mu_safe, params.contact_velocity_max_m_s
    # discrete force barriers (β = γ_f dt; 1 = plain window), as GraspQP.assemble
    beta = float(getattr(params, "force_barrier_gain", 1.0))

    def sel(m: ca.SX, value: ca.SX | float, off: float) -> ca.SX:
        return ca.if_else(m > 0.5, value, off)

    for i in range(k):
        m_i, base, col = act[i], 6 * i, n + i
        fn, ft = forces[2 * i], forces[2 * i + 1]
        C[base, :n] = dt * Fn[i, :]
        C[base, col] = m_i
        lo[base] = sel(m_i, -beta * (fn - params.force_min_n), -INF)
        C[base + 1, :n] = dt * Fn[i, :]
        C[base + 1, col] = -m_i
        up[base + 1] = sel(m_i, beta * (params.force_max_n - fn), INF)
        C[base + 2, :n] = dt * (Ft[i, :] - mu_s * Fn[i, :])
        C[base + 2, col] = -m_i
        up[base + 2] = sel(m_i, beta * (mu_s * fn - ft), INF)
        C[base + 3, :n] = dt * (-Ft[i, :] - mu_s * Fn[i, :])
        C[base + 3, col] = -m_i
        up[base + 3] = sel(m_i, beta * (mu_s * fn + ft), INF)
        C[base + 4, :n] = D[2 * i, :]
        lo[base + 4] = sel(m_i, -vc, -INF)
        up[base + 4] = sel(m_i, vc, INF)
        C[base + 5, :n] = D[2 * i + 1, :]
        lo[base + 5] = sel(m_i, -vc, -INF)
        up[base + 5] = sel(m_i, vc, INF)
    row = 6 * k
    a_norm = ca.sqrt(ca.dot(a_grad, a_grad))
    big = a_norm > 1e-12
    safe_norm = ca.if_else(big, a_norm, 1.0)
    C[row, :n] = ca.if_else(big, a_grad / safe_norm, ca.SX.zeros(n, 1)).T
    C[row, n + k] = ca.if_else(big, -1.0, 0.0)
    up[row] = ca.if_else(big, -params.decay_per_s * V / safe_norm, INF)
    C[row + 1 : row + 4, :n] = M
    for r in range(3):
        lo[row + 1 + r] = ca.SX(-params.object_twist_max[r])
        up[row + 1 + r] = ca.SX(params.object_twist_max[r])
    lower = ca.fmin(ca.fmax(-velocity_max_rad_s, (q_min_rad - q) / dt), 0.0)
    upper = ca.fmax(ca.fmin(velocity_max_rad_s, (q_max_rad - q) / dt), 0.0)
    lb = ca.vertcat(lower, ca.SX.zeros(k + 1, 1))
    ub = ca.vertcat(upper, INF * ca.SX.ones(k + 1, 1))

    # -- what the Python side decides on: one small vector ---------------------------
    # ok: sticking contacts only and H certainly full rank (else the numpy path runs);
    # probe: Σ|QP data| — NaN/inf if anything is not finite; at_goal as Controller._at_goal.
    ok = (ca.sum1(ca.vertcat(*slide)) < 0.5) * (cond1 < MAX_CONDITION / 3.0)
    probe = sum(ca.sum1(ca.sum2(ca.fabs(x))) for x in (Hfull, gfull, C, lb, ub)) \
        + ca.sum1(ca.fabs(ca.vertcat(*lo, *up)))
    at_q = 1.0 - has_q + has_q * (ca.mmax(ca.fabs(e_q)) <= tol[0])
    at_o = 1.0 - has_o + has_o * (ca.norm_2(e_o[0:2]) <= tol[1]) * (ca.fabs(e_o[2]) <= tol[2])
    distance = ca.sqrt(ca.dot(e_q, e_q) + ca.dot(e_o[0:2], e_o[0:2]) + (R_obj * e_o[2]) ** 2)
    status = ca.vertcat(ok, probe, at_q * at_o, distance)

    dense = ca.densify
    ins = [q, pose, prev, forces, q_goal, x_goal, wq, pdiag, has_q, has_o, tol]
    in_names = ["q", "pose", "prev_active", "forces", "q_goal", "pose_goal", "wq", "p",
                "has_q", "has_o", "tolerances"]
    # Matrices leave transposed: CasADi's column-major (c, r) is numpy's row-major (r, c).
    outs = {
        "status": status, "penetration": ca.vertcat(*pen), "active": ca.vertcat(*act),
        "sliding": ca.vertcat(*slide), "cond1": cond1,
        "G": G.T, "J": J.T, "K": K.T, "K_inv": K_inv.T, "M": M.T, "F": F.T, "W": W.T,
        "e_q": e_q, "e_o": e_o, "V": V, "a": a_grad, "u": u, "rho": rho,
        "qp_H": Hfull.T, "qp_g": gfull, "qp_C": C.T, "qp_lo": ca.vertcat(*lo),
        "qp_up": ca.vertcat(*up), "qp_lb": lb, "qp_ub": ub,
    }
    tick_map = ca.Function("wamqp_tick_map", ins, [dense(v) for v in outs.values()],
                           in_names, list(outs))

    # -- after the solve: clip, χ, aᵀq̇, predicted forces --------------------------------
    dq_raw = ca.SX.sym("dq_raw", n)
    lb_in = ca.SX.sym("lb", nv)
    ub_in = ca.SX.sym("ub", nv)
    dq = ca.fmin(ca.fmax(dq_raw, lb_in[:n]), ub_in[:n])  # np.clip(dq, lower, upper)
    Jt_in = ca.SX.sym("J", n, 2 * k)  # numpy J (2k, n), row-major
    Kt_in = ca.SX.sym("K", 2 * k, 2 * k)
    Kinv_t = ca.SX.sym("K_inv", 2 * k, 2 * k)
    Ft_in = ca.SX.sym("F", n, 2 * k)
    a_in = ca.SX.sym("a", n)
    f_in = ca.SX.sym("forces", 2 * k)
    Jm, Km, Kim, Fm = Jt_in.T, Kt_in.T, Kinv_t.T, Ft_in.T
    Ks = 0.5 * (Km + Km.T)
    ju = Jm @ dq
    den = ca.dot(ju, Ks @ ju)
    fdot = Fm @ dq
    num = ca.dot(fdot, Kim @ fdot)
    chi = ca.if_else(den <= 1e-300, 0.0,
                     ca.sqrt(ca.fmin(ca.fmax(num / ca.fmax(den, 1e-300), 0.0), 1.0)))
    pred = f_in + dt * fdot
    tick_post = ca.Function(
        "wamqp_tick_post", [dq_raw, lb_in, ub_in, Jt_in, Kt_in, Kinv_t, Ft_in, a_in, f_in],
        [dense(dq), dense(chi), dense(ca.dot(a_in, dq)), dense(pred)],
        ["dq_raw", "lb", "ub", "J", "K", "K_inv", "F", "a", "forces"],
        ["dq", "chi", "lyapunov_rate", "predicted"])
    return TickSymbols(tick_map, tick_post)


# -- C build and ctypes calls ---------------------------------------------------------


def build_library(functions: list[ca.Function], cache_dir: Path | None = None,
                  compiler: str | None = None) -> Path:
    """Generate C for ``functions``, compile once into the cache; the ``.so`` path.

    The file name is the SHA-256 of the source and the compiler command, written via a
    temporary file and an atomic rename so concurrent builds never see a partial file.
    """
    cc = compiler or find_compiler()
    if cc is None:
        raise CompileError("no C compiler (set $CC or install gcc); using the numpy path")
    cg = ca.CodeGenerator("wamqp_tick.c", {"with_header": False, "casadi_real": "double",
                                           "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    source = cg.dump()
    key = hashlib.sha256("\n".join([source, cc, *CFLAGS, ca.__version__]).encode())
    cache = cache_dir if cache_dir is not None else default_cache_dir()
    lib = cache / f"wamqp_tick_{key.hexdigest()[:24]}.so"
    if lib.exists():
        return lib
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        src = Path(tmp) / "wamqp_tick.c"
        src.write_text(source)
        out = Path(tmp) / lib.name
        try:
            proc = subprocess.run([cc, *CFLAGS, "-o", str(out), str(src), "-lm"],
                                  capture_output=True, text=True, timeout=300, check=False)
        except (OSError, subprocess.TimeoutExpired) as err:
            raise CompileError(f"{cc} failed to run: {err}") from err
        if proc.returncode != 0:
            raise CompileError(f"{cc} failed ({proc.returncode}): {proc.stderr[-2000:]}")
        os.replace(out, lib)
    return lib


class CFunction:
    """One generated CasADi function bound to fixed numpy input/output buffers.

    ``inputs``/``outputs`` are float64 C-contiguous arrays whose sizes match the
    function's (dense) arguments; they are bound once and must not be reallocated.
    Calling costs one ``ctypes`` call (~1 µs) plus the generated code.
    """

    def __init__(self, lib: ctypes.CDLL, f: ca.Function, inputs: list[np.ndarray],
                 outputs: list[np.ndarray]) -> None:
        if len(inputs) != f.n_in() or len(outputs) != f.n_out():
            raise CompileError(f"{f.name()}: wrong number of buffers")
        for i, arr in enumerate(inputs):
            self._check(arr, f.nnz_in(i), f"{f.name()} input {f.name_in(i)}")
        for i, arr in enumerate(outputs):
            self._check(arr, f.nnz_out(i), f"{f.name()} output {f.name_out(i)}")
        self.inputs, self.outputs = inputs, outputs
        fn = getattr(lib, f.name())
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                       ctypes.c_int]
        self._fn = fn
        n_arg, n_res = max(f.sz_arg(), f.n_in()), max(f.sz_res(), f.n_out())
        self._arg = (ctypes.c_void_p * n_arg)(*[a.ctypes.data for a in inputs])
        self._res = (ctypes.c_void_p * n_res)(*[a.ctypes.data for a in outputs])
        self._iw = np.zeros(max(f.sz_iw(), 1), dtype=np.int64)
        self._w = np.zeros(max(f.sz_w(), 1), dtype=np.float64)
        self._args = (ctypes.cast(self._arg, ctypes.c_void_p),
                      ctypes.cast(self._res, ctypes.c_void_p),
                      ctypes.c_void_p(self._iw.ctypes.data),
                      ctypes.c_void_p(self._w.ctypes.data), 0)

    @staticmethod
    def _check(arr: np.ndarray, nnz: int, what: str) -> None:
        if arr.dtype != np.float64 or not arr.flags.c_contiguous or arr.size != nnz:
            raise CompileError(f"{what}: need a contiguous float64 buffer of {nnz} entries")

    def __call__(self) -> int:
        """Evaluate on the bound buffers; 0 on success."""
        return int(self._fn(*self._args))


# -- the controller ------------------------------------------------------------------


class FastController(Controller):
    """:class:`Controller` whose tick runs the compiled model map when it can.

    Same interface and same answers as the numpy controller (``tests/test_compiled.py``);
    falls back to the numpy tick per tick (sliding contact, forces not measured, grasp
    near rank-deficient) or for good (no compiler: :attr:`compile_error`).
    :attr:`fast_ticks` / :attr:`numpy_ticks` count which path ran;
    :attr:`last_stage_times` holds the last fast tick's stage durations [s].
    """

    def __init__(self, cfg: SceneConfig, robot: RobotModel | None = None,
                 field: str | None = None, cache_dir: Path | None = None,
                 compiler: str | None = None, qp_solver: str | None = None) -> None:
        super().__init__(cfg, robot=robot, field=field, qp_solver=qp_solver)
        self.compiled = False
        self.compile_error = ""
        self.fast_ticks = 0
        self.numpy_ticks = 0
        self.last_stage_times: dict[str, float] = {}
        try:
            self._build(cache_dir, compiler)
            self.compiled = True
        except (CompileError, OSError) as err:
            self.compile_error = str(err)

    def _build(self, cache_dir: Path | None, compiler: str | None) -> None:
        n, k = self.n_joints, self.k
        sym = build_tick_functions(self.robot, self.cfg, self.params, self.field,
                                   self.velocity_max_rad_s, self.q_min_rad, self.q_max_rad)
        self.symbols = sym
        lib_path = build_library([sym.tick_map, sym.tick_post], cache_dir, compiler)
        self._lib = ctypes.CDLL(str(lib_path))
        self.library_path = lib_path
        z = np.zeros
        self._in = {"q": z(n), "pose": z(3), "prev_active": z(k), "forces": z(2 * k),
                    "q_goal": z(n), "pose_goal": z(3), "wq": z(n), "p": z(3),
                    "has_q": z(1), "has_o": z(1), "tolerances": z(3)}
        qp = self.qp
        self.out = {
            "status": z(4), "penetration": z(k), "active": z(k), "sliding": z(k), "cond1": z(1),
            "G": z((3, 2 * k)), "J": z((2 * k, n)), "K": z((2 * k, 2 * k)),
            "K_inv": z((2 * k, 2 * k)), "M": z((3, n)), "F": z((2 * k, n)), "W": z((n, n)),
            "e_q": z(n), "e_o": z(3), "V": z(1), "a": z(n), "u": z(n), "rho": z(1),
            "qp_H": qp.H, "qp_g": qp.g, "qp_C": qp.C, "qp_lo": qp.lo, "qp_up": qp.up,
            "qp_lb": qp.lb, "qp_ub": qp.ub,
        }
        self._check_buf = z(3 * n + 3 + 2 * k)
        self._dq = z(n)
        self.post_out = {"dq": z(n), "chi": z(1), "lyapunov_rate": z(1),
                         "predicted": z(2 * k)}
        self._loaded_goal: tuple[object, object] = (object(), object())
        self._bind()

    def _bind(self) -> None:
        """Point the C functions at this instance's buffers (after a build or a copy)."""
        qp, sym = self.qp, self.symbols
        f = sym.tick_map
        self._map = CFunction(self._lib, f, [self._in[f.name_in(i)] for i in range(f.n_in())],
                              [self.out[f.name_out(i)] for i in range(f.n_out())])
        o, po = self.out, self.post_out
        self._post = CFunction(
            self._lib, sym.tick_post,
            [self._dq, qp.lb, qp.ub, o["J"], o["K"], o["K_inv"], o["F"], o["a"],
             self._in["forces"]],
            [po["dq"], po["chi"], po["lyapunov_rate"], po["predicted"]])

    def __deepcopy__(self, memo: dict[int, object]) -> FastController:
        """A copy with its own buffers, bound to them (the planner copies controllers).

        The ``ctypes`` argument arrays hold raw addresses, so a plain deep copy would
        keep writing into the original's buffers; the library, the CasADi functions
        and the DAQP workspace are not copied (shared, shared, rebuilt on first use).
        """
        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        shared = {"_lib", "symbols", "_map", "_post"}
        for key, value in self.__dict__.items():
            if key not in shared:
                setattr(new, key, copy.deepcopy(value, memo))
        if self.compiled:
            new._lib, new.symbols = self._lib, self.symbols
            new._loaded_goal = (object(), object())
            new._bind()
        return new

    def _load_goal(self) -> None:
        """Goal inputs of the compiled map (only when the goal object changed).

        Holds references to the goal and weights it loaded, so identity is a safe test.
        """
        loaded_goal, loaded_weights = self._loaded_goal
        if loaded_goal is self.goal and loaded_weights is self._weights:
            return
        self._loaded_goal = (self.goal, self._weights)
        inp = self._in
        g, w = self.goal, self._weights
        inp["q_goal"][:] = 0.0
        inp["pose_goal"][:] = 0.0
        inp["has_q"][0] = inp["has_o"][0] = 0.0
        inp["wq"][:] = 0.0
        inp["p"][:] = 0.0
        if g is None or w is None:
            return
        inp["tolerances"][:] = (g.tolerance_q_rad, g.tolerance_pos_m, g.tolerance_theta_rad)
        if g.q_rad is not None:
            inp["q_goal"][:] = g.q_rad
            inp["has_q"][0] = 1.0
        if g.object_pose is not None:
            inp["pose_goal"][:] = g.object_pose
            inp["has_o"][0] = 1.0
        inp["wq"][:] = np.diag(w.W_q)
        inp["p"][:] = np.diag(w.P)

    def evaluate(self, q_rad: np.ndarray, pose: np.ndarray, forces_n: np.ndarray,
                 prev_active: np.ndarray | None) -> dict[str, np.ndarray]:
        """Run the compiled map alone on a state (tests/debugging); the output buffers.

        Writes the QP arrays of :attr:`qp` as a tick would.
        """
        self._load_goal()
        inp = self._in
        inp["q"][:] = q_rad
        inp["pose"][:] = pose
        inp["forces"][:] = np.asarray(forces_n, dtype=float).ravel()
        inp["prev_active"][:] = 0.0 if prev_active is None else prev_active
        if self._map() != 0:
            raise SolverError("compiled tick map failed")
        return self.out

    def _check_state(self, s: RobotState) -> str:
        """The base class's input check, with one finiteness test for all arrays.

        Only when something is wrong (shape, non-finite entry) does the base check
        run, for its message.
        """
        if not self.compiled:
            return super()._check_state(s)
        n, k = self.n_joints, self.k
        buf = self._check_buf
        if s.q_rad is None or not np.isfinite(s.stamp_s):
            return super()._check_state(s)
        off = 0
        for value, shape in ((s.q_rad, (n,)), (s.dq_rad_s, (n,)), (s.effort_nm, (n,)),
                             (s.object_pose, (3,)), (s.contact_forces_n, (k, 2))):
            if value is None:
                continue
            arr = np.asarray(value)
            if arr.shape != shape:
                return super()._check_state(s)
            size = arr.size
            buf[off : off + size] = arr.reshape(-1)
            off += size
        if not np.isfinite(buf[:off]).all():
            return super()._check_state(s)
        return ""

    def _tick(self, state: RobotState, diag: Diagnostics, t0: float) -> Command:
        if not self.compiled or state.contact_forces_n is None:
            self.numpy_ticks += 1
            return super()._tick(state, diag, t0)
        pc = time.perf_counter
        q = np.asarray(state.q_rad, dtype=float)
        dt_meas = self._measured_dt(state)
        pose = self._estimate_pose(q, state)
        self._load_goal()
        inp, out = self._in, self.out
        inp["q"][:] = q
        inp["pose"][:] = pose
        forces = np.array(state.contact_forces_n, dtype=float)
        inp["forces"][:] = forces.ravel()
        if self._active is None:
            inp["prev_active"][:] = 0.0
        else:
            inp["prev_active"][:] = self._active
        t1 = pc()
        self._map()
        t2 = pc()
        ok, probe, at_goal, distance = out["status"].tolist()
        if ok < 0.5 or not math.isfinite(probe):
            # not certainly the sticking, full-rank case: the numpy path decides
            self.numpy_ticks += 1
            return super()._tick(state, diag, t0)
        self.fast_ticks += 1
        self._remember(q, state, pose, out["active"] > 0.5, forces, out["M"].copy(), diag)
        if self.goal is None or self._weights is None:
            return self._hold(diag, TickStatus.NO_GOAL, "no goal", state, t0)
        diag.lyapunov = float(out["V"][0])
        diag.distance_to_goal = distance
        if at_goal > 0.5:
            self._stalled_s = 0.0
            return self._hold(diag, TickStatus.AT_GOAL, "goal reached", state, t0)
        diag.rho = float(out["rho"][0])
        self.last_field_u = out["u"].copy()
        t3 = pc()
        try:
            sol = self._solve()
        except SolverError as err:
            return self._hold(diag, TickStatus.SOLVER_FAILURE, str(err), state, t0)
        t4 = pc()
        self._dq[:] = sol.dq_rad_s
        self._post()
        po = self.post_out
        diag.lyapunov_rate = float(po["lyapunov_rate"][0])
        diag.chi = float(po["chi"][0])
        diag.predicted_forces_n = po["predicted"].reshape(self.k, 2).copy()
        command = self._finish(sol, po["dq"].copy(), dt_meas, diag, state, t0)
        self.last_stage_times = {"python_in": t1 - t0, "compiled_map": t2 - t1,
                                 "python_glue": t3 - t2, "solve": t4 - t3,
                                 "post": pc() - t4}
        return command


def fast_daqp_controller(cfg: SceneConfig) -> FastController:
    """``wamqp daemon --controller-factory wamqp.control.fast_tick:fast_daqp_controller``.

    The compiled tick with DAQP (warm-started ``daqp.Model``) as its QP solver.
    """
    return FastController(cfg, qp_solver="daqp")


def fast_proxqp_controller(cfg: SceneConfig) -> FastController:
    """The compiled tick with ProxSuite as its QP solver (DAQP as the fallback)."""
    return FastController(cfg, qp_solver="proxqp")
