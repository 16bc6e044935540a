"""Task-plane obstacles and clearance of a system state (pure geometry).

Shapes, all in the world x–y plane, lengths in metres:

- link **capsule** ``C(a, b, r) = {p : dist(p, [a, b]) ≤ r}``;
- the held **disc** ``D(c, R)``;
- obstacles: discs ``D(c, ρ)`` and convex **polygons** ``P`` (vertices in order).

Distances between convex shapes reduce to distances between their "cores"
(segment, point or polygon) minus the radii::

    d(C, D)   = dist([a, b], c) − r − ρ
    d(C, C')  = dist([a, b], [a', b']) − r − r'
    d(C, P)   = dist([a, b], P) − r          (0 core distance when they overlap)
    d(D, P)   = sdist(c, P) − R              (signed: < 0 when c is inside P)

A negative value means overlap (for capsule–polygon the value is only a lower bound
on the overlap depth, −r; its sign is exact). The **clearance** of a state is the
minimum over every link capsule and the object against every obstacle, together with
arm–arm self-collision between capsules on different kinematic chains. The object
and the links touch by design, so those pairs are excluded.

Obstacle tables (scene ``[[obstacles]]`` or the goal message's ``obstacles``) use
the wire's key ``shape`` (``type`` is accepted as an alias)::

    {shape = "disc", center_m = [x, y], radius_m = r}
    {shape = "polygon", vertices_m = [[x, y], ...]}    # convex, either orientation

Everything here is a pure function of its arguments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from wamqp.exceptions import ConfigError

_TINY = 1e-15


@dataclass(frozen=True)
class DiscObstacle:
    """Disc obstacle: centre [m] (2,), radius [m]."""

    center_m: np.ndarray
    radius_m: float

    def to_dict(self) -> dict[str, Any]:
        return {"shape": "disc", "center_m": [float(v) for v in self.center_m],
                "radius_m": float(self.radius_m)}


@dataclass(frozen=True)
class PolygonObstacle:
    """Convex polygon obstacle: vertices [m] (v, 2), counter-clockwise."""

    vertices_m: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {"shape": "polygon",
                "vertices_m": [[float(x), float(y)] for x, y in self.vertices_m]}


Obstacle = DiscObstacle | PolygonObstacle


# ---------------------------------------------------------------------------
# parsing and validation

def _point(value: Any, field: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("must be a pair of numbers [x_m, y_m]", field=field) from None
    if arr.shape != (2,):
        raise ConfigError("must be a pair of numbers [x_m, y_m]", field=field)
    if not np.all(np.isfinite(arr)):
        raise ConfigError("must be finite", field=field)
    return arr


def parse_obstacle(data: Any, field: str = "obstacles.0") -> Obstacle:
    """One obstacle table → :data:`Obstacle`; :class:`ConfigError` names the bad key."""
    if not isinstance(data, dict):
        raise ConfigError("must be a table with a 'shape'", field=field)
    kind = data.get("shape", data.get("type"))
    key = "shape" if "shape" in data else "type"
    if kind == "disc":
        allowed = {key, "center_m", "radius_m"}
    elif kind == "polygon":
        allowed = {key, "vertices_m"}
    else:
        raise ConfigError(f"unknown obstacle shape {kind!r} (disc or polygon)",
                          field=f"{field}.{key}")
    for k in data:
        if k not in allowed:
            raise ConfigError("unknown key", field=f"{field}.{k}")
    if kind == "disc":
        if "center_m" not in data:
            raise ConfigError("missing", field=f"{field}.center_m")
        if "radius_m" not in data:
            raise ConfigError("missing", field=f"{field}.radius_m")
        c = _point(data["center_m"], f"{field}.center_m")
        r = data["radius_m"]
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) \
                or r <= 0:
            raise ConfigError("must be a positive finite number", field=f"{field}.radius_m")
        return DiscObstacle(c, float(r))
    if "vertices_m" not in data:
        raise ConfigError("missing", field=f"{field}.vertices_m")
    raw = data["vertices_m"]
    if not isinstance(raw, list | tuple) or len(raw) < 3:
        raise ConfigError("needs at least 3 vertices", field=f"{field}.vertices_m")
    verts = np.array([_point(v, f"{field}.vertices_m.{i}") for i, v in enumerate(raw)])
    area2 = _signed_area2(verts)
    if abs(area2) < 1e-12:
        raise ConfigError("polygon has zero area", field=f"{field}.vertices_m")
    if area2 < 0:
        verts = verts[::-1].copy()
    if not is_convex(verts):
        raise ConfigError("polygon must be convex", field=f"{field}.vertices_m")
    return PolygonObstacle(verts)


def parse_obstacles(data: Sequence[Any], field: str = "obstacles") -> list[Obstacle]:
    """A list of obstacle tables (scene or wire) → validated obstacles."""
    if not isinstance(data, list | tuple):
        raise ConfigError("must be a list of obstacle tables", field=field)
    return [parse_obstacle(d, f"{field}.{i}") for i, d in enumerate(data)]


def _signed_area2(v: np.ndarray) -> float:
    """Twice the signed area (shoelace), > 0 for counter-clockwise vertices [m²]."""
    x, y = v[:, 0], v[:, 1]
    return float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def is_convex(v: np.ndarray) -> bool:
    """True if the counter-clockwise polygon ``v`` (n, 2) is convex (no reflex vertex)."""
    e = np.roll(v, -1, axis=0) - v
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    return bool(np.all(cross >= -1e-12))


# ---------------------------------------------------------------------------
# primitive distances (vectorised over the first argument where noted)

def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``‖p − proj_[a,b](p)‖`` for points p (m, 2) against segments a, b (m, 2) [m]."""
    ab = b - a
    t = np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), _TINY)
    t = np.clip(t, 0.0, 1.0)
    d = p - (a + t[:, None] * ab)
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def segments_intersect(a: np.ndarray, b: np.ndarray, c: np.ndarray,
                       d: np.ndarray) -> np.ndarray:
    """Whether segments ``[a, b]`` and ``[c, d]`` (m, 2 each) intersect (touching counts)."""
    ab, cd = b - a, d - c
    d1 = _cross(ab, c - a)
    d2 = _cross(ab, d - a)
    d3 = _cross(cd, a - c)
    d4 = _cross(cd, b - c)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    # collinear / touching cases: an endpoint lies on the other segment
    eps = 1e-14
    touch = ((point_segment_distance(c, a, b) < eps) | (point_segment_distance(d, a, b) < eps)
             | (point_segment_distance(a, c, d) < eps) | (point_segment_distance(b, c, d) < eps))
    return proper | touch


