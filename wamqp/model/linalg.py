"""Symbolic linear algebra for the tick graph (CasADi SX), sized for generated C.

The solves, Gram products and least squares that the maps, the force estimate and the
field stages share. Each is written for the size of the code it generates as much as
for its numbers: a symbolic solve unrolls into straight-line C, so large systems go
through one shared loop-code call (:func:`solve`), and a Gram product builds each
entry once. Masks are 0/1 floats (no data-dependent branches in the graph).
"""

from __future__ import annotations

import hashlib

import casadi as ca
import numpy as np

TINY = 1e-12


#: Relative Tikhonov weight of the force least-squares solves (see ``forces``).
LSQ_EPS = 1e-8


def smoothstep(x: ca.SX, low: float, high: float) -> ca.SX:
    """C¹ ramp: 0 below ``low``, 1 above ``high`` (as :func:`wamqp.field.fields.smoothstep`)."""
    s = ca.fmin(ca.fmax((x - low) / (high - low), 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def pairs(mask: ca.SX, d: int = 2) -> ca.SX:
    """``(m_0, m_0, m_1, m_1, …)``: a per-contact mask on the stacked pairs (``d`` each)."""
    return ca.vec(ca.repmat(mask.T, d, 1))


#: Systems of this size and larger are solved by a call node (see :func:`solve`).
LOOP_SOLVE_SIZE = 9


_SOLVE: dict[tuple[int, int, str], ca.Function] = {}


def solve(A: ca.SX, b: ca.SX, *, spd: bool = False) -> ca.SX:
    """``A⁻¹ b`` for a square ``A`` (n×n) and ``b`` (n×m).

    ``A``'s structural pattern (its constant zeros dropped) is split into its
    connected blocks — two arms on separate chains give a block-diagonal
    ``K_θ + Jᵀ K_c J`` and ``K`` — and each block is solved on its own (exactly the same
    solution: a block-diagonal system decouples), for the columns of ``b`` that are not
    zero on it; what no block reaches stays a structural zero of the result, so the
    products after it skip it too.

    A block from ``n = LOOP_SOLVE_SIZE`` on is one SX call node to an MX function
    solving with CasADi's ``qr`` linear solver (Householder QR on the dense pattern),
    ``never_inline`` and cached per ``(n, m)``: its generated C is CasADi's loop code,
    shared by every solve of that shape. ``ca.solve`` on SX unrolls the elimination
    into O(n³) straight-line instructions per solve (a 12×12 system with 6 columns:
    ≈ 6 500), and the generated tick's size is what a real tick pays for, reloading it
    into a cold instruction cache (docs/performance.md, issue 9). Below that size the
    unrolled code is small and faster than the loops (and the call's copies of its
    arguments).

    ``spd``: the caller guarantees ``A`` symmetric positive definite (a Gram matrix plus
    a ridge, ``I + λ Q`` with ``Q ⪰ 0``); the loop call then factors it with CasADi's
    ``ldl`` (LDLᵀ, ≈ n³/3 multiply-adds against Householder QR's ≈ 2n³/3, and no
    orthogonal factor to apply to ``b``). It reads only one triangle of ``A``, so a
    non-symmetric ``A`` gives a wrong answer: leave ``spd`` off where a sliding
    contact's non-symmetric stiffness can reach ``A``.
    """
    n, m = A.shape[0], b.shape[1]
    blocks = _blocks(ca.sparsify(A).sparsity())
    if len(blocks) == 1:
        return _solve_dense(A, b, spd=spd)
    bs = ca.sparsify(b)
    x = ca.SX(n, m)
    for rows in blocks:
        b_rows = bs[rows, :]
        cols = [j for j in range(m) if b_rows[:, j].nnz() > 0]
        if cols:
            x[rows, cols] = _solve_dense(A[rows, rows], b_rows[:, cols], spd=spd)
    return x


def _blocks(sp: ca.Sparsity) -> list[list[int]]:
    """The connected components of a square pattern (rows i, j joined by an entry
    ``(i, j)`` or ``(j, i)``), each as its sorted indices, ordered by their first."""
    parent = list(range(sp.size1()))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    rows, cols = sp.get_triplet()
    for i, j in zip(rows, cols, strict=True):
        parent[root(i)] = root(j)
    groups: dict[int, list[int]] = {}
    for i in range(sp.size1()):
        groups.setdefault(root(i), []).append(i)
    return sorted(groups.values())


def _solve_dense(A: ca.SX, b: ca.SX, *, spd: bool = False) -> ca.SX:
    n, m = A.shape[0], b.shape[1]
    if n < LOOP_SOLVE_SIZE:
        return ca.solve(A, b)
    method = "ldl" if spd else "qr"
    f = _SOLVE.get((n, m, method))
    if f is None:
        A_mx, b_mx = ca.MX.sym("A", n, n), ca.MX.sym("b", n, m)
        name = f"wamqp_{'ldl' if spd else 'solve'}_{n}x{m}"
        f = ca.Function(name, [A_mx, b_mx], [ca.solve(A_mx, b_mx, method)],
                        ["A", "b"], ["x"], {"never_inline": True})
        _SOLVE[(n, m, method)] = f
    return f(ca.densify(A), ca.densify(b))


#: Products with at least this many multiplications (of structural nonzeros) are one
#: call node to a sparse loop (see :func:`product`).
LOOP_PRODUCT_FLOPS = 1000


_PRODUCT: dict[tuple, ca.Function] = {}


def product(A: ca.SX, B: ca.SX) -> ca.SX:
    """``A B``, as loop code when it is large.

    Below ``LOOP_PRODUCT_FLOPS`` multiplications the SX product itself (straight-line
    code, constant zeros simplified away). From there on, one SX call node to an MX
    ``mtimes`` of the operands' structural patterns (constant zeros dropped),
    ``never_inline`` and cached per pair of patterns: its generated C is CasADi's
    sparse product loop over a few constant index arrays instead of one instruction
    per multiply-add, so the tick's code stays small enough to stay in cache
    (docs/performance.md, Baxter), and the structural zeros are still skipped.
    """
    As, Bs = ca.sparsify(A), ca.sparsify(B)
    spa, spb = As.sparsity(), Bs.sparsity()
    col_nnz = np.diff(np.asarray(spa.colind()))
    row_nnz = np.bincount(np.asarray(spb.row(), dtype=int), minlength=spb.size1())
    if int(col_nnz @ row_nnz) < LOOP_PRODUCT_FLOPS:
        return A @ B
    key = (spa.shape, tuple(spa.colind()), tuple(spa.row()), spb.shape,
           tuple(spb.colind()), tuple(spb.row()))
    f = _PRODUCT.get(key)
    if f is None:
        A_mx, B_mx = ca.MX.sym("A", spa), ca.MX.sym("B", spb)
        # named by the patterns, so the generated source (the library's cache key) does
        # not depend on what else this process built first
        name = hashlib.sha256(repr(key).encode()).hexdigest()[:16]
        f = ca.Function(f"wamqp_product_{name}", [A_mx, B_mx], [A_mx @ B_mx],
                        ["A", "B"], ["AB"], {"never_inline": True})
        _PRODUCT[key] = f
    return f(As, Bs)


def symmetric_product(A: ca.SX, B: ca.SX) -> ca.SX:
    """``Aᵀ B`` for a product the caller knows is symmetric (``Dᵀ K D`` as ``Fᵀ D`` with
    ``F = K D``, ``K`` symmetric): each entry of the upper triangle once, mirrored —
    ``n(n+1)/2`` dot products of straight-line code instead of the ``n²`` of a full
    product (Baxter's 14×14 squeeze form from 24×14 factors: 2 520 multiply-adds
    against the sparse loop's 4 704; the force least squares' Gram matrices too, where
    ``A @ A.T`` on SX builds both triangles: 2 052 against 1 224 instructions for the
    forces stage's 9×12). The result is exactly symmetric, with the upper triangle's
    rounding."""
    cols = A.shape[1]
    P = ca.SX(cols, cols)
    for i in range(cols):
        for j in range(i, cols):
            P[i, j] = P[j, i] = ca.dot(A[:, i], B[:, j])
    return P


def least_squares(A: ca.SX, b: ca.SX, column_mask: ca.SX) -> ca.SX:
    """Least-norm solution of ``A x ≈ b`` over the masked columns; 0 on the others.

    ``x = (AᵀA + εI)⁻¹ Aᵀ b = Aᵀ (AAᵀ + εI)⁻¹ b`` (push-through identity): the smaller
    of the two systems is solved, since the symbolic solve's code grows with its size.
    Masked-out columns of ``A`` are zero, so they add nothing to ``AAᵀ``.
    """
    rows, cols = A.shape
    scale = ca.fmax(ca.sumsqr(A) / cols, TINY)  # trace(AᵀA) / columns
    if rows < cols:
        y = solve(symmetric_product(A.T, A.T) + LSQ_EPS * scale * ca.SX.eye(rows), b,
                  spd=True)
        return column_mask * (A.T @ y)
    reg = ca.diag(LSQ_EPS * scale * column_mask + (1.0 - column_mask))
    return column_mask * solve(symmetric_product(A, A) + reg, A.T @ b, spd=True)


def adjugate3(H: ca.SX) -> ca.SX:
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


def norm1(A: ca.SX) -> ca.SX:
    """Matrix 1-norm (largest absolute column sum)."""
    return ca.mmax(ca.sum1(ca.fabs(A)))


def sel(m: ca.SX, value: ca.SX | float, off: float) -> ca.SX:
    return ca.if_else(m > 0.5, value, off)
