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


# -- spatial: capsule against a sphere or box ------------------------------------------


def box_distance(x: ca.SX, h: np.ndarray) -> tuple[ca.SX, ca.SX]:
    """Signed distance and unit gradient of a point (object frame) to the box ``|x| ≤ h``
    (as :func:`wamqp.model.primitives.signed_distance`, its numpy form for batches of points)."""
    sign = [ca.if_else(x[j] < 0.0, -1.0, 1.0) for j in range(3)]
    qv = [ca.fabs(x[j]) - h[j] for j in range(3)]
    out = ca.vertcat(*(ca.fmax(v, 0.0) for v in qv))
    out_norm = ca.norm_2(out)
    qmax = ca.fmax(qv[0], ca.fmax(qv[1], qv[2]))
    sd = out_norm + ca.fmin(qmax, 0.0)
    outside = out_norm > TINY
    face = [ca.logic_and(qv[0] >= qv[1], qv[0] >= qv[2])]
    face.append(ca.logic_and(ca.logic_not(face[0]), qv[1] >= qv[2]))
    face.append(ca.logic_and(ca.logic_not(face[0]), ca.logic_not(face[1])))
    grad = ca.vertcat(*(sign[j] * ca.if_else(outside, out[j] / ca.if_else(outside, out_norm, 1.0),
                                             face[j]) for j in range(3)))
    return sd, grad


def box_parameter(a: ca.SX, d: ca.SX, h: np.ndarray, tie_m: float = 1e-9) -> ca.SX:
    """``t*`` on the segment ``a + t d`` (object frame) minimising the box's signed
    distance ``sd``.

    Outside the box ``sd`` is the distance to it, and ``g(t) = ½ dist²`` is convex and
    C¹ with ``g'(t) = dᵀ(x − clamp(x, −h, h))``, ``x = a + t d``: piecewise linear,
    continuous and non-decreasing, with kinks only where a coordinate crosses ``±h_j``
    (the 6 face crossings). So its root is found by sign alone: ``t_L`` the last of
    {0, 1, the crossings} with ``g' < 0``, ``t_R`` the first with ``g' > 0``, and
    ``g'`` is linear between them (any kink in between would be one of the two) —
    ``t_g = t_L − g'(t_L) (t_R − t_L) / (g'(t_R) − g'(t_L))``. Inside, ``sd = max_j
    (±x_j − h_j)`` is the maximum of 6 lines, whose minimum is at a crossing of two (15).
    ``t*`` is the best of the ends, the face crossings, the 15 line crossings and
    ``t_g`` (24 points of ``sd``; the earlier form also evaluated the stationary point
    of every one of the 26 sign patterns of the clamped coordinates, 49 in all); a flat
    minimum (a capsule parallel to a face) takes the midpoint of the points within
    ``tie_m`` of the best, so the witness point is the centre of the line contact."""
    def guarded(num: ca.SX, den: ca.SX) -> ca.SX:
        ok = ca.fabs(den) > TINY
        return ca.if_else(ok, num / ca.if_else(ok, den, 1.0), 0.0)

    def slope(t: ca.SX) -> ca.SX:  # g'(t)
        x = a + t * d
        return sum(d[j] * (x[j] - ca.fmin(ca.fmax(x[j], -h[j]), h[j])) for j in range(3))

    crossings = []
    for j in range(3):
        crossings += [guarded(h[j] - a[j], d[j]), guarded(-h[j] - a[j], d[j])]
    kinks = [ca.SX(0.0), ca.SX(1.0)] + [ca.fmin(ca.fmax(t, 0.0), 1.0) for t in crossings]
    slopes = [slope(t) for t in kinks]
    t_left, t_right = ca.SX(0.0), ca.SX(1.0)
    for t, s in zip(kinks, slopes, strict=True):
        t_left = ca.fmax(t_left, ca.if_else(s < 0.0, t, 0.0))
        t_right = ca.fmin(t_right, ca.if_else(s > 0.0, t, 1.0))
    s_left, s_right = slope(t_left), slope(t_right)
    t_root = ca.if_else(s_left >= 0.0, t_left, ca.if_else(
        s_right <= 0.0, t_right,
        t_left - s_left * (t_right - t_left) / ca.fmax(s_right - s_left, TINY)))
    cand = [*kinks, ca.fmin(ca.fmax(t_root, 0.0), 1.0)]
    lines = [(sg * a[j] - h[j], sg * d[j]) for sg in (1.0, -1.0) for j in range(3)]
    for i in range(6):
        for j in range(i + 1, 6):
            t = guarded(lines[j][0] - lines[i][0], lines[i][1] - lines[j][1])
            cand.append(ca.fmin(ca.fmax(t, 0.0), 1.0))
    sds = [box_distance(a + t * d, h)[0] for t in cand]
    best = sds[0]
    for v in sds[1:]:
        best = ca.fmin(best, v)
    t_lo, t_hi = ca.SX(np.inf), ca.SX(-np.inf)
    for t, v in zip(cand, sds, strict=True):
        near = v <= best + tie_m
        t_lo = ca.fmin(t_lo, ca.if_else(near, t, np.inf))
        t_hi = ca.fmax(t_hi, ca.if_else(near, t, -np.inf))
    return 0.5 * (t_lo + t_hi)