def segment_segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray,
                             d: np.ndarray) -> np.ndarray:
    """Distance between segments ``[a, b]`` and ``[c, d]`` (m, 2 each) [m].

    0 if they cross; otherwise the minimum of the four endpoint-to-segment distances
    (in the plane the closest pair of two disjoint segments involves an endpoint).
    """
    dist = np.minimum.reduce([point_segment_distance(a, c, d), point_segment_distance(b, c, d),
                              point_segment_distance(c, a, b), point_segment_distance(d, a, b)])
    return np.where(segments_intersect(a, b, c, d), 0.0, dist)


def point_polygon_signed_distance(p: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Signed distance of points p (m, 2) to the convex CCW polygon ``verts`` [m].

    ``> 0`` outside (distance to the boundary), ``< 0`` inside (minus the distance to
    the boundary).
    """
    v0 = verts
    v1 = np.roll(verts, -1, axis=0)
    m, e = p.shape[0], v0.shape[0]
    pa = np.repeat(p, e, axis=0)
    d = point_segment_distance(pa, np.tile(v0, (m, 1)), np.tile(v1, (m, 1))).reshape(m, e)
    dist = d.min(axis=1)
    edge = v1 - v0
    inside = np.all(_cross(edge[None, :, :], p[:, None, :] - v0[None, :, :]) >= 0.0, axis=1)
    return np.where(inside, -dist, dist)


def segment_polygon_distance(a: np.ndarray, b: np.ndarray, verts: np.ndarray) -> np.ndarray:
    """Distance between segments ``[a, b]`` (m, 2) and a convex CCW polygon [m]; 0 on overlap."""
    v0 = verts
    v1 = np.roll(verts, -1, axis=0)
    m, e = a.shape[0], v0.shape[0]
    A = np.repeat(a, e, axis=0)
    B = np.repeat(b, e, axis=0)
    d = segment_segment_distance(A, B, np.tile(v0, (m, 1)), np.tile(v1, (m, 1))).reshape(m, e)
    dist = d.min(axis=1)
    inside = point_polygon_signed_distance(a, verts) <= 0.0  # segment fully/partly inside
    return np.where(inside, 0.0, dist)


# ---------------------------------------------------------------------------
# shape vs obstacle

def capsules_obstacle_distance(seg_a_m: np.ndarray, seg_b_m: np.ndarray, radius_m: np.ndarray,
                               obstacle: Obstacle) -> np.ndarray:
    """Signed distances (k,) of k capsules to one obstacle [m] (< 0: overlap)."""
    if isinstance(obstacle, DiscObstacle):
        c = np.broadcast_to(obstacle.center_m, seg_a_m.shape)
        return point_segment_distance(c, seg_a_m, seg_b_m) - radius_m - obstacle.radius_m
    return segment_polygon_distance(seg_a_m, seg_b_m, obstacle.vertices_m) - radius_m


def disc_obstacle_distance(center_m: np.ndarray, radius_m: float, obstacle: Obstacle) -> float:
    """Signed distance of the disc ``D(center, R)`` to one obstacle [m] (< 0: overlap)."""
    c = np.asarray(center_m, dtype=float)[None, :2]
    if isinstance(obstacle, DiscObstacle):
        return float(np.linalg.norm(c[0] - obstacle.center_m) - radius_m - obstacle.radius_m)
    return float(point_polygon_signed_distance(c, obstacle.vertices_m)[0] - radius_m)


def chain_ids(parents: Sequence[int], capsule_joint_ids: Sequence[int]) -> np.ndarray:
    """Kinematic chain index of each capsule: the root-child joint its joint descends from.

    ``parents[j]`` is the parent joint of joint ``j`` (Pinocchio, 0 = universe).
    """
    out = []
    for j in capsule_joint_ids:
        while parents[j] != 0:
            j = parents[j]
        out.append(j)
    return np.asarray(out, dtype=int)


def self_collision_pairs(chains: np.ndarray) -> np.ndarray:
    """Index pairs ``(i, j)``, ``i < j``, of capsules on different chains (p, 2)."""
    k = chains.shape[0]
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k) if chains[i] != chains[j]]
    return np.asarray(pairs, dtype=int).reshape(-1, 2)


@dataclass(frozen=True)
class Clearance:
    """Clearance of one state [m]: overall minimum and its parts (``inf`` when empty)."""

    min_m: float
    links_m: float  # link capsules vs obstacles
    object_m: float  # held disc vs obstacles
    self_m: float  # capsules on different chains

    @property
    def what(self) -> str:
        """Which part sets the minimum: ``links``, ``object`` or ``self``."""
        parts = {"links": self.links_m, "object": self.object_m, "self": self.self_m}
        return min(parts, key=parts.__getitem__)


def clearance(seg_a_m: np.ndarray, seg_b_m: np.ndarray, radius_m: np.ndarray,
              object_center_m: np.ndarray, object_radius_m: float,
              obstacles: Sequence[Obstacle], pairs: np.ndarray) -> Clearance:
    """Clearance of a system state (see module docstring); ``pairs`` from
    :func:`self_collision_pairs`."""
    links = np.inf
    obj = np.inf
    for ob in obstacles:
        links = min(links, float(capsules_obstacle_distance(seg_a_m, seg_b_m, radius_m, ob).min()))
        obj = min(obj, disc_obstacle_distance(object_center_m, object_radius_m, ob))
    selfd = np.inf
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        d = segment_segment_distance(seg_a_m[i], seg_b_m[i], seg_a_m[j], seg_b_m[j])
        selfd = float((d - radius_m[i] - radius_m[j]).min())
    return Clearance(min(links, obj, selfd), links, obj, selfd)
