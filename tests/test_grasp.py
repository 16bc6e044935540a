"""Grasp maps: identities of M and F, ρ and χ, rank flags, M against the nonlinear statics.

Preload of the default grasp settled in equilibrium: 2.5 N (links 2) and 3.1 N
(links 3); the linear maps ignore the preload's geometric stiffness, so the
finite-difference comparison is held at this low preload.
"""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.model.contacts import capsule_disc_geometry
from wamqp.model.equilibrium import StaticSolver, contact_law
from wamqp.model.grasp import (
    GraspMaps,
    active_maps,
    contact_stiffness,
    incompatibility,
    kernel_basis,
    redundancy_ratio,
    series_stiffness,
    squeeze_metric,
    sticking_maps_at,
    weighted_pinv,
)


def _maps(cfg, robot, eq, mask=None) -> GraspMaps:
    if mask is None:
        return sticking_maps_at(robot, eq.q_rad, eq.object_pose, cfg.object.radius_m,
                                cfg.contacts.normal_stiffness_n_per_m,
                                cfg.contacts.tangential_stiffness_n_per_m,
                                cfg.robot.joint_stiffness_nm_per_rad)
    kin = robot.kinematics(eq.q_rad)
    geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m,
                                eq.object_pose[:2], cfg.object.radius_m)
    k = robot.n_capsules
    return active_maps(kin, geo, mask, np.zeros(k, bool), np.zeros(k),
                       cfg.contacts.normal_stiffness_n_per_m,
                       cfg.contacts.tangential_stiffness_n_per_m,
                       cfg.robot.joint_stiffness_nm_per_rad)


def test_default_grasp_has_four_contacts_and_full_rank(cfg, robot, grasp) -> None:
    touching = grasp.forces_n[:, 0] > 0
    assert [robot.link_names[i] for i in np.nonzero(touching)[0]] == [
        "a_link2", "a_link3", "b_link2", "b_link3"]
    assert grasp.forces_n[touching, 0].min() > 2.0 and grasp.forces_n[:, 0].max() < 3.5
    maps = _maps(cfg, robot, grasp)
    assert maps.full_rank
    # hyperstatic enclosure: exactly one squeeze-free joint direction
    assert kernel_basis(maps.F, 1e-6).shape[1] == 1


def test_internal_forces_are_self_balanced(cfg, robot, grasp) -> None:
    maps = _maps(cfg, robot, grasp)
    assert np.abs(maps.G @ maps.F).max() < 1e-9 * np.abs(maps.F).max()


def test_rigid_contact_motion_is_explained_exactly(cfg, robot, grasp) -> None:
    """If J q̇ = Gᵀ v (the contacts move with the object) then M q̇ = v and F q̇ = 0."""
    maps = _maps(cfg, robot, grasp)
    rng = np.random.default_rng(2)
    # q̇ with J q̇ ∈ range(Gᵀ): solve the least squares [J, −Gᵀ] [q̇; v] = 0 basis
    A = np.hstack([maps.J, -maps.G.T])
    for z in kernel_basis(A, 1e-9).T:
        qd, v = z[:6], z[6:]
        np.testing.assert_allclose(maps.M @ qd, v, atol=1e-9)
        np.testing.assert_allclose(maps.F @ qd, 0.0, atol=1e-7)
    # and for any q̇, J q̇ = GᵀM q̇ + K⁻¹F q̇ with the two parts K-orthogonal
    for _ in range(5):
        qd = rng.normal(size=6)
        rigid = maps.G.T @ maps.M @ qd
        squeeze = np.linalg.solve(maps.K, maps.F @ qd)
        np.testing.assert_allclose(maps.J @ qd, rigid + squeeze, atol=1e-10)
        scale = np.linalg.norm(maps.F @ qd) * np.linalg.norm(rigid)
        assert abs(rigid @ maps.K @ squeeze) < 1e-8 * scale


def test_chi_in_unit_interval_and_one_on_ker_m(cfg, robot, grasp) -> None:
    maps = _maps(cfg, robot, grasp)
    rng = np.random.default_rng(3)
    for _ in range(50):
        chi = incompatibility(rng.normal(size=6), maps.J, maps.K, maps.F)
        assert 0.0 <= chi <= 1.0
    kerM = kernel_basis(maps.M)
    assert kerM.shape[1] == 3
    for u in kerM.T:
        assert incompatibility(u, maps.J, maps.K, maps.F) == pytest.approx(1.0, abs=1e-9)
    # and the squeeze-free direction has χ ≈ 0
    u_free = kernel_basis(maps.F, 1e-6)[:, 0]
    assert incompatibility(u_free, maps.J, maps.K, maps.F) < 1e-6