@dataclass
class CapsulePrimitive:
    """One capsule against a sphere or box, as expressions (world frame, lengths in m)."""

    penetration: ca.SX  # δ = r − sd
    frame: ca.SX  # 9×1: n, t1, t2
    link_point: ca.SX  # 3×1
    lever: ca.SX  # 3×1 object point − object position
    axis: ca.SX  # 3×1 one-hot world axis the tangent t1 is projected from


def capsule_primitive(a: ca.SX, b: ca.SX, capsule_radius: float | ca.SX, position: ca.SX,
                      rotation: ca.SX, previous_axis: ca.SX, *, shape: str, radius_m: float,
                      half_extents_m, switch_cos: float) -> CapsulePrimitive:
    """Closed-form geometry of one capsule (segment ``a→b``, world, 3×1 each) against a
    sphere or box at ``(p, R_o)`` (:mod:`wamqp.model.primitives` states the method):
    the segment in the object frame, its parameter ``t*`` minimising the signed
    distance, normal ``n = −R_o ∇sd`` (link → object), penetration ``r − sd``, the
    tangent basis from the one-hot world axis ``previous_axis`` kept while
    ``|n·e| ≤ switch_cos`` (else the axis least aligned with ``n``), ``t2 = n × t1``."""
    a_l, b_l = rotation.T @ (a - position), rotation.T @ (b - position)
    d_l = b_l - a_l
    if shape == "sphere":
        t = ca.fmin(ca.fmax(-ca.dot(a_l, d_l) / ca.fmax(ca.dot(d_l, d_l), TINY), 0.0), 1.0)
        s_l = a_l + t * d_l
        dist = ca.norm_2(s_l)
        far = dist > TINY
        sd = dist - radius_m
        grad = ca.if_else(far, s_l / ca.if_else(far, dist, 1.0), ca.vertcat(0.0, 0.0, 1.0))
    elif shape == "box":
        h = np.asarray(half_extents_m, dtype=float)
        s_l = a_l + box_parameter(a_l, d_l, h) * d_l
        sd, grad = box_distance(s_l, h)
    else:
        raise ValueError(f"no closed-form capsule geometry for a {shape!r}")
    nrm = -(rotation @ grad)
    s_w = rotation @ s_l + position
    e = previous_axis
    aligned = ca.fabs(ca.dot(nrm, e)) > switch_cos
    an = [ca.fabs(nrm[j]) for j in range(3)]
    least = [ca.logic_and(an[0] <= an[1], an[0] <= an[2])]
    least.append(ca.logic_and(ca.logic_not(least[0]), an[1] <= an[2]))
    least.append(ca.logic_and(ca.logic_not(least[0]), ca.logic_not(least[1])))
    axis = ca.if_else(aligned, ca.vertcat(*least), e)
    t1 = axis - ca.dot(axis, nrm) * nrm
    t1 = t1 / ca.fmax(ca.norm_2(t1), TINY)
    return CapsulePrimitive(penetration=capsule_radius - sd,
                            frame=ca.vertcat(nrm, t1, ca.cross(nrm, t1)),
                            link_point=s_w + capsule_radius * nrm,
                            lever=s_w + sd * nrm - position, axis=axis)


_CAPSULE_PRIMITIVE: dict[tuple, ca.Function] = {}


def capsule_primitive_function(k: int, *, shape: str, radius_m: float, half_extents_m,
                               switch_cos: float) -> ca.Function:
    """:func:`capsule_primitive` of ``k`` capsules as a ``ca.Function`` of one flat vector
    (numpy row-major order; cached): ``x = (a (k×3), b (k×3), r (k), p (3), R (3×3),
    previous axis (k×3, one-hot))`` → ``y = (penetration (k), frame (k×3×3), link_point
    (k×3), lever (k×3), axis (k×3))``. What
    :func:`wamqp.model.primitives.capsule_primitive_geometry` evaluates."""
    key = (k, shape, float(radius_m), tuple(np.ravel(half_extents_m)), float(switch_cos))
    cached = _CAPSULE_PRIMITIVE.get(key)
    if cached is not None:
        return cached
    x = ca.SX.sym("x", 10 * k + 12)
    p = x[7 * k:7 * k + 3]
    R = ca.reshape(x[7 * k + 3:7 * k + 12], 3, 3).T
    prev = x[7 * k + 12:]
    pieces: list[list[ca.SX]] = [[] for _ in range(5)]
    for i in range(k):
        c = capsule_primitive(x[3 * i:3 * i + 3], x[3 * k + 3 * i:3 * k + 3 * i + 3],
                              x[6 * k + i], p, R, prev[3 * i:3 * i + 3], shape=shape,
                              radius_m=radius_m, half_extents_m=half_extents_m,
                              switch_cos=switch_cos)
        for slot, value in enumerate((c.penetration, c.frame, c.link_point, c.lever, c.axis)):
            pieces[slot].append(value)
    f = ca.Function("wamqp_capsule_primitive", [x],
                    [ca.densify(ca.vertcat(*(v for piece in pieces for v in piece)))],
                    ["x"], ["y"])
    _CAPSULE_PRIMITIVE[key] = f
    return f
