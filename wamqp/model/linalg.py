"""Symbolic linear algebra for the tick graph (CasADi SX), sized for generated C.

The solves, Gram products and least squares that the maps, the force estimate and the
field stages share. Each is written for the size of the code it generates as much as
for its numbers: a symbolic solve unrolls into straight-line C, so large systems go
through one shared loop-code call (:func:`solve`), and a Gram product builds each
entry once. Masks are 0/1 floats (no data-dependent branches in the graph).
"""

from __future__ import annotations

import casadi as ca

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


_SOLVE: dict[tuple[int, int], ca.Function] = {}


def solve(A: ca.SX, b: ca.SX) -> ca.SX:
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


def least_squares(A: ca.SX, b: ca.SX, column_mask: ca.SX) -> ca.SX:
    """Least-norm solution of ``A x ≈ b`` over the masked columns; 0 on the others.

    ``x = (AᵀA + εI)⁻¹ Aᵀ b = Aᵀ (AAᵀ + εI)⁻¹ b`` (push-through identity): the smaller
    of the two systems is solved, since the symbolic solve's code grows with its size.
    Masked-out columns of ``A`` are zero, so they add nothing to ``AAᵀ``.
    """
    rows, cols = A.shape
    scale = ca.fmax(ca.sumsqr(A) / cols, TINY)  # trace(AᵀA) / columns
    if rows < cols:
        y = solve(_gram(A) + LSQ_EPS * scale * ca.SX.eye(rows), b)
        return column_mask * (A.T @ y)
    reg = ca.diag(LSQ_EPS * scale * column_mask + (1.0 - column_mask))
    return column_mask * solve(_gram(A.T) + reg, A.T @ b)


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
