"""The contact model's formulas, written once, as CasADi expressions.

The building blocks that the tick's stages (:mod:`wamqp.control.stages`), the compiled
quasi-static residual (:func:`wamqp.model.equilibrium.build_residual_function`) and the
numpy-facing model API (:func:`wamqp.model.contacts.capsule_disc_geometry`, which
evaluates :func:`capsule_disc_function`) share. Each formula exists here once; the
others build on these expressions or evaluate a ``ca.Function`` made of them.

Planar capsule–disc contact (segment ``a→b``, capsule radius ``r``, disc centre
``p_o``, disc radius ``R``), lengths in m:

- closest point ``s* = a + s (b − a)``, ``s = clip((p_o − a)·(b − a) / max(‖b − a‖², ε),
  0, 1)``; ``dist = ‖p_o − s*‖``;
- normal ``n = (p_o − s*) / dist`` (link → object); at ``dist < ε`` (no defined normal)
  the segment's left normal ``(−Δy, Δx) / max(‖b − a‖, ε)`` keeps it finite;
- tangent ``t = rot90(n) = (−n_y, n_x)``; penetration ``δ = R + r − dist``;
- link witness point ``c = s* + r n``; object lever ``−R n``.

Contact law (the quasi-static plant's, :mod:`wamqp.model.equilibrium`): ``f_n = k_n
max(δ, 0)`` [N], the tangential spring's free force capped at the friction cone,
``f_t = clip(f_t,free, −μ f_n, μ f_n)``, slipping when ``|f_t,free| > μ f_n``.

Wrench column of a contact axis ``a`` at lever ``r``: ``(a, r × a)`` (planar: the
z-component ``r_x a_y − r_y a_x``), a column of ``G``; the rows ``aᵀ J_p`` of ``J``;
contact stiffness block ``K_c,i``: sticking ``diag(k_n, k_t, …)``, sliding
``[[k_n, 0], [μ̃ k_n, 0]]`` in the plane (``μ̃ = μ sign f_t``), ``μ̃ d k_n`` down the
normal column in 3-D.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

#: Below this a length (squared or not) counts as zero [m, m²].
TINY = 1e-12


@dataclass
class CapsuleDisc:
    """The capsule–disc geometry of one contact, as expressions (see module docstring)."""

    penetration: ca.SX  # δ [m]
    normal: ca.SX  # 2×1
    tangent: ca.SX  # 2×1
    link_point: ca.SX  # 2×1 witness point on the link surface [m]
    lever: ca.SX  # 2×1 object point − object centre [m]
    distance: ca.SX  # centre-to-segment distance [m]


def cross2(u: ca.SX, v: ca.SX) -> ca.SX:
    """z-component of the planar cross product ``u × v``."""
    return u[0] * v[1] - u[1] * v[0]


def capsule_disc(a: ca.SX, b: ca.SX, capsule_radius: ca.SX | float, center: ca.SX,
                 disc_radius: ca.SX | float) -> CapsuleDisc:
    """Closest-point geometry of one capsule (segment ``a→b``, 2×1 each) and a disc."""
    ab = b - a
    s = ca.fmin(ca.fmax(ca.dot(center - a, ab) / ca.fmax(ca.dot(ab, ab), TINY), 0.0), 1.0)
    closest = a + s * ab
    dv = center - closest
    dist = ca.sqrt(ca.dot(dv, dv))
    # a disc centre exactly on the segment: the segment's left normal keeps it finite
    degenerate = dist < TINY
    left = ca.vertcat(-ab[1], ab[0]) / ca.fmax(ca.norm_2(ab), TINY)
    nrm = ca.if_else(degenerate, left, dv / ca.if_else(degenerate, 1.0, dist))
    return CapsuleDisc(penetration=disc_radius + capsule_radius - dist, normal=nrm,
                       tangent=ca.vertcat(-nrm[1], nrm[0]),
                       link_point=closest + capsule_radius * nrm, lever=-disc_radius * nrm,
                       distance=dist)


_CAPSULE_DISC: dict[int, ca.Function] = {}


def capsule_disc_function(k: int) -> ca.Function:
    """:func:`capsule_disc` of ``k`` capsules and one disc as a ``ca.Function`` (cached).

    One flat vector in, one out (the cheapest call from numpy), both in numpy's
    row-major order: ``x = (a (k×2), b (k×2), r (k), center (2), R)`` →
    ``y = (penetration (k), normal (k×2), tangent (k×2), link_point (k×2),
    lever (k×2))``. What :func:`wamqp.model.contacts.capsule_disc_geometry` evaluates.
    """
    cached = _CAPSULE_DISC.get(k)
    if cached is not None:
        return cached
    x = ca.SX.sym("x", 5 * k + 3)
    center, R = x[5 * k:5 * k + 2], x[5 * k + 2]
    pieces: list[list[ca.SX]] = [[] for _ in range(5)]
    for i in range(k):
        g = capsule_disc(x[2 * i:2 * i + 2], x[2 * k + 2 * i:2 * k + 2 * i + 2], x[4 * k + i],
                         center, R)
        for slot, value in enumerate((g.penetration, g.normal, g.tangent, g.link_point,
                                      g.lever)):
            pieces[slot].append(value)
    f = ca.Function("wamqp_capsule_disc", [x],
                    [ca.densify(ca.vertcat(*(v for p in pieces for v in p)))], ["x"], ["y"])
    _CAPSULE_DISC[k] = f
    return f


def wrench_column(axis: ca.SX, lever: ca.SX) -> ca.SX:
    """``(a, r × a)``: the object wrench of a unit force along ``axis`` at ``lever``
    (3×1 in the plane, 6×1 in 3-D) — one column of the grasp matrix ``G``."""
    moment = cross2(lever, axis) if axis.numel() == 2 else ca.cross(lever, axis)
    return ca.vertcat(axis, moment)


def jacobian_rows(axes: list[ca.SX], point_jacobian: ca.SX) -> ca.SX:
    """``[a₁ … a_d]ᵀ J_p`` (d×n): one contact's rows of the contact Jacobian ``J``."""
    return ca.vertcat(*(a.T @ point_jacobian for a in axes))


