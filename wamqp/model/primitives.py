"""Object primitives and the spatial contact geometry of link capsules against them.

The object is a convex primitive in its own frame (origin at its centre of mass): a
**sphere** (radius ``R``), a **cylinder** (radius ``R``, half length ``L`` along its
z-axis) or a **box** (half extents ``h``). (The planar **disc** has its own 2-D
geometry in :mod:`wamqp.model.contacts`; here it only contributes its inertia.)
Its pose is ``(p, R_o)`` [m, rotation matrix] in the world.

For link capsule *i* (segment ``a→b``, radius ``r``) let ``sd(x)`` be the signed
distance of a point to the primitive (negative inside; ``sd`` is convex because the
primitive is) and ``s* = a + t*(b − a)`` the segment point minimising it, ``t* ∈ [0, 1]``.
Then

- unit normal from the link into the object ``n = −∇sd(s*)``;
- penetration ``δ = r − sd(s*)`` (> 0 when touching);
- witness point on the link surface ``c = s* + r n``; on the object ``p_c = s* + sd n``;
  object-side lever ``r_c = p_c − p`` [m];
- tangents ``t1 = normalise(e − (e·n) n)``, ``t2 = n × t1`` (right-handed ``(n, t1, t2)``)
  from a fixed world axis ``e`` (:func:`tangent_axis`).

Because ``t*`` minimises ``sd`` along the segment, the derivative of ``δ`` with the object
held still is ``dδ/dq = n·J_p(c)`` (envelope theorem; ``n·(ω × r n) = 0`` moves ``J_p``
from ``s*`` to ``c``) — tests check it by finite differences.

How ``t*`` is found (sphere and box: closed forms written once as CasADi expressions,
:func:`wamqp.model.symbolic.capsule_primitive`, which the tick's spatial contacts stage
is built from and :func:`capsule_primitive_geometry` evaluates):

- sphere: the projection of the centre onto the segment;
- box: outside, the squared distance along the line is convex and C¹, its derivative
  ``dᵀ(x − clamp x)`` piecewise linear between the 6 face crossings, so its root is
  found from the signs there and one interpolation; inside, ``sd`` is the maximum of 6
  lines, minimal at a crossing of two (15). The best of the ends, the face crossings,
  that root and the 15 crossings is taken (24 points). A capsule parallel to a face (a
  line contact) has a flat minimum; the midpoint of the flat set is taken, so the
  witness point is the centre of the line contact rather than an arbitrary end;
- cylinder: ``sd`` along the line is convex but not piecewise polynomial: golden-section
  search in numpy, :data:`CYLINDER_ITERATIONS` steps (``0.618⁴⁰ ≈ 4e-9`` of the segment
  length).

:class:`CoalGeometry` computes the same with coal (the collision library under
Pinocchio: GJK/EPA, signed distance on penetration). Tests compare the two on random
poses; ``tools/bench_primitives.py`` times both (docs/scenes.md, "Spatial scenes").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wamqp.exceptions import ConfigError

_TINY = 1e-12


def cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``u × v`` over the last axis (length 3, broadcasting like ``np.cross``): the
    components written out, 2–3× cheaper than ``np.cross`` on the few vectors of a
    contact set (its axis handling dominates there, and the plant's residual and the
    planner's clearance call it thousands of times a plan)."""
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    u0, u1, u2, v0, v1, v2 = u[..., 0], u[..., 1], u[..., 2], v[..., 0], v[..., 1], v[..., 2]
    out = np.empty(np.broadcast_shapes(u.shape, v.shape))
    out[..., 0] = u1 * v2 - u2 * v1
    out[..., 1] = u2 * v0 - u0 * v2
    out[..., 2] = u0 * v1 - u1 * v0
    return out


#: Golden-section steps of the capsule–cylinder search.
CYLINDER_ITERATIONS = 40
#: |n·e| above which the tangent axis e switches (:func:`tangent_axis`).
AXIS_SWITCH_COS = 0.9
#: GJK/EPA tolerance of :class:`CoalGeometry` [m].
GJK_TOLERANCE = 1e-9
_GOLDEN = 0.5 * (np.sqrt(5.0) - 1.0)


@dataclass(frozen=True)
class Primitive:
    """A convex object primitive in its own frame; lengths in m."""

    shape: str  # "sphere" | "cylinder" | "box" | "disc"
    radius_m: float = 0.0
    half_length_m: float = 0.0  # cylinder, along its z-axis
    half_extents_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # box

    @property
    def characteristic_length_m(self) -> float:
        """``ℓ`` of ``P = diag(1,1,1, ℓ²,ℓ²,ℓ²)``: the radius, or the box's half diagonal."""
        if self.shape == "box":
            return float(np.linalg.norm(self.half_extents_m))
        if self.shape == "cylinder":
            return float(np.hypot(self.radius_m, self.half_length_m))
        return float(self.radius_m)


