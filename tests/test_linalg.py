"""wamqp.model.linalg (the tick graph's symbolic linear algebra) against numpy."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wamqp.model.linalg import (
    LOOP_SOLVE_SIZE,
    LSQ_EPS,
    adjugate3,
    least_squares,
    norm1,
    pairs,
    smoothstep,
    solve,
)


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
