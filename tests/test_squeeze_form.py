"""The squeeze form ``Fᵀ K_s⁻¹ F`` where ``K_s`` is singular: a spatial sliding contact.

A sliding contact in 3-D has no stiffness along the tangent across its slip, so the
symmetric part of the series stiffness is singular there by construction, and ``F`` has
no row in that direction. The form must be the pseudo-inverse's, and finite in the
generated C as well as in CasADi's own evaluation (the C QR on the exactly singular
system gave NaN: Baxter on stock MuJoCo held with ``solver_failure`` at its first
sliding contact). Reference: numpy's pseudo-inverse.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from wamqp.control.native import CFunction, build_library
from wamqp.field.graph import metric_functions, squeeze_switch

K_N, K_T, K_THETA = 10000.0, 5000.0, 800.0


def _scenario(seed: int, sliding: bool = True
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Three 3-D contacts (9 rows: the solve's loop-code size), the second sliding;
    ``(F, K, mask, D)``."""
    rng = np.random.default_rng(seed)
    k, n = 3, 7
    Kc = np.zeros((3 * k, 3 * k))
    for i in range(k):
        b = np.diag([K_N, K_T, K_T])
        if i == 1 and sliding:  # sliding: k_n in the normal column, friction μ̃ d along the tangents
            d = rng.normal(size=2)
            d /= np.linalg.norm(d)
            b = np.zeros((3, 3))
            b[0, 0] = K_N
            b[1:, 0] = 0.56 * d * K_N
        Kc[3 * i:3 * i + 3, 3 * i:3 * i + 3] = b
    J = rng.normal(scale=0.3, size=(3 * k, n))
    K = Kc - Kc @ J @ np.linalg.solve(K_THETA * np.eye(n) + J.T @ Kc @ J, J.T @ Kc)
    D = rng.normal(scale=0.3, size=(3 * k, n))
    return K @ D, K, np.ones(3 * k), D


def _reference(F: np.ndarray, K: np.ndarray) -> np.ndarray:
    Ks = 0.5 * (K + K.T)
    return F.T @ np.linalg.pinv(Ks, rcond=1e-10) @ F


def test_the_symmetric_stiffness_of_a_sliding_spatial_contact_is_singular() -> None:
    _, K, _, _ = _scenario(0)
    Ks = 0.5 * (K + K.T)
    assert np.linalg.matrix_rank(Ks, tol=1e-9 * np.abs(Ks).max()) == Ks.shape[0] - 1


def test_casadi_evaluation_is_the_pseudo_inverse_form() -> None:
    for seed in range(5):
        F, K, mask, _ = _scenario(seed)
        form, _ = metric_functions(F.shape[0], F.shape[1])
        Q = np.asarray(form(F, K, mask), dtype=float)
        ref = _reference(F, K)
        np.testing.assert_allclose(Q, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


def test_generated_c_is_finite_and_the_pseudo_inverse_form(tmp_path) -> None:
    F, K, mask, _ = _scenario(0)
    form, _ = metric_functions(F.shape[0], F.shape[1])
    lib = ctypes.PyDLL(str(build_library([form], cache_dir=tmp_path)))
    # CasADi's C takes column-major dense buffers
    ins = [np.ascontiguousarray(a.T.ravel()) for a in (F, K)] + [mask.copy()]
    out = np.zeros(F.shape[1] ** 2)
    assert CFunction(lib, form, ins, [out])() == 0
    Q = out.reshape(F.shape[1], F.shape[1]).T
    assert np.all(np.isfinite(Q))
    ref = _reference(F, K)
    np.testing.assert_allclose(Q, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())


def test_the_switch_is_the_form_with_and_without_sliding() -> None:
    """``squeeze_switch``: branch 0 (no contact slides) is ``Fᵀ D`` with no solve, the
    form of a symmetric ``K``; branch 1 the general form — each the pseudo-inverse
    reference of its scenario; and branch 0 is wrong (not symmetric ``K``) where a
    contact slides, which is why the tick switches on ``sliding``."""
    for seed in range(3):
        F, K, mask, D = _scenario(seed, sliding=False)
        switch = squeeze_switch(F.shape[0], F.shape[1])
        ref = _reference(F, K)
        for which in (0, 1):
            Q = np.asarray(switch(which, F, K, mask, D), dtype=float)
            np.testing.assert_allclose(Q, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
        F, K, mask, D = _scenario(seed)
        ref = _reference(F, K)
        Q = np.asarray(switch(1, F, K, mask, D), dtype=float)
        np.testing.assert_allclose(Q, ref, rtol=1e-6, atol=1e-6 * np.abs(ref).max())
        assert np.abs(np.asarray(switch(0, F, K, mask, D)) - ref).max() > 1e-3 * np.abs(ref).max()


def test_the_form_is_positive_semidefinite_with_a_contact_sliding() -> None:
    """The field factors ``W = I + λ Q`` by LDLᵀ (``linalg.solve(spd=True)``), which needs
    ``W`` positive definite: ``Q = Dᵀ K D`` is, with every contact sticking; with one
    sliding, ``K_s`` is indefinite or singular, yet the sliding block contributes
    ``(a, c) K_s,i⁻¹ (a, c)ᵀ = 0`` along its only force direction, so ``Q ⪰ 0`` still
    (to rounding), and the generated LDLᵀ solve of ``W`` is numpy's."""
    from wamqp.field.graph import field_velocity_function

    for seed in range(10):
        F, K, mask, D = _scenario(seed)
        Q = np.asarray(squeeze_switch(F.shape[0], F.shape[1])(1, F, K, mask, D), dtype=float)
        eig = np.linalg.eigvalsh(0.5 * (Q + Q.T))
        # ⪰ 0 up to the form's regularisation (SQUEEZE_EPS): ≈ 1e-5 of ≈ 5e3 here
        assert eig.min() > -1e-7 * eig.max(), seed
        assert np.linalg.eigvalsh(np.eye(F.shape[1]) + Q).min() > 0.99, seed  # W, λ = 1
    n = F.shape[1]
    W = np.eye(n) + 1.0 * Q
    rng = np.random.default_rng(1)
    M, a = rng.normal(size=(6, n)), rng.normal(size=n)
    f = field_velocity_function(n, twist=6)
    out = f(a, 1.0, M, W, 1.0, 1.0, 0.3, 0.6, 1e-6, 2.0)
    u0 = -a
    Winv_Mt = np.linalg.solve(W, M.T)
    P_m = np.linalg.solve(M @ Winv_Mt + 1e-6 * np.eye(6), Winv_Mt.T).T @ M
    np.testing.assert_allclose(np.asarray(out[1]).ravel(), u0, rtol=1e-12)
    # the projection the solve feeds: ρ from u0's part outside M_W⁺ M, in W's metric
    u0r = u0 - P_m @ u0
    rho = np.sqrt(max(u0r @ W @ u0r, 0.0) / (u0 @ W @ u0))
    assert float(out[2]) == pytest.approx(rho, rel=1e-8)
