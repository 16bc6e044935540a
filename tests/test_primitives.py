"""Capsule–primitive geometry: closed forms against coal, frames, derivatives, inertia."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from wamqp.exceptions import ConfigError
from wamqp.model.primitives import (
    AXIS_SWITCH_COS,
    CoalGeometry,
    ObjectGeometry,
    Primitive,
    capsule_primitive_geometry,
    signed_distance,
    tangent_axis,
    tangent_basis,
    uniform_inertia,
)

SPHERE = Primitive("sphere", radius_m=0.15)
BOX = Primitive("box", half_extents_m=(0.20, 0.15, 0.12))
CYLINDER = Primitive("cylinder", radius_m=0.12, half_length_m=0.20)
SHAPES = [SPHERE, BOX, CYLINDER]
RADIUS = 0.06


def _scene(prim: Primitive, rng: np.random.Generator, k: int = 64):
    """Random capsules around a randomly posed primitive, axes outside the object."""
    a = rng.uniform(-0.45, 0.45, (k, 3))
    b = a + rng.normal(size=(k, 3)) * 0.2
    R, p = pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.1
    a, b = a + p, b + p
    geo = capsule_primitive_geometry(a, b, np.full(k, RADIUS), prim, p, R)
    keep = geo.penetration_m < RADIUS  # segment axis outside: δ is the capsule's own
    return a[keep], b[keep], p, R


@pytest.mark.parametrize("prim", SHAPES, ids=lambda p: p.shape)
def test_closed_form_matches_coal(prim: Primitive) -> None:
    rng = np.random.default_rng(3)
    touching = 0
    for _ in range(5):
        a, b, p, R = _scene(prim, rng)
        r = np.full(a.shape[0], RADIUS)
        mine = capsule_primitive_geometry(a, b, r, prim, p, R)
        theirs = CoalGeometry(prim, r, np.linalg.norm(b - a, axis=1))(a, b, p, R)
        np.testing.assert_allclose(mine.penetration_m, theirs.penetration_m, atol=1e-8)
        np.testing.assert_allclose(mine.normal, theirs.normal, atol=1e-3)
        # witness points: unique unless a capsule is parallel to a flat face
        np.testing.assert_allclose(mine.link_point_m, theirs.link_point_m, atol=1e-3)
        np.testing.assert_allclose(mine.object_point_m, theirs.object_point_m, atol=1e-3)
        touching += int(np.count_nonzero(mine.penetration_m > 0))
    assert touching >= 10  # the comparison covered penetrating contacts too


@pytest.mark.parametrize("prim", SHAPES, ids=lambda p: p.shape)
def test_witness_points_lie_on_the_surfaces(prim: Primitive) -> None:
    a, b, p, R = _scene(prim, np.random.default_rng(4))
    geo = capsule_primitive_geometry(a, b, np.full(a.shape[0], RADIUS), prim, p, R)
    sd_obj = signed_distance(prim, (geo.object_point_m - p) @ R)[0]
    np.testing.assert_allclose(sd_obj, 0.0, atol=1e-9)
    # link point minus r n is on the segment; δ = r − (signed gap along n)
    gap = np.einsum("ij,ij->i", geo.object_point_m - geo.link_point_m, geo.normal)
    np.testing.assert_allclose(geo.penetration_m, -gap, atol=1e-9)
    np.testing.assert_allclose(geo.lever_m, geo.object_point_m - p)


@pytest.mark.parametrize("prim", SHAPES, ids=lambda p: p.shape)
def test_signed_distance_gradient_matches_finite_differences(prim: Primitive) -> None:
    x = np.random.default_rng(5).uniform(-0.4, 0.4, (200, 3))
    _, grad = signed_distance(prim, x)
    h = 1e-7
    fd = np.stack([(signed_distance(prim, x + h * e)[0] - signed_distance(prim, x - h * e)[0])
                   / (2 * h) for e in np.eye(3)], axis=1)
    # away from the kinks (edges, medial axis), where the gradient is defined
    smooth = np.linalg.norm(fd, axis=1) > 1 - 1e-6
    assert smooth.sum() > 150
    np.testing.assert_allclose(grad[smooth], fd[smooth], atol=1e-5)


@pytest.mark.parametrize("prim", SHAPES, ids=lambda p: p.shape)
def test_penetration_rate_is_normal_times_witness_velocity(prim: Primitive) -> None:
    """dδ/dt = n·v(c) for a rigid motion (v, ω) of the capsule, object held still."""
    rng = np.random.default_rng(6)
    a, b, p, R = _scene(prim, rng, 96)
    r = np.full(a.shape[0], RADIUS)
    geo = capsule_primitive_geometry(a, b, r, prim, p, R)
    v, w = rng.normal(size=3), rng.normal(size=3)
    origin = 0.5 * (a + b)  # rotate each capsule about its own middle

    def moved(h: float):
        rot = pin.exp3(h * w)
        return ((a - origin) @ rot.T + origin + h * v, (b - origin) @ rot.T + origin + h * v)

    h = 1e-6
    dp = (capsule_primitive_geometry(*moved(h), r, prim, p, R).penetration_m
          - capsule_primitive_geometry(*moved(-h), r, prim, p, R).penetration_m) / (2 * h)
    vel = v + np.cross(w, geo.link_point_m - origin)
    predicted = np.einsum("ij,ij->i", geo.normal, vel)
    # a capsule parallel to a face has a flat minimum (no unique witness): skip those
    ok = np.abs(dp - predicted) < 1e-4
    assert ok.mean() > 0.9
    np.testing.assert_allclose(dp[ok], predicted[ok], atol=1e-6)


def test_tangent_basis_is_right_handed_and_orthonormal() -> None:
    n = np.random.default_rng(7).normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    frames = tangent_basis(n, tangent_axis(n))
    np.testing.assert_allclose(frames @ frames.transpose(0, 2, 1),
                               np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-12)
    np.testing.assert_allclose(frames[:, 0], n)


def test_tangent_axis_switches_with_hysteresis() -> None:
    # a normal turning from horizontal to vertical and back, in small steps
    angles = np.concatenate([np.linspace(0.0, 1.5, 300), np.linspace(1.5, 0.0, 300)])
    axis = None
    chosen, frames = [], []
    for th in angles:
        n = np.array([[np.cos(th), 0.0, np.sin(th)]])
        axis = tangent_axis(n, axis)
        chosen.append(int(axis[0]))
        frames.append(tangent_basis(n, axis)[0])
    chosen = np.array(chosen)
    switch = np.nonzero(np.diff(chosen))[0]
    assert switch.size == 1  # once on the way up, never back
    assert np.sin(angles[switch[0] + 1]) > AXIS_SWITCH_COS
    jumps = [np.abs(frames[i + 1][1:] - frames[i][1:]).max() for i in range(len(frames) - 1)]
    # between ticks the tangents turn as little as the normal does, except at the switch
    assert sorted(jumps)[-2] < 0.02


@pytest.mark.parametrize("prim", [SPHERE, BOX, CYLINDER], ids=lambda p: p.shape)
def test_uniform_inertia_matches_coal(prim: Primitive) -> None:
    shape = {"sphere": lambda: coal.Sphere(prim.radius_m),
             "box": lambda: coal.Box(*(2 * np.asarray(prim.half_extents_m))),
             "cylinder": lambda: coal.Cylinder(prim.radius_m, 2 * prim.half_length_m)}[
        prim.shape]()
    mass = 2.0
    expected = np.diag(shape.computeMomentofInertia()) * mass / shape.computeVolume()
    np.testing.assert_allclose(uniform_inertia(prim, mass), expected, rtol=1e-9)


def test_object_geometry_picks_a_method_per_shape() -> None:
    r, length = np.full(2, RADIUS), np.full(2, 0.3)
    assert ObjectGeometry(CYLINDER, r, length).method == "coal"
    assert ObjectGeometry(BOX, r, length).method == "closed"
    with pytest.raises(ConfigError):
        ObjectGeometry(BOX, r, length, method="magic")
    a, b = np.array([[0.3, -0.1, 0.0], [-0.3, 0.0, -0.1]]), np.array([[0.3, 0.1, 0.0],
                                                                       [-0.3, 0.0, 0.1]])
    for method in ("closed", "coal"):
        geo = ObjectGeometry(CYLINDER, r, length, method=method)(a, b, np.zeros(3), np.eye(3))
        np.testing.assert_allclose(geo.penetration_m, RADIUS + 0.12 - 0.3, atol=1e-8)
        np.testing.assert_allclose(geo.normal, [[-1, 0, 0], [1, 0, 0]], atol=1e-4)


def test_segment_distance_matches_coal() -> None:
    from wamqp.model.primitives import segment_distance

    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(300, 3))
    c, d = rng.normal(size=(300, 3)), rng.normal(size=(300, 3))
    c[:20], d[:20] = a[:20] + 0.3, b[:20] + 0.3  # parallel pairs
    mine = segment_distance(a, b, c, d)
    caps = CoalGeometry(Primitive("sphere", radius_m=1.0), np.zeros(1), np.ones(1))
    req, res = caps.request, caps.result
    from wamqp.model.primitives import _rotation_from_z

    for i in range(300):
        s1 = coal.Capsule(0.0, float(np.linalg.norm(b[i] - a[i])))
        s2 = coal.Capsule(0.0, float(np.linalg.norm(d[i] - c[i])))
        t1 = coal.Transform3s(_rotation_from_z(b[i] - a[i]), 0.5 * (a[i] + b[i]))
        t2 = coal.Transform3s(_rotation_from_z(d[i] - c[i]), 0.5 * (c[i] + d[i]))
        res.clear()
        ref = max(coal.distance(s1, t1, s2, t2, req, res), 0.0)
        assert abs(mine[i] - ref) < 1e-6, i


def test_segment_distance_with_a_point_for_either_segment() -> None:
    """A zero-length segment is a point: the distance is the point–segment one
    (brute force over 10 001 samples of the other segment as the reference)."""
    from wamqp.model.primitives import segment_distance

    rng = np.random.default_rng(3)
    a, b, p = rng.normal(size=(50, 3)), rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    u = np.linspace(0.0, 1.0, 10001)
    ref = np.array([np.linalg.norm(a[i] + u[:, None] * (b[i] - a[i]) - p[i], axis=1).min()
                    for i in range(50)])
    np.testing.assert_allclose(segment_distance(a, b, p, p.copy()), ref, atol=1e-6)
    np.testing.assert_allclose(segment_distance(p, p.copy(), a, b), ref, atol=1e-6)


def test_box_parameter_is_the_minimum_of_the_signed_distance_along_the_segment() -> None:
    # any segment, also through the box (where coal's capsule distance is not the
    # question) and parallel to a face: sd(t*) is the minimum of sd on a dense grid of t
    import casadi as ca

    from wamqp.model.symbolic import box_distance, box_parameter

    h = np.asarray(BOX.half_extents_m)
    a_s, d_s = ca.SX.sym("a", 3), ca.SX.sym("d", 3)
    t_star = box_parameter(a_s, d_s, h)
    f = ca.Function("f", [a_s, d_s], [t_star, box_distance(a_s + t_star * d_s, h)[0]])
    rng = np.random.default_rng(7)
    grid = np.linspace(0.0, 1.0, 20001)
    segments = [(rng.uniform(-0.4, 0.4, 3), rng.normal(size=3) * 0.4) for _ in range(300)]
    # parallel to the +z face, 1 cm above it, straddling its edge: a flat minimum
    segments.append((np.array([-0.1, 0.0, h[2] + 0.01]), np.array([0.5, 0.0, 0.0])))
    inside = 0
    for a, d in segments:
        t, sd = (float(v) for v in f(a, d))
        sd_grid = signed_distance(BOX, a + grid[:, None] * d)[0]
        assert 0.0 <= t <= 1.0
        assert sd == pytest.approx(signed_distance(BOX, a + t * d)[0], abs=1e-12)
        assert sd <= sd_grid.min() + 1e-9
        inside += int(sd < 0.0)
    assert inside >= 20  # segments through the box were covered
    t_flat = float(f(*segments[-1])[0])
    # the flat set is x ∈ [-0.1, h_x], i.e. t ∈ [0, (h_x + 0.1) / 0.5]; its midpoint
    assert t_flat == pytest.approx(0.5 * (h[0] + 0.1) / 0.5, abs=1e-9)