def primitive_from_config(obj) -> Primitive:
    """The :class:`Primitive` of an ``[object]`` table (:class:`~wamqp.config.ObjectConfig`)."""
    if obj.shape == "box":
        h = tuple(0.5 * float(v) for v in obj.size_m)
        return Primitive("box", half_extents_m=h)  # type: ignore[arg-type]
    if obj.shape == "cylinder":
        return Primitive("cylinder", radius_m=float(obj.radius_m),
                         half_length_m=0.5 * float(obj.length_m))
    return Primitive(obj.shape, radius_m=float(obj.radius_m))


def uniform_inertia(prim: Primitive, mass_kg: float) -> np.ndarray:
    """Principal moments (3,) [kg·m²] of the uniform solid about its centre of mass.

    sphere ``⅖mR²``; cylinder ``(m(3R² + ℓ²)/12, same, ½mR²)`` with ``ℓ = 2L``; box
    ``m(b² + c²)/12`` … with full edges ``(a, b, c)``; thin disc ``(¼mR², ¼mR², ½mR²)``.
    """
    m = float(mass_kg)
    if prim.shape == "sphere":
        return np.full(3, 0.4 * m * prim.radius_m**2)
    if prim.shape == "cylinder":
        r2, l2 = prim.radius_m**2, (2.0 * prim.half_length_m) ** 2
        side = m * (3.0 * r2 + l2) / 12.0
        return np.array([side, side, 0.5 * m * r2])
    if prim.shape == "box":
        a, b, c = (2.0 * np.asarray(prim.half_extents_m)) ** 2
        return m / 12.0 * np.array([b + c, a + c, a + b])
    r2 = prim.radius_m**2
    return np.array([0.25 * m * r2, 0.25 * m * r2, 0.5 * m * r2])


def object_inertia(obj) -> np.ndarray:
    """``object.inertia_kgm2`` when given, else :func:`uniform_inertia` of the shape."""
    if obj.inertia_kgm2 is not None:
        return np.asarray(obj.inertia_kgm2, dtype=float)
    return uniform_inertia(primitive_from_config(obj), obj.mass_kg)


# ---------------------------------------------------------------------------------------
# Point-to-primitive signed distance, in the primitive's frame


def _box2(q: np.ndarray, sign_dir: np.ndarray):
    """Signed distance of points to an axis-aligned box given ``q = |x| − h`` (…, d) and
    its gradient in the folded coordinates (``sign_dir`` unfolds it)."""
    outside = np.maximum(q, 0.0)
    out_norm = np.sqrt(np.einsum("...i,...i->...", outside, outside))
    sd = out_norm + np.minimum(q.max(axis=-1), 0.0)
    grad = np.where((out_norm > _TINY)[..., None],
                    outside / np.maximum(out_norm, _TINY)[..., None], 0.0)
    inside = out_norm <= _TINY
    if np.any(inside):
        k = np.argmax(q, axis=-1)
        face = np.zeros_like(q)
        np.put_along_axis(face, k[..., None], 1.0, axis=-1)
        grad = np.where(inside[..., None], face, grad)
    return sd, grad * sign_dir


