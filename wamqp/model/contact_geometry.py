"""The spatial contacts stage: link capsules against the object primitive, in CasADi.

For every candidate link: the closest points of its capsule axis and the object
(sphere, cylinder, box; :mod:`wamqp.model.primitives` for the closed forms), the
penetration ``δ = r + R(n) − dist`` [m], the unit normal ``n`` (link → object), a
stated tangent basis ``(t₁, t₂)``, the link witness point and the object lever arm,
and the activation with hysteresis ``m = [δ > 0] ∨ (m_prev ∧ [δ > −h])``. The planar
capsule–disc case is :func:`wamqp.model.symbolic.capsule_disc`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from wamqp.exceptions import CompileError
from wamqp.model.chain import capsule_segments, symbolic_chain
from wamqp.model.pose import quaternion_rotation
from wamqp.model.primitives import AXIS_SWITCH_COS, Primitive
from wamqp.model.robot import RobotModel
from wamqp.model.symbolic import (
    capsule_primitive,
)
from wamqp.parameters import parameter_layout


def spatial_contacts_function(robot: RobotModel, prim: Primitive) -> ca.Function:
    """The contacts stage of a spatial robot against a sphere or box, one ``ca.Function``.

    ``(q, pose, prev_active, prev_axis, params) → (penetration, active, frame,
    link_point, lever, axis)``: ``pose = (x, y, z, qx, qy, qz, qw)``; the geometry of
    :func:`wamqp.model.symbolic.capsule_primitive` (closed forms, which
    :func:`wamqp.model.primitives.capsule_primitive_geometry` evaluates), activation
    with hysteresis as in the plane, the tangent basis from the world axis
    ``prev_axis`` (one-hot, k×3) kept until ``|n·e| > 0.9``
    (:func:`wamqp.model.primitives.tangent_axis`), ``axis`` the one used.
    A cylinder is a :class:`CompileError` for now (its closed form is an iteration).
    """
    if prim.shape not in ("sphere", "box"):
        raise CompileError(f"no in-graph contact geometry for a {prim.shape!r} yet")
    n, k = robot.n_joints, robot.n_capsules
    sym = ca.SX.sym
    playout = parameter_layout(n, robot.dimension)
    P = sym("params", playout.size)
    q, pose = sym("q", n), sym("pose", 7)
    prev, prev_axis = sym("prev_active", k), sym("prev_axis", 3 * k)
    chain = symbolic_chain(robot, q)
    segments = capsule_segments(robot, chain)
    geometry = _capsule_geometry_loop(k, prim)
    pen, frame, link, lever, axis = geometry(
        ca.horzcat(*(a for a, _ in segments)), ca.horzcat(*(b for _, b in segments)),
        ca.DM(np.asarray(robot.radius_m, dtype=float)).T, pose[0:3],
        ca.vec(quaternion_rotation(pose[3:7])), ca.reshape(prev_axis, 3, k))
    delta = pen.T
    active = ca.fmax(delta > 0.0, prev * (delta > -P[playout.slices["hysteresis"]]))
    names = ["penetration", "active", "frame", "link_point", "lever", "axis"]
    return ca.Function("wamqp_spatial_contacts", [q, pose, prev, prev_axis, P],
                       [delta, active, ca.vec(frame), ca.vec(link), ca.vec(lever),
                        ca.vec(axis)],
                       ["q", "pose", "prev_active", "prev_axis", "params"], names)


_GEOMETRY_LOOP: dict[tuple, ca.Function] = {}


def _capsule_geometry_loop(k: int, prim: Primitive) -> ca.Function:
    """:func:`~wamqp.model.symbolic.capsule_primitive` of ``k`` capsules as one call
    node: ``(a (3×k), b (3×k), r (1×k), p (3), vec R (9), previous axes (3×k)) →
    (penetration (1×k), frame (9×k), link point, lever, axis (3×k each))``, column ``i``
    capsule ``i``. A ``never_inline`` function mapping the one-capsule geometry over
    the capsules, so its generated C is one loop over them: the closed-form box
    distance unrolled once instead of ``k`` times (≈ 2 900 instructions each;
    docs/performance.md, Baxter)."""
    key = (k, prim.shape, float(prim.radius_m), tuple(np.ravel(prim.half_extents_m)))
    cached = _GEOMETRY_LOOP.get(key)
    if cached is not None:
        return cached
    sym = ca.SX.sym
    a, b, r, p, Rv, e = sym("a", 3), sym("b", 3), sym("r"), sym("p", 3), sym("R", 9), sym("e", 3)
    c = capsule_primitive(a, b, r, p, ca.reshape(Rv, 3, 3), e, shape=prim.shape,
                          radius_m=prim.radius_m, half_extents_m=prim.half_extents_m,
                          switch_cos=AXIS_SWITCH_COS)
    one = ca.Function("wamqp_capsule_geometry", [a, b, r, p, Rv, e],
                      [c.penetration, c.frame, c.link_point, c.lever, c.axis])
    mapped = one.map("wamqp_capsule_geometry_map", "serial", k, [3, 4], [])
    mx = [ca.MX.sym(name, rows, cols) for name, rows, cols in (
        ("a", 3, k), ("b", 3, k), ("r", 1, k), ("p", 3, 1), ("R", 9, 1), ("e", 3, k))]
    f = ca.Function("wamqp_capsule_geometry_loop", mx, mapped(*mx),
                    {"never_inline": True})
    _GEOMETRY_LOOP[key] = f
    return f