def stiffness_block(normal_stiffness: ca.SX | float, tangential_stiffness: ca.SX | float,
                    sliding: ca.SX, slip: list[ca.SX]) -> ca.SX:
    """``K_c,i`` (d×d, ``d = 1 + len(slip)``) [N/m]: sticking ``diag(k_n, k_t, …)``;
    sliding (``sliding`` = 1) ``k_n`` in the normal column only, ``K[j, 0] = slip_j k_n``
    with ``slip`` the friction ``μ̃ d`` along the tangents (planar: ``μ̃ = μ sign f_t``)."""
    d = 1 + len(slip)
    block = ca.SX.zeros(d, d)
    block[0, 0] = normal_stiffness
    for j, slip_j in enumerate(slip, start=1):
        block[j, j] = (1.0 - sliding) * tangential_stiffness
        block[j, 0] = sliding * slip_j * normal_stiffness
    return block


_MAP_BLOCKS: dict[tuple[str, int, int, int], ca.Function] = {}


def map_block_function(kind: str, k: int, d: int, n: int = 0) -> ca.Function:
    """``G``, ``J`` or ``K_c`` of ``k`` contacts with ``d``-axis frames as a ``ca.Function``
    of one flat vector (numpy row-major order in and out; cached), for the numpy model
    API (:mod:`wamqp.model.grasp`, :mod:`wamqp.model.spatial_maps`):

    - ``"G"``: ``(frame (k×d×d, rows the axes), lever (k×d)) → G`` (w × dk), columns
      :func:`wrench_column`;
    - ``"J"``: ``(frame, point Jacobians (k×d×n)) → J`` (dk × n), rows :func:`jacobian_rows`;
    - ``"Kc"``: ``(k_n, k_t, sliding (k), slip (k×(d−1))) → K_c`` (dk × dk), blocks
      :func:`stiffness_block`.
    """
    key = (kind, k, d, n)
    cached = _MAP_BLOCKS.get(key)
    if cached is not None:
        return cached
    sym = ca.SX.sym
    frame = sym("frame", k * d * d)
    axes = [[frame[d * (d * i + j):d * (d * i + j) + d] for j in range(d)] for i in range(k)]
    if kind == "G":
        lever = sym("lever", k * d)
        x = ca.vertcat(frame, lever)
        out = ca.horzcat(*(wrench_column(a, lever[d * i:d * i + d])
                           for i in range(k) for a in axes[i]))
    elif kind == "J":
        jac = sym("point_jacobians", k * d * n)
        x = ca.vertcat(frame, jac)
        out = ca.vertcat(*(jacobian_rows(axes[i], ca.reshape(
            jac[d * n * i:d * n * (i + 1)], n, d).T) for i in range(k)))
    elif kind == "Kc":
        x = sym("x", 2 + k + k * (d - 1))
        kn, kt, sliding, slip = x[0], x[1], x[2:2 + k], x[2 + k:]
        out = ca.diagcat(*(stiffness_block(kn, kt, sliding[i], [
            slip[(d - 1) * i + j] for j in range(d - 1)]) for i in range(k)))
    else:
        raise ValueError(f"unknown map block {kind!r}")
    f = ca.Function(f"wamqp_{kind}_block", [x], [ca.vec(ca.densify(out).T)], ["x"], ["y"])
    _MAP_BLOCKS[key] = f
    return f


