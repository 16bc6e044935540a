"""Grasp maps of a spatial (SE(3)) compliant enclosure, as pure functions.

The same method as :mod:`wamqp.model.grasp` (docs/method.md §3) with 3-D contact frames
(DESIGN.md §9). Forces are stacked per contact as ``f = (f_n1, f_t1,1, f_t2,1, f_n2, …)``
[N], the link's force on the object in its frame ``(n, t1, t2)``, compressive positive;
the object twist is ``v_o = (ṗ, ω)`` [m/s, rad/s] in the world frame, ``ṗ`` the
velocity of the centre of mass ``p``.

- ``G_i = [[n t1 t2], [r×n r×t1 r×t2]] ∈ R^{6×3}`` (``w = G f`` the wrench about ``p``),
  ``r_i`` the object-side lever [m];
- ``J_i = [n t1 t2]ᵀ J_p,i(q) ∈ R^{3×n}`` [m/rad];
- ``K_c,i = diag(k_n, k_t, k_t)`` [N/m], in series with the servos as in the plane
  (:func:`wamqp.model.grasp.series_stiffness`, which is dimension-free);
- ``H = G K Gᵀ ∈ R^{6×6}``, ``M = H⁻¹ G K J ∈ R^{6×n}``, ``F = K (J − Gᵀ M) ∈ R^{3k×n}``
  (:func:`compliant_maps`: the planar ``grasp_maps`` is its 3-row case);
- friction: the cone ``‖(f_t1, f_t2)‖ ≤ μ_s f_n`` as the inscribed pyramid of ``m ≥ 4``
  facets, ``cⱼᵀ (f_t1, f_t2) ≤ μ_s cos(π/m) f_n`` with ``cⱼ = (cos 2πj/m, sin 2πj/m)``
  (:func:`friction_pyramid`);
- gravity ``w_g = (m g, (p_com − p) × m g)`` [N, N·m] (:func:`gravity_wrench`);
- pose error ``e_o = (p − p_g, log(R R_gᵀ)^∨)`` [m, rad] and its weight
  ``P = diag(1, 1, 1, ℓ², ℓ², ℓ²)`` (:func:`pose_error`, :func:`pose_weight`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wamqp.model.grasp import GraspMaps, kernel_basis, series_stiffness
from wamqp.model.primitives import ObjectGeometry, SpatialContactGeometry
from wamqp.model.robot import Kinematics, RobotModel
from wamqp.model.symbolic import map_block

#: Twist size of each dimension: SE(2) → 3, SE(3) → 6.
TWIST_SIZE = {2: 3, 3: 6}


def grasp_matrix(frame: np.ndarray, lever_m: np.ndarray) -> np.ndarray:
    """``G`` (6, 3k) from contact frames (k, 3, 3) (rows n, t1, t2) and levers (k, 3).

    This function and :func:`contact_jacobian`, :func:`contact_stiffness` evaluate the
    blocks the tick's spatial maps stage is built from
    (:func:`wamqp.model.symbolic.map_block_function`): the formulas exist once.
    """
    k = frame.shape[0]
    x = np.concatenate([np.reshape(frame, -1), np.reshape(lever_m, -1)])
    return map_block("G", x, (6, 3 * k), k=k, d=3)


def contact_jacobian(point_jacobians: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """``J`` (3k, n) from the point Jacobians (k, 3, n) and the frames (k, 3, 3)."""
    k, _, n = point_jacobians.shape
    x = np.concatenate([np.reshape(frame, -1), point_jacobians.reshape(-1)])
    return map_block("J", x, (3 * k, n), k=k, d=3, n=n)


def contact_stiffness(normal_stiffness_n_per_m: float, tangential_stiffness_n_per_m: float,
                      sliding: np.ndarray,
                      slip_direction: np.ndarray | None = None,
                      sliding_mu: np.ndarray | float = 0.0) -> np.ndarray:
    """``K_c`` (3k, 3k): ``diag(k_n, k_t, k_t)`` sticking; sliding contacts (along the unit
    ``slip_direction`` (k, 2) in ``(t1, t2)``, ``f_t = μ̃ f_n d``) get
    ``[[k_n,0,0], [μ̃ k_n d1,0,0], [μ̃ k_n d2,0,0]]``."""
    k = sliding.shape[0]
    mu = np.broadcast_to(np.asarray(sliding_mu, dtype=float), (k,))
    slip = (np.zeros((k, 2)) if slip_direction is None
            else mu[:, None] * np.asarray(slip_direction, dtype=float))
    x = np.concatenate([[normal_stiffness_n_per_m, tangential_stiffness_n_per_m],
                        np.asarray(sliding, dtype=float), slip.reshape(-1)])
    return map_block("Kc", x, (3 * k, 3 * k), k=k, d=3)


def compliant_maps(G: np.ndarray, J: np.ndarray, K: np.ndarray,
                   max_condition: float = 1e8) -> GraspMaps:
    """``H, M, F`` of any twist size (rows of ``G``); flags, never regularises, a
    rank-deficient ``H``. Every solve is LU (sliding makes ``H`` non-symmetric)."""
    rows, n = G.shape[0], J.shape[1]
    GK = G @ K
    H = GK @ G.T
    sv = np.linalg.svd(H, compute_uv=False) if G.shape[1] else np.zeros(rows)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0.0 else float("inf")
    full_rank = bool(np.isfinite(cond) and cond < max_condition)
    M = np.linalg.solve(H, GK @ J) if full_rank else np.zeros((rows, n))
    D = J - G.T @ M
    return GraspMaps(G, J, K, H, M, K @ D, D, full_rank, cond)


def friction_pyramid(facets: int, mu_s: float) -> np.ndarray:
    """Rows ``A`` (m, 3) with ``A (f_n, f_t1, f_t2) ≤ 0`` ⇔ inside the inscribed pyramid."""
    phi = 2.0 * np.pi * np.arange(facets) / facets
    return np.column_stack([np.full(facets, -mu_s * np.cos(np.pi / facets)),
                            np.cos(phi), np.sin(phi)])


def pyramid_rows(contacts: int, facets: int, mu_s: float) -> np.ndarray:
    """Block-diagonal friction rows (m k, 3k) of ``k`` contacts: ``A f ≤ 0``."""
    return np.kron(np.eye(contacts), friction_pyramid(facets, mu_s))


def gravity_wrench(mass_kg: float, gravity_m_s2: np.ndarray,
                   com_offset_m: np.ndarray | None = None) -> np.ndarray:
    """``(m g, c × m g)`` (6,) [N, N·m], ``c`` the centre of mass relative to ``p``."""
    force = float(mass_kg) * np.asarray(gravity_m_s2, dtype=float)
    c = np.zeros(3) if com_offset_m is None else np.asarray(com_offset_m, dtype=float)
    return np.concatenate([force, np.cross(c, force)])


def pose_error(position_m: np.ndarray, rotation: np.ndarray, goal_position_m: np.ndarray,
               goal_rotation: np.ndarray) -> np.ndarray:
    """``e_o = (p − p_g, log(R R_gᵀ)^∨)`` (6,) [m, rad]: world-frame rotation vector."""
    return np.concatenate([np.asarray(position_m) - goal_position_m,
                           pin.log3(np.asarray(rotation) @ np.asarray(goal_rotation).T)])


def pose_weight(length_m: float) -> np.ndarray:
    """``P = diag(1, 1, 1, ℓ², ℓ², ℓ²)`` so metres and radians·ℓ weigh alike."""
    return np.diag([1.0, 1.0, 1.0] + [length_m**2] * 3)


def integrate_pose(position_m: np.ndarray, rotation: np.ndarray,
                   twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose after a world-frame twist increment ``(Δp, Δθ)``: ``R ← exp(Δθ) R``."""
    return (np.asarray(position_m) + twist[:3],
            pin.exp3(np.asarray(twist[3:], dtype=float)) @ rotation)


