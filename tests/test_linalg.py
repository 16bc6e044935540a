"""wamqp.model.linalg (the tick graph's symbolic linear algebra) against numpy.

Its solve by blocks and loop-code product, the masked least norm, the adjugate.

The tick graph's large solves split a block-diagonal pattern (two arms: Baxter's
``K_θ + Jᵀ K_c J`` and ``K``) into blocks, and its large products are calls to sparse
loops; both must give numpy's results, keep the structural zeros a block-diagonal
system implies, and compile into the same generated C as the rest of the tick.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wamqp.model.linalg import (
    LOOP_PRODUCT_FLOPS,
    LOOP_SOLVE_SIZE,
    LSQ_EPS,
    adjugate3,
    least_squares,
    norm1,
    pairs,
    product,
    smoothstep,
    solve,
    symmetric_product,
)


def _block_pattern(sizes: list[int], perm: np.ndarray) -> np.ndarray:
    """0/1 mask of a block-diagonal matrix with dense blocks, rows/columns permuted."""
    n = sum(sizes)
    mask = np.zeros((n, n))
    start = 0
    for s in sizes:
        mask[start:start + s, start:start + s] = 1.0
        start += s
    return mask[np.ix_(perm, perm)]


@pytest.mark.parametrize("sizes", [[3, 4], [10, 12], [7, 7], [2, 11, 1]])
def test_solve_by_blocks_is_numpy_solve_and_keeps_the_zeros(sizes: list[int]) -> None:
    """A block-diagonal system (its rows permuted: blocks are found from the pattern, not
    assumed contiguous), small blocks unrolled, large ones (≥ LOOP_SOLVE_SIZE) loop
    calls; the right-hand side zero on one block gives a structural zero there."""
    rng = np.random.default_rng(sum(sizes))
    n, m = sum(sizes), 5
    perm = rng.permutation(n)
    mask = _block_pattern(sizes, perm)
    A_num = mask * rng.normal(size=(n, n)) + 3.0 * np.eye(n)
    b_num = rng.normal(size=(n, m))
    block = np.nonzero(mask[:, 0])[0]  # the rows of row 0's block
    b_num[block, 1] = 0.0
    A_sym = ca.SX.sym("A", n, n)
    # constant zeros where the pattern is empty: what sparsify drops (as in the maps)
    A = ca.SX(n, n)
    for i, j in zip(*np.nonzero(mask), strict=True):
        A[i, j] = A_sym[i, j]
    A = ca.densify(A)
    b = ca.SX(b_num.shape[0], m)
    b_sym = ca.SX.sym("b", n, m)
    for i, j in zip(*np.nonzero(b_num), strict=True):
        b[i, j] = b_sym[i, j]
    x = solve(A, b)
    assert x.sparsity().nnz() < n * m  # column 1 on the first block is a structural 0
    assert not any(x.sparsity().has_nz(int(i), 1) for i in block)
    f = ca.Function("f", [A_sym, b_sym], [ca.densify(x)])
    got = np.asarray(f(A_num, b_num))
    np.testing.assert_allclose(got, np.linalg.solve(A_num, b_num), rtol=1e-10, atol=1e-12)
    loops = max(sizes) >= LOOP_SOLVE_SIZE
    assert any("wamqp_solve_" in name for name in _called(f)) == loops


def _called(f: ca.Function) -> list[str]:
    """Names of the functions the generated C of ``f`` defines (its call nodes)."""
    cg = ca.CodeGenerator("t.c", {"with_header": False})
    cg.add(f)
    src = cg.dump()
    return [line.split(":")[0][3:] for line in src.splitlines() if line.startswith("/* ")]


def test_solve_of_one_block_is_the_dense_solve() -> None:
    rng = np.random.default_rng(3)
    n = 12
    A_num, b_num = rng.normal(size=(n, n)) + 4.0 * np.eye(n), rng.normal(size=(n, 2))
    A, b = ca.SX.sym("A", n, n), ca.SX.sym("b", n, 2)
    f = ca.Function("f", [A, b], [solve(A, b)])
    np.testing.assert_allclose(np.asarray(f(A_num, b_num)), np.linalg.solve(A_num, b_num),
                               rtol=1e-10)


@pytest.mark.parametrize("shape", [(3, 4, 2), (24, 24, 14), (14, 24, 14)])
def test_product_is_numpy_product(shape: tuple[int, int, int]) -> None:
    """Small products stay SX; large ones (≥ LOOP_PRODUCT_FLOPS multiplications of
    structural nonzeros) are loop calls that skip the constant zeros (a block-diagonal
    factor) and give numpy's product."""
    r, k, c = shape
    rng = np.random.default_rng(r * k * c)
    A_sym, B_sym = ca.SX.sym("A", r, k), ca.SX.sym("B", k, c)
    mask = rng.random((r, k)) < 0.5
    A = ca.SX.zeros(r, k)  # dense, with constant zeros: sparsify's job
    for i, j in zip(*np.nonzero(mask), strict=True):
        A[i, j] = A_sym[i, j]
    f = ca.Function("f", [A_sym, B_sym], [ca.densify(product(A, B_sym))])
    A_num, B_num = rng.normal(size=(r, k)), rng.normal(size=(k, c))
    np.testing.assert_allclose(np.asarray(f(A_num, B_num)), (mask * A_num) @ B_num,
                               rtol=1e-12, atol=1e-12)
    loops = int(mask.sum()) * c >= LOOP_PRODUCT_FLOPS
    assert any("wamqp_product_" in name for name in _called(f)) == loops