_LOCAL = threading.local()


def evaluate(f: ca.Function, x: np.ndarray) -> np.ndarray:
    """``f(x)`` of a function of one dense flat input and output, as a new numpy array.

    Through CasADi's buffer API (the numeric evaluation bound to numpy memory, ≈1 µs
    of call overhead instead of the ≈30 µs of converting arguments to and from ``DM``:
    the quasi-static plant evaluates these on every step). One buffer per function and
    thread, so concurrent callers never share memory.
    """
    buffers = getattr(_LOCAL, "buffers", None)
    if buffers is None:
        buffers = _LOCAL.buffers = {}
    entry = buffers.get(id(f))
    if entry is None:
        x_buf, y_buf = np.zeros(f.nnz_in(0)), np.zeros(f.nnz_out(0))
        buf, run = f.buffer()
        buf.set_arg(0, memoryview(x_buf))
        buf.set_res(0, memoryview(y_buf))
        entry = buffers[id(f)] = (f, buf, run, x_buf, y_buf)  # (f, buf kept alive)
    _, _, run, x_buf, y_buf = entry
    x_buf[:] = x
    run()
    return y_buf.copy()


def map_block(kind: str, x: np.ndarray, shape: tuple[int, int], *, k: int, d: int,
              n: int = 0) -> np.ndarray:
    """:func:`map_block_function` evaluated at the flat numpy ``x``, as a ``shape``
    array (an empty one for ``k = 0``, which has no expression)."""
    if k == 0:
        return np.zeros(shape)
    return evaluate(map_block_function(kind, k, d, n), x).reshape(shape)


def normal_force(normal_stiffness: ca.SX | float, penetration: ca.SX) -> ca.SX:
    """``f_n = k_n max(δ, 0)`` [N]: the compliant normal force of a penetration."""
    return normal_stiffness * ca.fmax(penetration, 0.0)


def capped_tangential_force(free_force: ca.SX, normal: ca.SX, mu: ca.SX | float
                            ) -> tuple[ca.SX, ca.SX]:
    """``(f_t, slipping)``: the tangential spring's force ``free_force`` capped at the
    friction cone ``|f_t| ≤ μ f_n``, and whether the cap acts (``|f_t,free| > μ f_n``)."""
    cap = mu * normal
    return ca.fmin(ca.fmax(free_force, -cap), cap), ca.fabs(free_force) > cap
