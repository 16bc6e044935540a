"""Grasp maps of a compliant enclosure: ``G``, ``J``, ``K`` → ``M``, ``F``; ``ρ``, ``χ``.

Contact forces are stacked per active contact as ``f = (f_n1, f_t1, f_n2, f_t2, …)``
[N], force of the link on the object, compressive positive.

- Grasp matrix ``G ∈ R^{3×2k}`` (object wrench ``w = G f``), block
  ``G_i = [[n_i, t_i], [r_i×n_i, r_i×t_i]]``.
- Contact Jacobian ``J ∈ R^{2k×n}``, block ``J_i = [n_i t_i]ᵀ J_p,i(q)`` [m/rad].
- Stiffness ``K`` [N/m]: contacts ``K_c = blockdiag(k_n, k_t)`` in series with the joint
  servos ``K_θ`` seen at the contacts, ``K⁻¹ = K_c⁻¹ + J K_θ⁻¹ Jᵀ``; computed as
  ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹`` so that a sliding contact (singular ``K_c``) works.
- Quasi-static equilibrium rate ``G K (J q̇ − Gᵀ v_o) = 0`` gives, with ``H = G K Gᵀ``,
  the object-motion map ``v_o = M q̇``, ``M = H⁻¹ G K J`` [(m|rad)/rad] and the
  internal-force-rate map ``ḟ = F q̇``, ``F = K (J − Gᵀ M)`` [N/rad], ``G F = 0``.

For sliding contacts ``f_t = μ̃ f_n``, so ``K_c,i = [[k_n, 0], [μ̃ k_n, 0]]`` and ``H`` is
not symmetric: every solve here is an LU solve, never a Cholesky.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wamqp.field.graph import metric_functions
from wamqp.model.contacts import ContactGeometry, capsule_disc_geometry
from wamqp.model.robot import Kinematics, RobotModel
from wamqp.model.symbolic import map_block


def grasp_matrix(normal: np.ndarray, tangent: np.ndarray, lever_m: np.ndarray) -> np.ndarray:
    """``G`` (3, 2k) for k contacts with the given frames and object-side levers.

    This function and :func:`contact_jacobian`, :func:`contact_stiffness` evaluate the
    blocks the tick's maps stage is built from
    (:func:`wamqp.model.symbolic.map_block_function`): the formulas exist once.
    """
    k = normal.shape[0]
    frame = np.stack([normal, tangent], axis=1)
    return map_block("G", np.concatenate([frame.reshape(-1), np.reshape(lever_m, -1)]),
                     (3, 2 * k), k=k, d=2)


def contact_jacobian(point_jacobians: np.ndarray, normal: np.ndarray,
                     tangent: np.ndarray) -> np.ndarray:
    """``J`` (2k, n) from the point Jacobians (k, 2, n) and the contact frames."""
    k, _, n = point_jacobians.shape
    frame = np.stack([normal, tangent], axis=1)
    return map_block("J", np.concatenate([frame.reshape(-1), point_jacobians.reshape(-1)]),
                     (2 * k, n), k=k, d=2, n=n)


def contact_stiffness(
    normal_stiffness_n_per_m: float,
    tangential_stiffness_n_per_m: float,
    sliding_mu: np.ndarray,
    sliding: np.ndarray,
) -> np.ndarray:
    """Contact-only stiffness ``K_c`` (2k, 2k); sliding contacts get ``[[k_n,0],[μ̃k_n,0]]``."""
    k = sliding.shape[0]
    x = np.concatenate([[normal_stiffness_n_per_m, tangential_stiffness_n_per_m],
                        np.asarray(sliding, dtype=float),
                        np.broadcast_to(np.asarray(sliding_mu, dtype=float), (k,))])
    return map_block("Kc", x, (2 * k, 2 * k), k=k, d=2)


def series_stiffness(Kc: np.ndarray, J: np.ndarray,
                     joint_stiffness_nm_per_rad: np.ndarray | float) -> np.ndarray:
    """Contacts in series with the joint servos: ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹``."""
    kth = np.broadcast_to(np.asarray(joint_stiffness_nm_per_rad, dtype=float), (J.shape[1],))
    S = (J / kth) @ J.T  # J K_θ⁻¹ Jᵀ
    A = np.eye(Kc.shape[0]) + S @ Kc
    # K = Kc A⁻¹  ⇔  Aᵀ Kᵀ = Kcᵀ
    return np.linalg.solve(A.T, Kc.T).T


@dataclass
class GraspMaps:
    """The linearised maps of one tick (k active contacts, n joints)."""

    G: np.ndarray  # (3, 2k)
    J: np.ndarray  # (2k, n)
    K: np.ndarray  # (2k, 2k)
    H: np.ndarray  # (3, 3)
    M: np.ndarray  # (3, n)
    F: np.ndarray  # (2k, n)
    D: np.ndarray  # (2k, n) deformation-rate map J − GᵀM (F = K D)
    full_rank: bool
    h_condition: float


def grasp_maps(G: np.ndarray, J: np.ndarray, K: np.ndarray,
               max_condition: float = 1e8) -> GraspMaps:
    """``M`` and ``F`` from ``G, J, K``; flags (never regularises) a rank-deficient ``H``."""
    n = J.shape[1]
    GK = G @ K
    H = GK @ G.T
    sv = np.linalg.svd(H, compute_uv=False) if G.shape[1] else np.zeros(3)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0.0 else float("inf")
    full_rank = bool(np.isfinite(cond) and cond < max_condition)
    if full_rank:
        M = np.linalg.solve(H, GK @ J)
        D = J - G.T @ M
    else:
        M = np.zeros((3, n))
        D = J
    return GraspMaps(G, J, K, H, M, K @ D, D, full_rank, cond)


def squeeze_metric(F: np.ndarray, K: np.ndarray, weight: float) -> np.ndarray:
    """``W = I + λ_f Fᵀ K_s⁻¹ F`` [1, per rad²]: penalises joint motion that squeezes.

    ``K_s`` is the symmetric part of ``K`` (``K`` itself for sticking contacts). An
    evaluation of the tick graph's squeeze form
    (:func:`wamqp.field.graph.metric_functions`).
    """
    n = F.shape[1]
    if F.shape[0] == 0 or weight == 0.0:
        return np.eye(n)
    return np.eye(n) + weight * _squeeze_form(F, K)


def _squeeze_form(F: np.ndarray, K: np.ndarray) -> np.ndarray:
    form, _ = metric_functions(F.shape[0], F.shape[1])
    return np.asarray(form(F, K, np.ones(F.shape[0])), dtype=float)


def weighted_pinv(M: np.ndarray, W: np.ndarray, damping: float) -> np.ndarray:
    """``M_W⁺ = W⁻¹Mᵀ (M W⁻¹ Mᵀ + δI)⁻¹`` (n, 3): least-W-norm q̇ giving a twist."""
    WinvMt = np.linalg.solve(W, M.T)
    A = M @ WinvMt + damping * np.eye(M.shape[0])
    return np.linalg.solve(A, WinvMt.T).T


def redundancy_ratio(u: np.ndarray, motion_projector: np.ndarray, W: np.ndarray) -> float:
    """``ρ(u) = ‖(I − M_W⁺M) u‖_W / ‖u‖_W`` ∈ [0, 1]: share of u that moves nothing."""
    den = float(u @ W @ u)
    if den <= 0.0:
        return 0.0
    r = u - motion_projector @ u
    return float(np.sqrt(max(r @ W @ r, 0.0) / den))


def incompatibility(u: np.ndarray, J: np.ndarray, K: np.ndarray, F: np.ndarray) -> float:
    """``χ(u) = √(ḟᵀK_s⁻¹ḟ / uᵀJᵀK_sJu)`` ∈ [0, 1]: share of contact motion that is squeeze.

    Uses the symmetric part ``K_s`` of ``K`` (sticking contacts make ``K`` symmetric;
    the identity ``uᵀJᵀKJu = ‖GᵀMu‖²_K + ‖ḟ‖²_{K⁻¹}`` then bounds χ by 1). An
    evaluation of the tick graph's own χ (:func:`wamqp.field.graph.metric_functions`).
    """
    if F.shape[0] == 0:
        return 0.0
    _, chi = metric_functions(F.shape[0], F.shape[1])
    return float(chi(np.asarray(u, dtype=float), J, K, _squeeze_form(F, K)))


def kernel_basis(A: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis (n, d) of ``ker A`` by SVD."""
    _, s, vt = np.linalg.svd(A)
    rank = int(np.sum(s > tol * max(1.0, s[0] if s.size else 1.0)))
    return vt[rank:].T


