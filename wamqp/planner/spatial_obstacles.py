"""Spatial obstacles and the clearance of a spatial system state (``dimension = 3``).

Shapes in the world frame, lengths in metres. An obstacle *table* (a scene's
``.goal.toml`` or a goal message) has one schema, protocol v2's, in
:mod:`wamqp.planner.obstacles` (``SphereSpec``, ``BoxSpec``, ``CapsuleSpec``; poses in
the wire order ``[x, y, z, qw, qx, qy, qz]``, unknown keys, NaN/inf, wrong lengths and
non-unit quaternions refused naming the dotted path):

- ``{shape = "sphere", center_m = [x, y, z], radius_m = r}``;
- ``{shape = "box", pose = [x, y, z, qw, qx, qy, qz], size_m = [lx, ly, lz]}`` (full
  edges along the box's own axes);
- ``{shape = "capsule", pose = […], length_m = l, radius_m = r}`` (its segment runs
  along the pose's local z, ``±l/2`` about the position).

:class:`SpatialObstacle` is its geometry, with the pose in wamqp's internal order
``(x, y, z, qx, qy, qz, qw)`` (converted once, :meth:`SpatialObstacle.from_spec`).

**Distances are coal's** (GJK/EPA, ``coal.distance``; tolerance 1e-9 as in
:class:`wamqp.model.primitives.CoalGeometry`): each link capsule (the robot's contact
capsules, :class:`~wamqp.model.robot.Capsule`) and the held object (its primitive at
the current pose) against every obstacle, and capsule pairs on *different* kinematic
chains (self-collision of the arms). A value ``< 0`` means overlap (coal returns a
negative penetration depth then). The object and the links touch by design, so those
pairs are excluded. The closed forms the tests compare with: capsule–sphere
``dist([a, b], c) − r − ρ``, capsule–capsule ``dist([a, b], [a', b']) − r − r'``,
capsule–box the minimum over the segment of the box's signed distance, minus ``r``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from wamqp.exceptions import ConfigError
from wamqp.model.primitives import GJK_TOLERANCE, Primitive, coal_shape, cross3
from wamqp.planner.obstacles import (
    BoxSpec,
    Clearance,
    SpatialSpec,
    SphereSpec,
    pose_from_wire,
    pose_to_wire,
)
from wamqp.planner.obstacles import parse_spatial_obstacles as parse_wire_obstacles


def parse_spatial_obstacles(data: Any, field: str = "obstacles") -> list[SpatialObstacle]:
    """Validate a list of obstacle tables with the one spatial schema
    (:func:`wamqp.planner.obstacles.parse_spatial_obstacles`, protocol v2's: wire poses
    ``[x, y, z, qw, qx, qy, qz]``) and build their geometry; a :class:`ConfigError`
    names the key (``obstacles.0.pose``)."""
    return [SpatialObstacle.from_spec(spec) for spec in parse_wire_obstacles(data, field)]


def pose_rotation(pose: np.ndarray) -> np.ndarray:
    """Rotation matrix of a pose ``[x, y, z, qx, qy, qz, qw]`` (quaternion normalised)."""
    qx, qy, qz, qw = np.asarray(pose, dtype=float)[3:7]
    return pin.Quaternion(qw, qx, qy, qz).normalized().toRotationMatrix()


@dataclass(frozen=True)
class SpatialObstacle:
    """One obstacle: shape tag, pose ``[x, y, z, qx, qy, qz, qw]``, dimensions [m].

    ``dims`` is ``(r,)`` for a sphere, the full edges ``(lx, ly, lz)`` for a box,
    ``(length, r)`` for a capsule.
    """

    shape: str
    pose: np.ndarray
    dims: tuple[float, ...]

    @classmethod
    def from_spec(cls, spec: SpatialSpec) -> SpatialObstacle:
        """The geometry of a validated obstacle table (wire pose converted once here)."""
        if isinstance(spec, SphereSpec):
            return cls.sphere(np.asarray(spec.center_m, dtype=float), float(spec.radius_m))
        pose = pose_from_wire(spec.pose)
        if isinstance(spec, BoxSpec):
            return cls.box(pose, np.asarray(spec.size_m, dtype=float))
        return cls.capsule(pose, float(spec.length_m), float(spec.radius_m))

    @classmethod
    def sphere(cls, center_m: np.ndarray, radius_m: float) -> SpatialObstacle:
        return cls("sphere", np.concatenate([center_m, [0.0, 0.0, 0.0, 1.0]]), (radius_m,))

    @classmethod
    def box(cls, pose: np.ndarray, size_m: np.ndarray) -> SpatialObstacle:
        return cls("box", np.asarray(pose, dtype=float), tuple(float(v) for v in size_m))

    @classmethod
    def capsule(cls, pose: np.ndarray, length_m: float, radius_m: float) -> SpatialObstacle:
        return cls("capsule", np.asarray(pose, dtype=float), (length_m, radius_m))

    @property
    def position_m(self) -> np.ndarray:
        return self.pose[:3]

    @property
    def rotation(self) -> np.ndarray:
        return pose_rotation(self.pose)

    def segment_m(self) -> tuple[np.ndarray, np.ndarray]:
        """A capsule's core segment ``(a, b)`` in the world [m]."""
        half = 0.5 * self.dims[0] * self.rotation[:, 2]
        return self.position_m - half, self.position_m + half

    def to_dict(self) -> dict[str, Any]:
        """The obstacle's table in the schema's (wire) pose order."""
        p = pose_to_wire(self.pose)
        if self.shape == "sphere":
            return {"shape": "sphere", "center_m": p[:3], "radius_m": self.dims[0]}
        if self.shape == "box":
            return {"shape": "box", "pose": p, "size_m": list(self.dims)}
        return {"shape": "capsule", "pose": p, "length_m": self.dims[0],
                "radius_m": self.dims[1]}