def signed_distance(prim: Primitive, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``sd`` (…,) [m] and unit gradient ``∇sd`` (…, 3) of points ``x`` (…, 3), object frame."""
    x = np.asarray(x, dtype=float)
    if prim.shape == "sphere":
        nrm = np.sqrt(np.einsum("...i,...i->...", x, x))
        grad = np.where((nrm > _TINY)[..., None], x / np.maximum(nrm, _TINY)[..., None],
                        np.array([0.0, 0.0, 1.0]))
        return nrm - prim.radius_m, grad
    if prim.shape == "box":
        sign = np.where(x < 0.0, -1.0, 1.0)
        return _box2(np.abs(x) - np.asarray(prim.half_extents_m), sign)
    if prim.shape == "cylinder":
        rho = np.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2)
        radial = np.where((rho > _TINY)[..., None],
                          x[..., :2] / np.maximum(rho, _TINY)[..., None], np.array([1.0, 0.0]))
        q = np.stack([rho - prim.radius_m, np.abs(x[..., 2]) - prim.half_length_m], axis=-1)
        sd, g2 = _box2(q, np.ones_like(q))
        zsign = np.where(x[..., 2] < 0.0, -1.0, 1.0)
        grad = np.concatenate([g2[..., :1] * radial, (g2[..., 1] * zsign)[..., None]], axis=-1)
        return sd, grad
    raise ConfigError(f"no spatial geometry for a {prim.shape!r}", field="object.shape")


# ---------------------------------------------------------------------------------------
# Closest segment parameter t* (closed forms)


def _golden_t(prim: Primitive, a: np.ndarray, d: np.ndarray,
              iterations: int = CYLINDER_ITERATIONS) -> np.ndarray:
    k = a.shape[0]
    lo, hi = np.zeros(k), np.ones(k)
    x1 = hi - _GOLDEN * (hi - lo)
    x2 = lo + _GOLDEN * (hi - lo)
    f1 = signed_distance(prim, a + x1[:, None] * d)[0]
    f2 = signed_distance(prim, a + x2[:, None] * d)[0]
    for _ in range(iterations):
        left = f1 < f2  # minimum in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        new = np.where(left, hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo))
        fn = signed_distance(prim, a + new[:, None] * d)[0]
        x2, f2, x1, f1 = (np.where(left, x1, new), np.where(left, f1, fn),
                          np.where(left, new, x2), np.where(left, fn, f2))
    t = 0.5 * (lo + hi)
    # the ends are candidates too (golden section never evaluates them exactly)
    cand = np.stack([np.zeros(k), t, np.ones(k)], axis=1)
    sd = signed_distance(prim, a[:, None, :] + cand[:, :, None] * d[:, None, :])[0]
    return cand[np.arange(k), np.argmin(sd, axis=1)]


def segment_parameter(prim: Primitive, a_local: np.ndarray, b_local: np.ndarray) -> np.ndarray:
    """``t*`` (k,) minimising ``sd`` on segments ``a→b`` given in the object frame (the
    cylinder's golden section; the sphere's and box's closed forms are expressions,
    :func:`wamqp.model.symbolic.capsule_primitive`)."""
    if prim.shape == "cylinder":
        return _golden_t(prim, a_local, b_local - a_local)
    raise ConfigError(f"no numpy segment search for a {prim.shape!r}", field="object.shape")


# ---------------------------------------------------------------------------------------
# Contact frames


def tangent_axis(normal: np.ndarray, previous: np.ndarray | None = None,
                 switch_cos: float = AXIS_SWITCH_COS) -> np.ndarray:
    """Index (k,) of the world axis ``e`` the tangent ``t1`` is projected from.

    Rule: keep ``previous`` (default: world z, index 2) while ``|n·e| ≤ switch_cos``;
    beyond, switch to the world axis least aligned with ``n``, where ``|n·e| ≤ 1/√3``.
    The switch is a hysteresis: switching back needs ``n`` to turn by ≥ 29° (from
    ``|n·e| = 1/√3`` to 0.9), so nearby ticks never flip the basis.
    """
    k = normal.shape[0]
    axis = np.full(k, 2) if previous is None else np.asarray(previous, dtype=int).copy()
    aligned = np.abs(normal[np.arange(k), axis]) > switch_cos
    if np.any(aligned):
        axis = np.where(aligned, np.argmin(np.abs(normal), axis=1), axis)
    return axis


def tangent_basis(normal: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Contact frames (k, 3, 3), rows ``(n, t1, t2)``: ``t1 ∝ e − (e·n)n``, ``t2 = n × t1``."""
    k = normal.shape[0]
    e = np.zeros((k, 3))
    e[np.arange(k), axis] = 1.0
    t1 = e - np.einsum("ij,ij->i", e, normal)[:, None] * normal
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), _TINY)
    t2 = cross3(normal, t1)
    return np.stack([normal, t1, t2], axis=1)


@dataclass
class SpatialContactGeometry:
    """Contact frames of the k candidate capsules against the object; lengths in m."""

    penetration_m: np.ndarray  # (k,)
    frame: np.ndarray  # (k, 3, 3) rows n, t1, t2
    link_point_m: np.ndarray  # (k, 3) witness point on the link surface
    object_point_m: np.ndarray  # (k, 3) witness point on the object surface
    lever_m: np.ndarray  # (k, 3) object point − object centre
    axis: np.ndarray  # (k,) world axis of the tangent basis (tangent_axis)

    @property
    def normal(self) -> np.ndarray:
        return self.frame[:, 0]