def quaternion_to_rotation(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(qx, qy, qz, qw)`` (Pinocchio's order)."""
    x, y, z, w = (float(v) for v in quat_xyzw)
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


def squeeze_free_twists(maps: GraspMaps, length_m: float, *, tol: float = 1e-6
                        ) -> np.ndarray:
    """The object twists the grasp allows without changing any contact force: a basis
    (6, d) of ``M ker F`` (every contact of ``maps`` sticking) [m/s, rad/s per unit].

    The joint motions ``u ∈ ker F`` change no contact force; the object then moves with
    ``v_o = M u``. Rotations are scaled by ``ℓ = length_m`` (``S = diag(1,1,1,ℓ,ℓ,ℓ)``)
    so that the columns of ``S v_o`` are orthonormal and a direction counts when its
    singular value of ``S M N`` exceeds ``tol ‖S M‖₂`` (``N`` the basis of ``ker F``).
    ``d`` is the number of squeeze-free object directions: 6 when the grasp can move
    the box anywhere nearby without squeezing, fewer when the contacts pin some.
    """
    S = np.diag([1.0, 1.0, 1.0] + [float(length_m)] * 3)
    N = kernel_basis(maps.F, tol=1e-9)
    scale = float(np.linalg.norm(S @ maps.M, 2))
    if N.shape[1] == 0 or scale == 0.0:
        return np.zeros((6, 0))
    U, s, _ = np.linalg.svd(S @ maps.M @ N, full_matrices=False)
    return np.linalg.solve(S, U[:, s > tol * scale])


def active_maps(kin: Kinematics, geometry: SpatialContactGeometry, active: np.ndarray,
                normal_stiffness_n_per_m: float, tangential_stiffness_n_per_m: float,
                joint_stiffness_nm_per_rad: float) -> GraspMaps:
    """``G, J, K`` of the active (sticking) contacts and their maps."""
    idx = np.nonzero(active)[0]
    frame = geometry.frame[idx]
    G = grasp_matrix(frame, geometry.lever_m[idx])
    J = contact_jacobian(kin.point_jacobian(idx, geometry.link_point_m[idx]), frame)
    Kc = contact_stiffness(normal_stiffness_n_per_m, tangential_stiffness_n_per_m,
                           np.zeros(idx.size, bool))
    return compliant_maps(G, J, series_stiffness(Kc, J, joint_stiffness_nm_per_rad))


def sticking_maps_at(robot: RobotModel, object_geometry: ObjectGeometry, q_rad: np.ndarray,
                     position_m: np.ndarray, rotation: np.ndarray,
                     normal_stiffness_n_per_m: float, tangential_stiffness_n_per_m: float,
                     joint_stiffness_nm_per_rad: float) -> tuple[GraspMaps, np.ndarray]:
    """The maps with every touching contact sticking, and the touching mask (k,)."""
    kin = robot.kinematics(q_rad)
    geo = object_geometry(kin.seg_a_m, kin.seg_b_m, position_m, rotation)
    touching = geo.penetration_m > 0.0
    return active_maps(kin, geo, touching, normal_stiffness_n_per_m,
                       tangential_stiffness_n_per_m, joint_stiffness_nm_per_rad), touching
