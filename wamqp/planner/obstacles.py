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

**One obstacle schema** for the scene files' ``[[obstacles]]``, the goal message's
``obstacles`` (docs/protocol.md) and the planner's input: the pydantic models
:class:`DiscSpec` / :class:`PolygonSpec` (:data:`ObstacleSpec`, tagged by ``shape``),
which validate the table and build the geometry (:meth:`DiscSpec.geometry`)::

    {shape = "disc", center_m = [x, y], radius_m = r}
    {shape = "polygon", vertices_m = [[x, y], ...]}    # convex, either orientation

Polygons are stored counter-clockwise. Errors name the key as a dotted path
(``obstacles.0.radius_m``; :func:`error_path` drops pydantic's union tag from it): a
:class:`~wamqp.exceptions.ConfigError` from :func:`parse_obstacles`, an
``InvalidMessageError`` from the wire's decoder, the same path either way.

Everything here is a pure function of its arguments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
)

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
# the schema (scene files, wire, planner input)


def check_finite(value: float) -> float:
    """pydantic after-validator: NaN and ±inf are refused (the error names the field)."""
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


#: Field types of the schema (the wire protocol's messages and the scene config are
#: built on them too).
Finite = Annotated[float, AfterValidator(check_finite)]
PositiveFinite = Annotated[float, AfterValidator(check_finite), Field(gt=0.0)]
#: A task-plane point ``[x_m, y_m]``.
Point2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DiscSpec(_Spec):
    """A disc in the task plane: centre [m], radius [m] (> 0)."""

    shape: Literal["disc"]
    center_m: Point2
    radius_m: PositiveFinite

    def geometry(self) -> DiscObstacle:
        return DiscObstacle(np.asarray(self.center_m, dtype=float), float(self.radius_m))


class PolygonSpec(_Spec):
    """A convex polygon in the task plane: ≥ 3 vertices [m], either orientation (stored
    counter-clockwise), non-zero area."""

    shape: Literal["polygon"]
    vertices_m: Annotated[list[Point2], Field(min_length=3)]

    @field_validator("vertices_m")
    @classmethod
    def _convex_ccw(cls, value: list[list[float]]) -> list[list[float]]:
        verts = np.asarray(value, dtype=float)
        area2 = _signed_area2(verts)
        if abs(area2) < 1e-12:
            raise ValueError("polygon has zero area")
        if area2 < 0:
            verts = verts[::-1]
        if not is_convex(verts):
            raise ValueError("polygon must be convex")
        return [[float(x), float(y)] for x, y in verts]

    def geometry(self) -> PolygonObstacle:
        return PolygonObstacle(np.asarray(self.vertices_m, dtype=float))


#: One obstacle table, tagged by ``shape``.
ObstacleSpec = Annotated[DiscSpec | PolygonSpec, Field(discriminator="shape")]
#: pydantic's tags of the union members (planar and spatial), which it puts into error
#: locations.
_TAGS = ("disc", "polygon", "sphere", "box", "capsule")
_ONE: TypeAdapter[DiscSpec | PolygonSpec] = TypeAdapter(ObstacleSpec)
_LIST: TypeAdapter[list[DiscSpec | PolygonSpec]] = TypeAdapter(list[ObstacleSpec])


def error_path(loc: Sequence[str | int]) -> str:
    """A pydantic error location as the dotted key path of the table (union tags dropped)."""
    return ".".join(str(p) for p in loc if p not in _TAGS)


def _validate(adapter: TypeAdapter[Any], data: Any, field: str) -> Any:
    try:
        return adapter.validate_python(data)
    except ValidationError as err:
        first = err.errors()[0]
        path = error_path(first["loc"])
        msg = "unknown key" if first["type"] == "extra_forbidden" else \
            str(first["msg"]).removeprefix("Value error, ")
        raise ConfigError(msg, field=f"{field}.{path}" if path else field) from None


def parse_obstacles(data: Any, field: str = "obstacles") -> list[Obstacle]:
    """Obstacle tables (scene or wire dicts) → geometry; :class:`ConfigError` names the key
    (``obstacles.0.radius_m``)."""
    return [s.geometry() for s in _validate(_LIST, data, field)]


def parse_obstacle(data: Any, field: str = "obstacles.0") -> Obstacle:
    """One obstacle table → :data:`Obstacle`; errors name ``field`` and the key."""
    spec: DiscSpec | PolygonSpec = _validate(_ONE, data, field)
    return spec.geometry()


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