def _frames(normal, link_point, object_point, position, penetration, previous_axis):
    axis = tangent_axis(normal, previous_axis)
    return SpatialContactGeometry(
        penetration_m=penetration, frame=tangent_basis(normal, axis),
        link_point_m=link_point, object_point_m=object_point,
        lever_m=object_point - position[None, :], axis=axis)


def capsule_primitive_geometry(seg_a_m: np.ndarray, seg_b_m: np.ndarray,
                               capsule_radius_m: np.ndarray, prim: Primitive,
                               position_m: np.ndarray, rotation: np.ndarray,
                               previous_axis: np.ndarray | None = None
                               ) -> SpatialContactGeometry:
    """Closed-form geometry of k capsules against the primitive at ``(p, R_o)``.

    Sphere and box: an evaluation of :func:`wamqp.model.symbolic.capsule_primitive_function`,
    the expressions the tick's spatial contacts stage is built from (the formula exists
    once). Cylinder: golden-section search on :func:`signed_distance` (no in-graph form).
    """
    p = np.asarray(position_m, dtype=float)
    R = np.asarray(rotation, dtype=float)
    r = np.asarray(capsule_radius_m, dtype=float)
    if prim.shape in ("sphere", "box"):
        return _closed_form_geometry(seg_a_m, seg_b_m, r, prim, p, R, previous_axis)
    a_l = (seg_a_m - p) @ R  # Rᵀ(a − p), row-wise
    b_l = (seg_b_m - p) @ R
    t = segment_parameter(prim, a_l, b_l)
    s_l = a_l + t[:, None] * (b_l - a_l)
    sd, grad = signed_distance(prim, s_l)
    normal = -grad @ R.T
    s = s_l @ R.T + p
    return _frames(normal, s + r[:, None] * normal, s + sd[:, None] * normal, p, r - sd,
                   previous_axis)


def _closed_form_geometry(seg_a_m: np.ndarray, seg_b_m: np.ndarray, radius_m: np.ndarray,
                          prim: Primitive, p: np.ndarray, R: np.ndarray,
                          previous_axis: np.ndarray | None) -> SpatialContactGeometry:
    from wamqp.model.symbolic import capsule_primitive_function, evaluate

    a = np.asarray(seg_a_m, dtype=float)
    k = a.shape[0]
    prev = np.full(k, 2) if previous_axis is None else np.asarray(previous_axis, dtype=int)
    x = np.concatenate([a.reshape(-1), np.asarray(seg_b_m, dtype=float).reshape(-1),
                        np.broadcast_to(radius_m, (k,)), p, R.reshape(-1),
                        np.eye(3)[prev].reshape(-1)])
    f = capsule_primitive_function(k, shape=prim.shape, radius_m=prim.radius_m,
                                   half_extents_m=prim.half_extents_m,
                                   switch_cos=AXIS_SWITCH_COS)
    y = evaluate(f, x)
    lever = y[13 * k:16 * k].reshape(k, 3)
    return SpatialContactGeometry(
        penetration_m=y[:k], frame=y[k:10 * k].reshape(k, 3, 3),
        link_point_m=y[10 * k:13 * k].reshape(k, 3), object_point_m=lever + p[None, :],
        lever_m=lever, axis=np.argmax(y[16 * k:].reshape(k, 3), axis=1))


def coal_shape(prim: Primitive) -> Any:
    """The primitive as a coal collision shape, centred at its own frame."""
    import coal

    if prim.shape == "sphere":
        return coal.Sphere(prim.radius_m)
    if prim.shape == "box":
        return coal.Box(*(2.0 * np.asarray(prim.half_extents_m)))
    if prim.shape == "cylinder":
        return coal.Cylinder(prim.radius_m, 2.0 * prim.half_length_m)
    raise ConfigError(f"no spatial geometry for a {prim.shape!r}", field="object.shape")