def test_redundancy_ratio_splits_motion(cfg, robot, grasp) -> None:
    maps = _maps(cfg, robot, grasp)
    W = squeeze_metric(maps.F, maps.K, 1.0)
    P = weighted_pinv(maps.M, W, 0.0) @ maps.M
    np.testing.assert_allclose(P @ P, P, atol=1e-9)  # a projector
    np.testing.assert_allclose(W @ P, (W @ P).T, atol=1e-6 * np.abs(W).max())  # W-orthogonal
    for u in kernel_basis(maps.M).T:
        assert redundancy_ratio(u, P, W) == pytest.approx(1.0, abs=1e-9)
    u_m = P @ np.random.default_rng(4).normal(size=6)
    assert redundancy_ratio(u_m, P, W) < 1e-9


def test_rank_flag_when_contacts_are_removed(cfg, robot, grasp) -> None:
    """With compliant contacts (normal + tangential springs) two contacts already fix the
    disc's three DOF; one contact (two springs) cannot: H is flagged, never regularised."""
    for mask in ([False, True, False, False, False, False], [False] * 6):
        maps = _maps(cfg, robot, grasp, np.array(mask))
        assert not maps.full_rank and not np.any(maps.M)
    assert _maps(cfg, robot, grasp, np.array([False, True, False, False, True, False])).full_rank


def test_series_stiffness_is_the_compliance_sum() -> None:
    rng = np.random.default_rng(5)
    J = rng.normal(size=(8, 6)) * 0.2
    Kc = contact_stiffness(1e4, 5e3, np.zeros(4), np.zeros(4, bool))
    K = series_stiffness(Kc, J, 2000.0)
    expected = np.linalg.inv(np.linalg.inv(Kc) + J @ J.T / 2000.0)
    np.testing.assert_allclose(K, expected, rtol=1e-10)
    # a sliding contact has singular Kc but a well-defined series stiffness
    sliding = np.array([True, False, False, False])
    Ks = contact_stiffness(1e4, 5e3, np.array([0.5, 0, 0, 0]), sliding)
    assert np.isfinite(series_stiffness(Ks, J, 2000.0)).all()


def test_object_motion_map_matches_nonlinear_statics(cfg, robot, grasp) -> None:
    """M against a finite-difference re-solve of the equilibrium (preload 2.5–3.1 N)."""
    maps = _maps(cfg, robot, grasp)
    solver = StaticSolver(robot, contact_law(cfg), tol=1e-12, max_iterations=60)
    h = 1e-6
    M_fd = np.zeros((3, 6))
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        plus = solver.solve(grasp.q_ref_rad + dq, grasp)
        minus = solver.solve(grasp.q_ref_rad - dq, grasp)
        M_fd[:, j] = (plus.object_pose - minus.object_pose) / (2 * h)
    rel = np.linalg.norm(maps.M - M_fd) / np.linalg.norm(M_fd)
    assert rel < 0.02, rel


def test_contact_jacobian_and_grasp_matrix_against_penetration_fd(cfg, robot, grasp) -> None:
    """Normal rows: ``dδ/dq = J_n`` and ``dδ/dx_o = −G_nᵀ`` (δ the penetration).

    The penetration's gradient is the contact's normal velocity, link minus object, so
    finite differences of the geometry check the rows of J and the columns of G that
    the whole method is built on.
    """
    maps = _maps(cfg, robot, grasp)
    q0, x0 = grasp.q_rad, grasp.object_pose
    R = cfg.object.radius_m

    def pen(q: np.ndarray, x: np.ndarray) -> np.ndarray:
        kin = robot.kinematics(q)
        geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m, x[:2], R)
        return geo.penetration_m[grasp.forces_n[:, 0] > 0]

    h = 1e-7
    dq_fd = np.column_stack([(pen(q0 + h * e, x0) - pen(q0 - h * e, x0)) / (2 * h)
                             for e in np.eye(6)])
    np.testing.assert_allclose(dq_fd, maps.J[0::2], atol=1e-7)
    dx_fd = np.column_stack([(pen(q0, x0 + h * e) - pen(q0, x0 - h * e)) / (2 * h)
                             for e in np.eye(3)])
    np.testing.assert_allclose(dx_fd, -maps.G[:, 0::2].T, atol=1e-7)