# ===========================================================================
# Spatial obstacles (protocol version 2, docs/protocol.md): the schema only. The
# planner's 3-D distance queries are its own; this part defines what a message, a
# scene file or the planner is handed, and the object-overlap check the daemon makes
# when a goal arrives.
#
# A pose on the wire is ``[x_m, y_m, z_m, qw, qx, qy, qz]``: position, then the unit
# quaternion scalar first. Inside wamqp (RobotState, Goal, config) a pose is
# ``(x, y, z, qx, qy, qz, qw)``: :func:`pose_from_wire` / :func:`pose_to_wire` are the
# one place the two orders meet.
#
#     {shape = "sphere",  center_m = [x, y, z], radius_m = r}
#     {shape = "box",     pose = [x, y, z, qw, qx, qy, qz], size_m = [a, b, c]}
#     {shape = "capsule", pose = [x, y, z, qw, qx, qy, qz], length_m = l, radius_m = r}
#
# A box's ``size_m`` are its full edges along its own x, y, z (as ``object.size_m``);
# a capsule is the segment of ``length_m`` along its own z axis, centred at the pose,
# swept by a ball of ``radius_m`` (coal's ``Capsule(radius, length)``).

#: A quaternion on the wire whose norm is within this of 1 is renormalised (four
#: decimals typed by hand are ≈ 1e-4 off; a float32 bridge ≈ 1e-7); beyond it, refused.
QUATERNION_NORM_TOLERANCE = 1e-3


def check_unit_quaternion(value: list[float]) -> list[float]:
    """pydantic after-validator of a wire pose ``[x, y, z, qw, qx, qy, qz]``: the
    quaternion renormalised when ``|‖q‖ − 1| ≤`` :data:`QUATERNION_NORM_TOLERANCE`,
    else refused (the error names the pose's field)."""
    norm = math.sqrt(value[3] * value[3] + value[4] * value[4] + value[5] * value[5]
                     + value[6] * value[6])
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"the quaternion (entries 3-6, qw qx qy qz) has norm {norm:.6g}, "
                         f"not 1 (tolerance {QUATERNION_NORM_TOLERANCE:g})")
    if norm == 1.0:
        return value
    return [value[0], value[1], value[2], *(v / norm for v in value[3:])]


#: A point in space ``[x_m, y_m, z_m]``.
Point3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
def check_pose_size(value: Any) -> Any:
    """pydantic before-validator: a list of other than 7 entries is refused saying what
    a wire pose is (a planar ``[x, y, theta]`` sent to a spatial scene, typically)."""
    if isinstance(value, list) and len(value) != 7:
        raise ValueError(f"has {len(value)} entries; a spatial pose is "
                         "[x, y, z, qw, qx, qy, qz] (7)")
    return value


#: A pose on the wire: ``[x_m, y_m, z_m, qw, qx, qy, qz]``, the quaternion unit (within
#: :data:`QUATERNION_NORM_TOLERANCE`, then renormalised).
WirePose = Annotated[list[Finite], BeforeValidator(check_pose_size),
                     AfterValidator(check_unit_quaternion)]


def pose_from_wire(pose: Sequence[float]) -> np.ndarray:
    """A wire pose ``[x, y, z, qw, qx, qy, qz]`` as wamqp's ``(x, y, z, qx, qy, qz, qw)``."""
    p = np.asarray(pose, dtype=float)
    return np.concatenate([p[:3], p[4:7], p[3:4]])


def pose_to_wire(pose: Sequence[float] | np.ndarray) -> list[float]:
    """wamqp's ``(x, y, z, qx, qy, qz, qw)`` as a wire pose ``[x, y, z, qw, qx, qy, qz]``."""
    p = [float(v) for v in pose]
    return [p[0], p[1], p[2], p[6], p[3], p[4], p[5]]


class SphereSpec(_Spec):
    """A ball in space: centre [m], radius [m] (> 0)."""

    shape: Literal["sphere"]
    center_m: Point3
    radius_m: PositiveFinite



class BoxSpec(_Spec):
    """A box: pose (centre and orientation), full edges [m] along its own x, y, z."""

    shape: Literal["box"]
    pose: WirePose
    size_m: Annotated[list[PositiveFinite], Field(min_length=3, max_length=3)]



class CapsuleSpec(_Spec):
    """A capsule: the segment of ``length_m`` along its own z axis, centred at ``pose``,
    swept by a ball of ``radius_m`` [m]."""

    shape: Literal["capsule"]
    pose: WirePose
    length_m: PositiveFinite
    radius_m: PositiveFinite


SpatialSpec = SphereSpec | BoxSpec | CapsuleSpec
#: One spatial obstacle table, tagged by ``shape``.
SpatialObstacleSpec = Annotated[SpatialSpec, Field(discriminator="shape")]
_LIST3: TypeAdapter[list[SpatialSpec]] = TypeAdapter(list[SpatialObstacleSpec])


def parse_spatial_obstacles(data: Any, field: str = "obstacles") -> list[SpatialSpec]:
    """Spatial obstacle tables (scene or wire dicts) → validated specs; a
    :class:`ConfigError` names the key (``obstacles.0.pose``)."""
    return list(_validate(_LIST3, data, field))