class CoalGeometry:
    """The same geometry computed by coal (one GJK/EPA distance query per capsule)."""

    def __init__(self, prim: Primitive, capsule_radius_m: np.ndarray,
                 capsule_length_m: np.ndarray) -> None:
        import coal

        self._coal = coal
        self.shape = coal_shape(prim)
        self.capsules = [coal.Capsule(float(r), float(length))
                         for r, length in zip(capsule_radius_m, capsule_length_m, strict=True)]
        self.request = coal.DistanceRequest()
        # coal's default GJK/EPA tolerance (1e-6) leaves ~1e-6 m on a cylinder's
        # penetration and ~3e-3 on its normal; 1e-9 matches the closed forms.
        self.request.gjk_tolerance = GJK_TOLERANCE
        self.request.epa_tolerance = GJK_TOLERANCE
        self.result = coal.DistanceResult()

    def __call__(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray, position_m: np.ndarray,
                 rotation: np.ndarray,
                 previous_axis: np.ndarray | None = None) -> SpatialContactGeometry:
        coal = self._coal
        p = np.asarray(position_m, dtype=float)
        tf_o = coal.Transform3s(np.asarray(rotation, dtype=float), p)
        k = len(self.capsules)
        dist, normal = np.empty(k), np.empty((k, 3))
        link_pt, obj_pt = np.empty((k, 3)), np.empty((k, 3))
        for i, cap in enumerate(self.capsules):
            axis = seg_b_m[i] - seg_a_m[i]
            tf_c = coal.Transform3s(_rotation_from_z(axis), 0.5 * (seg_a_m[i] + seg_b_m[i]))
            self.result.clear()
            dist[i] = coal.distance(cap, tf_c, self.shape, tf_o, self.request, self.result)
            normal[i] = self.result.normal
            link_pt[i] = self.result.getNearestPoint1()
            obj_pt[i] = self.result.getNearestPoint2()
        return _frames(normal, link_pt, obj_pt, p, -dist, previous_axis)


def _rotation_from_z(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z-column is ``axis`` normalised (the capsule's own frame)."""
    z = axis / max(float(np.linalg.norm(axis)), _TINY)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = cross3(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, cross3(z, x), z])


#: The implementation :class:`ObjectGeometry` uses per shape: the faster one, measured
#: with ``tools/bench_primitives.py`` (docs/scenes.md, "Spatial scenes"). Both agree
#: to ~1e-9 m; the cylinder's closed form is a 40-step golden-section search, 5× slower
#: than coal's GJK, while the sphere and box closed forms beat coal's per-query cost.
FASTEST = {"sphere": "closed", "box": "closed", "cylinder": "coal"}


class ObjectGeometry:
    """Contact geometry of fixed capsules against one primitive (closed form or coal)."""

    def __init__(self, prim: Primitive, capsule_radius_m: np.ndarray,
                 capsule_length_m: np.ndarray, method: str | None = None) -> None:
        self.prim = prim
        self.radius_m = np.asarray(capsule_radius_m, dtype=float)
        self.method = method or FASTEST.get(prim.shape, "closed")
        if self.method not in ("closed", "coal"):
            raise ConfigError(f"unknown geometry method {self.method!r}", field="method")
        self._coal = (CoalGeometry(prim, self.radius_m, capsule_length_m)
                      if self.method == "coal" else None)

    def __call__(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray, position_m: np.ndarray,
                 rotation: np.ndarray,
                 previous_axis: np.ndarray | None = None) -> SpatialContactGeometry:
        if self._coal is not None:
            return self._coal(seg_a_m, seg_b_m, position_m, rotation, previous_axis)
        return capsule_primitive_geometry(seg_a_m, seg_b_m, self.radius_m, self.prim,
                                          position_m, rotation, previous_axis)


def segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Distance (m,) [m] between 3-D segments ``[a, b]`` and ``[c, d]`` (m, 3 each).

    The closest pair of the two lines, each parameter clamped to its segment and the
    other recomputed from the clamped one (Ericson, *Real-Time Collision Detection*
    §5.1.9); parallel segments take ``s = 0``; either segment may be a point.
    """
    d1, d2, r = b - a, d - c, a - c
    aa = np.einsum("ij,ij->i", d1, d1)
    ee = np.einsum("ij,ij->i", d2, d2)
    ff = np.einsum("ij,ij->i", d2, r)
    cc = np.einsum("ij,ij->i", d1, r)
    bb = np.einsum("ij,ij->i", d1, d2)
    den = aa * ee - bb * bb
    s = np.where(den > _TINY, np.clip((bb * ff - cc * ee) / np.maximum(den, _TINY), 0.0, 1.0),
                 0.0)
    t = (bb * s + ff) / np.maximum(ee, _TINY)
    t_clamped = np.clip(t, 0.0, 1.0)
    s = np.where(t != t_clamped,
                 np.clip((bb * t_clamped - cc) / np.maximum(aa, _TINY), 0.0, 1.0), s)
    # [c, d] a point: the closest point of [a, b] to it (the line formulas above
    # divide by its zero length and leave s = 0)
    s = np.where(ee <= _TINY, np.clip(-cc / np.maximum(aa, _TINY), 0.0, 1.0), s)
    gap = (a + s[:, None] * d1) - (c + t_clamped[:, None] * d2)
    return np.linalg.norm(gap, axis=1)