def _rotations_from_z(axes: np.ndarray) -> np.ndarray:
    """Rotations (k, 3, 3) whose z-columns are ``axes`` (k, 3) normalised (capsules'
    own frames; a zero axis gets the world z), all at once: one set of array
    operations per state instead of one per capsule."""
    axes = np.asarray(axes, dtype=float).reshape(-1, 3)
    n = np.linalg.norm(axes, axis=1, keepdims=True)
    z = np.where(n > 1e-15, axes / np.maximum(n, 1e-300), np.array([0.0, 0.0, 1.0]))
    helper = np.where((np.abs(z[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]),
                      np.array([0.0, 1.0, 0.0]))
    x = cross3(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, cross3(z, x), z], axis=2)


def _bounding_radius(o: SpatialObstacle) -> float:
    """Radius of the smallest sphere about the obstacle's position holding it [m]."""
    if o.shape == "sphere":
        return float(o.dims[0])
    if o.shape == "box":
        return 0.5 * float(np.linalg.norm(o.dims))
    return 0.5 * float(o.dims[0]) + float(o.dims[1])


class SpatialDistance:
    """coal distance queries between link capsules, the held object and obstacles."""

    def __init__(self, obstacles: Sequence[SpatialObstacle], capsule_radius_m: np.ndarray,
                 capsule_length_m: np.ndarray, object_primitive: Primitive | None) -> None:
        import coal

        self._coal = coal
        self.obstacles = list(obstacles)
        self.request = coal.DistanceRequest()
        self.request.gjk_tolerance = GJK_TOLERANCE
        self.request.epa_tolerance = GJK_TOLERANCE
        self.result = coal.DistanceResult()
        self._obs = [(self._shape(o), coal.Transform3s(o.rotation, o.position_m))
                     for o in self.obstacles]
        self._caps = [coal.Capsule(float(r), float(ln))
                      for r, ln in zip(capsule_radius_m, capsule_length_m, strict=True)]
        self._object = coal_shape(object_primitive) if object_primitive else None
        # bounding spheres (centre, radius) of the capsules and obstacles: the broad
        # phase of :meth:`clearance`
        self._cap_bound = 0.5 * np.asarray(capsule_length_m, dtype=float) \
            + np.asarray(capsule_radius_m, dtype=float)
        self._obs_centre = np.array([o.position_m for o in self.obstacles]).reshape(-1, 3)
        self._obs_bound = np.array([_bounding_radius(o) for o in self.obstacles])

    def _shape(self, o: SpatialObstacle) -> Any:
        coal = self._coal
        if o.shape == "sphere":
            return coal.Sphere(o.dims[0])
        if o.shape == "box":
            return coal.Box(*o.dims)
        return coal.Capsule(o.dims[1], o.dims[0])

    def _distance(self, s1: Any, t1: Any, s2: Any, t2: Any) -> float:
        self.result.clear()
        return float(self._coal.distance(s1, t1, s2, t2, self.request, self.result))

    def _capsule_tfs(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray) -> list[Any]:
        a, b = np.asarray(seg_a_m, dtype=float), np.asarray(seg_b_m, dtype=float)
        tf = self._coal.Transform3s
        return [tf(R, c) for R, c in zip(_rotations_from_z(b - a), 0.5 * (a + b), strict=True)]

    def capsules_to_obstacle(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray, index: int,
                             tfs: list[Any] | None = None) -> np.ndarray:
        """Distance of every link capsule to obstacle ``index`` (k,) [m]; ``tfs``: the
        capsules' transforms when the caller already has them."""
        shape, tf = self._obs[index]
        tfs = self._capsule_tfs(seg_a_m, seg_b_m) if tfs is None else tfs
        return np.array([self._distance(c, t, shape, tf)
                         for c, t in zip(self._caps, tfs, strict=True)])

    def object_to_obstacle(self, object_pose: np.ndarray, index: int) -> float:
        """Distance of the held object at ``object_pose`` to obstacle ``index`` [m]."""
        if self._object is None:
            return math.inf
        shape, tf = self._obs[index]
        tf_o = self._coal.Transform3s(pose_rotation(object_pose), np.asarray(object_pose[:3]))
        return self._distance(self._object, tf_o, shape, tf)

    def capsule_pair(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray, i: int, j: int) -> float:
        """Distance between link capsules ``i`` and ``j`` [m]."""
        ti, tj = self._capsule_tfs(seg_a_m[[i, j]], seg_b_m[[i, j]])
        return self._distance(self._caps[i], ti, self._caps[j], tj)

    def clearance(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray, object_pose: np.ndarray,
                  pairs: np.ndarray) -> Clearance:
        """Clearance of a spatial state (module docstring); ``pairs`` from
        :func:`wamqp.planner.obstacles.self_collision_pairs`.

        **Broad phase, exact minima.** Two shapes inside spheres ``(c₁, ρ₁)``,
        ``(c₂, ρ₂)`` are at least ``‖c₁ − c₂‖ − ρ₁ − ρ₂`` apart (their penetration, if
        any, is at most the spheres'), so coal is asked about the capsule–obstacle
        and capsule–capsule pairs in increasing order of that bound, and a part's
        queries stop once the next bound is not below its least distance so far:
        every part (links, object, self) is its exact minimum over all its pairs,
        from about a third of the queries (the arms' far links and pairs are never
        asked)."""
        a, b = np.asarray(seg_a_m, dtype=float), np.asarray(seg_b_m, dtype=float)
        centre = 0.5 * (a + b)
        rotations = _rotations_from_z(b - a)
        tfs: dict[int, Any] = {}
        caps = self._caps

        def tf(i: int) -> Any:
            if i not in tfs:
                tfs[i] = self._coal.Transform3s(rotations[i], centre[i])
            return tfs[i]

        def least(bounds: np.ndarray, exact: Any) -> float:
            out = math.inf
            order = np.argsort(bounds, kind="stable")
            for flat in order:
                if bounds[flat] >= out:
                    break
                out = min(out, exact(int(flat)))
            return out

        n_obs = len(self._obs)
        links = obj = math.inf
        if n_obs and len(caps):
            lb = (np.linalg.norm(centre[:, None, :] - self._obs_centre[None], axis=2)
                  - self._cap_bound[:, None] - self._obs_bound[None]).ravel()

            def link_obstacle(flat: int) -> float:
                i, j = divmod(flat, n_obs)
                shape, tf_o = self._obs[j]
                return self._distance(caps[i], tf(i), shape, tf_o)

            links = least(lb, link_obstacle)
        for i in range(n_obs):
            obj = min(obj, self.object_to_obstacle(object_pose, i))
        selfd = math.inf
        pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
        if len(pairs):
            lb = (np.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]], axis=1)
                  - self._cap_bound[pairs[:, 0]] - self._cap_bound[pairs[:, 1]])

            def capsule_capsule(k: int) -> float:
                i, j = pairs[k]
                return self._distance(caps[i], tf(i), caps[j], tf(j))

            selfd = least(lb, capsule_capsule)
        return Clearance(min(links, obj, selfd), links, obj, selfd)


def check_obstacles_clear(dist: SpatialDistance, seg_a_m: np.ndarray, seg_b_m: np.ndarray,
                          object_pose: np.ndarray, d_safe_m: float, *,
                          what: str, field: str = "obstacles") -> None:
    """Refuse an obstacle closer than ``d_safe`` to the object or a link in a state
    (``what``: "start", "goal") with a :class:`ConfigError` naming ``obstacles.<i>``."""
    for i, ob in enumerate(dist.obstacles):
        d_obj = dist.object_to_obstacle(object_pose, i)
        d_link = float(dist.capsules_to_obstacle(seg_a_m, seg_b_m, i).min()) \
            if seg_a_m.size else math.inf
        d = min(d_obj, d_link)
        if d < d_safe_m:
            part = "object" if d_obj <= d_link else "arm links"
            raise ConfigError(
                f"the {ob.shape} overlaps or comes within d_safe ({d_safe_m * 1e3:.1f} mm) "
                f"of the {part} at the {what} ({d * 1e3:.1f} mm)", field=f"{field}.{i}")