def _evaluate(builder, *values: np.ndarray) -> np.ndarray:
    syms = [ca.SX.sym(f"a{i}", *np.atleast_2d(v).shape) for i, v in enumerate(values)]
    f = ca.Function("f", syms, [builder(*syms)])
    return np.asarray(f(*[np.atleast_2d(v) for v in values]), dtype=float)


@pytest.mark.parametrize("n", [3, LOOP_SOLVE_SIZE - 1, LOOP_SOLVE_SIZE, 12])
def test_solve_matches_numpy_on_both_sides_of_the_loop_size(n: int) -> None:
    # below LOOP_SOLVE_SIZE the solve is unrolled, from it on a QR call node
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, n)) + n * np.eye(n)
    b = rng.normal(size=(n, 2))
    np.testing.assert_allclose(_evaluate(solve, A, b), np.linalg.solve(A, b), rtol=1e-10,
                               atol=1e-12)


@pytest.mark.parametrize("n", [3, LOOP_SOLVE_SIZE, 14])
def test_spd_solve_is_numpy_solve_through_an_ldl_call(n: int) -> None:
    # a symmetric positive definite system, as the field's W = I + λ Q: LDLᵀ from the
    # loop size on (one triangle read), the same answer as numpy's LU
    rng = np.random.default_rng(100 + n)
    B = rng.normal(size=(n, n))
    A = np.eye(n) + 3.0 * B @ B.T
    b = rng.normal(size=(n, 7))
    A_s, b_s = ca.SX.sym("A", n, n), ca.SX.sym("b", n, 7)
    f = ca.Function("f", [A_s, b_s], [solve(A_s, b_s, spd=True)])
    np.testing.assert_allclose(np.asarray(f(A, b)), np.linalg.solve(A, b), rtol=1e-10,
                               atol=1e-12)
    names = _called(f)
    assert any(name.startswith("wamqp_ldl_") for name in names) == (n >= LOOP_SOLVE_SIZE)
    assert not any(name.startswith("wamqp_solve_") for name in names)


@pytest.mark.parametrize("shape", [(4, 9), (9, 4)], ids=["wide", "tall"])
def test_least_squares_is_the_masked_least_norm_solution(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    rows, cols = shape
    A = rng.normal(size=shape)
    mask = np.ones(cols)
    mask[[1, cols - 2]] = 0.0
    A_masked = A * mask  # the callers zero the masked-out columns
    b = rng.normal(size=(rows, 1))
    x = _evaluate(lambda a, bb, m: least_squares(a, bb, m), A_masked, b, mask[:, None])
    reference = np.linalg.lstsq(A_masked[:, mask > 0], b, rcond=None)[0]
    np.testing.assert_allclose(x[mask > 0], reference, rtol=1e-5, atol=1e-6)
    assert np.all(x[mask == 0] == 0.0)
    # the Tikhonov term is what separates the two, and it is tiny at this scale
    assert LSQ_EPS < 1e-6


def test_adjugate3_and_norm1() -> None:
    rng = np.random.default_rng(3)
    H = rng.normal(size=(3, 3))
    adj = _evaluate(adjugate3, H)
    np.testing.assert_allclose(H @ adj, np.linalg.det(H) * np.eye(3), atol=1e-12)
    assert _evaluate(norm1, H).item() == pytest.approx(np.linalg.norm(H, 1))


def test_smoothstep_is_a_c1_ramp_and_pairs_repeats_each_mask() -> None:
    xs = np.array([-1.0, 0.0, 0.25, 0.5, 1.0, 2.0])
    ramp = np.array([_evaluate(lambda x: smoothstep(x, 0.0, 1.0), np.array([[x]])).item()
                     for x in xs])
    np.testing.assert_allclose(ramp, [0.0, 0.0, 0.15625, 0.5, 1.0, 1.0])
    mask = np.array([[1.0], [0.0], [1.0]])
    np.testing.assert_array_equal(_evaluate(lambda m: pairs(m, 3), mask).ravel(),
                                  [1, 1, 1, 0, 0, 0, 1, 1, 1])


def test_symmetric_product_is_the_upper_triangle_of_the_product_mirrored() -> None:
    rng = np.random.default_rng(11)
    D = rng.normal(size=(24, 14))
    B = rng.normal(size=(24, 24))
    K = B @ B.T
    F = K @ D
    got = _evaluate(symmetric_product, F, D)
    np.testing.assert_allclose(got, D.T @ K @ D, rtol=1e-10, atol=1e-9)
    assert np.array_equal(got, got.T)
    # only one triangle is read: a non-symmetric product is not reproduced
    C = rng.normal(size=(24, 14))
    got_c = _evaluate(symmetric_product, C, D)
    np.testing.assert_allclose(np.triu(got_c), np.triu(C.T @ D), rtol=1e-12, atol=1e-12)
    assert not np.allclose(got_c, C.T @ D)