def active_maps(
    kin: Kinematics,
    geometry: ContactGeometry,
    active: np.ndarray,
    sliding: np.ndarray,
    sliding_mu: np.ndarray,
    normal_stiffness_n_per_m: float,
    tangential_stiffness_n_per_m: float,
    joint_stiffness_nm_per_rad: float,
) -> GraspMaps:
    """Assemble ``G, J, K`` for the active contacts and return the maps."""
    idx = np.nonzero(active)[0]
    nrm, tan = geometry.normal[idx], geometry.tangent[idx]
    G = grasp_matrix(nrm, tan, geometry.lever_m[idx])
    Jp = kin.point_jacobian(idx, geometry.link_point_m[idx])
    J = contact_jacobian(Jp, nrm, tan)
    Kc = contact_stiffness(normal_stiffness_n_per_m, tangential_stiffness_n_per_m,
                           sliding_mu[idx], sliding[idx])
    K = series_stiffness(Kc, J, joint_stiffness_nm_per_rad)
    return grasp_maps(G, J, K)


def sticking_maps_at(robot: RobotModel, q_rad: np.ndarray, object_pose: np.ndarray,
                     disc_radius_m: float, normal_stiffness_n_per_m: float,
                     tangential_stiffness_n_per_m: float,
                     joint_stiffness_nm_per_rad: float) -> GraspMaps:
    """The maps at a configuration with every touching contact sticking.

    What analysis code wants (free directions, rolling slopes, tests), as opposed to
    the tick, which tracks activation with hysteresis and classifies sliding.
    """
    kin = robot.kinematics(q_rad)
    geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m,
                                np.asarray(object_pose)[:2], disc_radius_m)
    k = robot.n_capsules
    return active_maps(kin, geo, geo.penetration_m > 0, np.zeros(k, bool), np.zeros(k),
                       normal_stiffness_n_per_m, tangential_stiffness_n_per_m,
                       joint_stiffness_nm_per_rad)
