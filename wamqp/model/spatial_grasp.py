"""Finding and checking the initial grasp of a spatial scene (``dimension = 3``).

The 3-D counterpart of :mod:`wamqp.model.grasp_search` (which dispatches here), with the
same two halves.

**Check** (:func:`spatial_grasp_report`). The servo references ``q_ref = q_init_rad``
grasp the object when :func:`~wamqp.model.spatial_statics.initial_equilibrium` (the
enclosure closes on the object at ``object.pose_init``, then its weight is applied) has

1. converged (``‖R‖_∞ < 1e-8`` N, N·m);
2. at least :data:`MIN_CONTACTS` touching links;
3. a well-conditioned ``H = G K Gᵀ`` (6×6, every touching contact sticking):
   ``cond(S H S) ≤`` :data:`~wamqp.model.grasp_search.MAX_H_CONDITION`,
   ``S = diag(1, 1, 1, 1/ℓ, 1/ℓ, 1/ℓ)`` with ``ℓ`` the object's characteristic length;
4. every touching normal force inside ``[force_min_n, force_max_n]``;
5. every touching contact's force inside the friction pyramid the controller uses
   (``contacts.friction_pyramid_facets`` facets, ``μ_s = (1 − friction_margin) μ``):
   the weight is carried with the configured safety margin.

**Search** (:func:`find_spatial_grasp`). With the object held at its nominal pose,
find actual joint positions ``q`` such that each link of the touching set ``T``
penetrates ``δ_d = f_d / k_n``, the relaxed normal forces balance each other
(``Σ f_n,i n_i = 0`` and ``Σ f_n,i r_i × n_i = 0``: the unloaded closing of check 1),
no touching link lies within ``asin τ`` of flat on a face (:data:`FLAT_TOLERANCE`),
every other candidate keeps ``δ_j ≤ −c`` and links on different chains keep ``c`` apart,
within the joint box — a bounded nonlinear least-squares problem
(``scipy.optimize.least_squares``) restarted from the scene's ``q_init_rad`` and then
seeded random joint vectors. Then ``q_ref = q + K_θ⁻¹ Jᵀ f`` and the check above decides.
The weight is left to the check: it is carried by the tangential springs stretched as the
object sags, which a larger preload ``f_d`` makes easier to fit in the pyramid.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from wamqp.config import SceneConfig
from wamqp.exceptions import ConfigError, EquilibriumError
from wamqp.model.grasp_search import MAX_H_CONDITION, SearchResidual, screened_starts
from wamqp.model.primitives import (
    ObjectGeometry,
    primitive_from_config,
    segment_distance,
    signed_distance,
)
from wamqp.model.robot import RobotModel
from wamqp.model.spatial_maps import (
    friction_pyramid,
    quaternion_to_rotation,
    squeeze_free_twists,
    sticking_maps_at,
)
from wamqp.model.spatial_statics import (
    SpatialEquilibrium,
    SpatialStaticSolver,
    initial_equilibrium,
    spatial_contact_law,
)

log = logging.getLogger("wamqp.grasp")

#: Fewest touching links of a spatial grasp (a box needs four to be held all round).
MIN_CONTACTS = 4
#: The search keeps each touching link at least ``asin(τ)`` (≈ 11°) from lying flat on
#: a face: a flat link is a line contact, which one witness point per link represents
#: only discontinuously (the point jumps between the ends as the link tilts).
FLAT_TOLERANCE = 0.2


def object_geometry(cfg: SceneConfig, robot: RobotModel) -> ObjectGeometry:
    """The capsules-vs-object geometry of a spatial scene (closed form or coal per shape)."""
    kin = robot.kinematics(np.asarray(cfg.grasp.q_init_rad, dtype=float))
    length = np.linalg.norm(kin.seg_b_m - kin.seg_a_m, axis=1)  # rigid: any q will do
    return ObjectGeometry(primitive_from_config(cfg.object), robot.radius_m, length)


def nominal_pose(cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """``object.pose_init`` as (position [m], rotation matrix)."""
    pose = np.asarray(cfg.object.pose_init, dtype=float)
    return pose[:3], quaternion_to_rotation(pose[3:])


@dataclass
class SpatialGraspReport:
    """The initial grasp of a spatial scene at ``q_ref_rad``; ``problems`` empty = good."""

    q_ref_rad: np.ndarray
    equilibrium: SpatialEquilibrium | None
    touching: list[str]
    forces_n: np.ndarray  # (k, 3) per candidate link
    residual_n: float
    h_condition: float  # cond(S H S)
    #: Largest ``‖f_t‖ / (μ_s cos(π/m) f_n)`` over the touching links (≤ 1: inside).
    friction_use: float
    problems: list[str] = field(default_factory=list)
    h_condition_si: float = float("inf")
    #: Squeeze-free object directions of the settled grasp, every touching link sticking
    #: (:func:`~wamqp.model.spatial_maps.squeeze_free_twists`; 6: it can move the object
    #: anywhere nearby without squeezing). Informative, not a check.
    free_directions: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems


def spatial_grasp_report(cfg: SceneConfig, robot: RobotModel,
                         q_ref_rad: np.ndarray) -> SpatialGraspReport:
    """Apply checks 1–5 of the module docstring to servo references ``q_ref_rad``."""
    q_ref = np.asarray(q_ref_rad, dtype=float)
    geom = object_geometry(cfg, robot)
    solver = SpatialStaticSolver(robot, geom, spatial_contact_law(cfg))
    p0, R0 = nominal_pose(cfg)
    try:
        eq = initial_equilibrium(solver, q_ref, p0, R0)
    except EquilibriumError as err:
        best: SpatialEquilibrium = err.result  # type: ignore[assignment]
        touching = [robot.link_names[i] for i in np.nonzero(best.touching)[0]]
        why = ("no candidate link touches the object" if not touching else
               f"only {', '.join(touching)} touch(es) and cannot hold it")
        return SpatialGraspReport(q_ref, None, touching, best.forces_n, best.residual,
                                  np.inf, np.inf, [
                                      f"the object does not settle in static equilibrium "
                                      f"({why}; residual {best.residual:.3g} N after "
                                      f"{best.iterations} iterations)"])
    idx = np.nonzero(eq.touching)[0]
    touching = [robot.link_names[i] for i in idx]
    problems = []
    if idx.size < MIN_CONTACTS:
        problems.append(f"{idx.size} touching link(s) ({', '.join(touching) or 'none'}), "
                        f"need at least {MIN_CONTACTS}")
    c = cfg.contacts
    maps, _ = sticking_maps_at(robot, geom, eq.q_rad, eq.position_m, eq.rotation,
                               c.normal_stiffness_n_per_m, c.tangential_stiffness_n_per_m,
                               cfg.robot.joint_stiffness_nm_per_rad)
    ell = primitive_from_config(cfg.object).characteristic_length_m
    S = np.diag([1.0, 1.0, 1.0] + [1.0 / ell] * 3)
    cond = float(np.linalg.cond(S @ maps.H @ S)) if idx.size else np.inf
    if not cond <= MAX_H_CONDITION:
        problems.append(f"H = G K Gᵀ is ill-conditioned: cond(S H S) = {cond:.3g} > "
                        f"{MAX_H_CONDITION:.0e}")
    lo, hi = cfg.grasp.force_min_n, cfg.grasp.force_max_n
    fn = eq.forces_n[:, 0]
    for i in idx:
        if not lo <= fn[i] <= hi:
            problems.append(f"{robot.link_names[i]} presses {fn[i]:.3g} N, outside the force "
                            f"window [{lo}, {hi}] N")
    facets = c.friction_pyramid_facets
    mu_s = (1.0 - cfg.controller.friction_margin) * c.friction_mu
    A = friction_pyramid(facets, mu_s)
    use = 0.0
    for i in idx:
        ratio = float(np.linalg.norm(eq.forces_n[i, 1:]) / (mu_s * np.cos(np.pi / facets)
                                                           * fn[i]))
        use = max(use, ratio)
        if np.any(A @ eq.forces_n[i] > 0.0):
            problems.append(f"{robot.link_names[i]}: tangential force "
                            f"{np.linalg.norm(eq.forces_n[i, 1:]):.3g} N leaves the friction "
                            f"pyramid (μ_s = {mu_s:.3g}, {facets} facets) at f_n = "
                            f"{fn[i]:.3g} N")
    moved = float(np.linalg.norm(eq.position_m - p0))
    if problems and moved > 0.1 * ell:
        problems.append(f"the object settles {moved:.3g} m away from object.pose_init")
    free = squeeze_free_twists(maps, ell).shape[1] if idx.size else 0
    return SpatialGraspReport(q_ref, eq, touching, eq.forces_n, eq.residual, cond, use,
                              problems, maps.h_condition, free)


@dataclass
class SpatialGraspSearch:
    """Result of :func:`find_spatial_grasp`."""

    q_init_rad: np.ndarray
    q_rad: np.ndarray
    links: list[str]
    report: SpatialGraspReport
    preload_n: float
    starts: int
    evaluations: int


class _Residual(SearchResidual):
    """The least-squares residual of the search, in preloads (module docstring)."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel, touch: np.ndarray,
                 preload_n: float, clearance_m: float, reg_weight: float) -> None:
        super().__init__(cfg, robot, touch, preload_n, clearance_m, reg_weight)
        self.geometry = object_geometry(cfg, robot)
        self.p0, self.R0 = nominal_pose(cfg)
        self.ell = primitive_from_config(cfg.object).characteristic_length_m
        kin = robot.kinematics(np.asarray(cfg.grasp.q_init_rad, dtype=float))
        self.length_m = np.linalg.norm(kin.seg_b_m - kin.seg_a_m, axis=1)

    def contacts(self, q: np.ndarray):
        kin = self.robot.kinematics(q)
        return kin, self.geometry(kin.seg_a_m, kin.seg_b_m, self.p0, self.R0)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        kin, geo = self.contacts(q)
        d = geo.penetration_m
        fn = self.k_n * np.maximum(d, 0.0)
        force = fn @ geo.normal
        torque = fn @ np.cross(geo.lever_m, geo.normal)
        unit = self.k_n * self.delta_d
        return np.concatenate([
            (d[self.touch] - self.delta_d) / self.delta_d,
            force / unit, torque / (unit * self.ell),
            self._flatness(kin, d),
            np.maximum(d[~self.touch] + self.clearance_m, 0.0) / self.delta_d,
            self.reg_weight * (q - self.q_start),
        ])

    def _flatness(self, kin, penetration_m: np.ndarray) -> np.ndarray:
        """``max(0, τ − Δ/ℓ_i)`` per touching link, in preloads: ``Δ`` the rise of the
        signed distance from the contact to the higher capsule end, ``ℓ_i`` the capsule
        length. Zero unless a link lies within ``asin τ`` of flat on a face."""
        ends_sd = np.maximum(self._end_sd(kin.seg_a_m), self._end_sd(kin.seg_b_m))
        rise = ends_sd - (self.robot.radius_m - penetration_m)
        short = np.maximum(FLAT_TOLERANCE - rise / self.length_m, 0.0)
        return short[self.touch] / FLAT_TOLERANCE

    def _end_sd(self, points_m: np.ndarray) -> np.ndarray:
        return signed_distance(self.geometry.prim, (points_m - self.p0) @ self.R0)[0]

    def arm_gap_m(self, q: np.ndarray) -> float:
        if not self.pairs.size:
            return float("inf")
        kin = self.robot.kinematics(q)
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        d = segment_distance(kin.seg_a_m[i], kin.seg_b_m[i], kin.seg_a_m[j], kin.seg_b_m[j])
        return float((d - self.robot.radius_m[i] - self.robot.radius_m[j]).min())


def find_spatial_grasp(cfg: SceneConfig, robot: RobotModel, links: Sequence[str] | None,
                       *, preload_n: float | None = None, clearance_m: float = 0.005,
                       max_starts: int = 24, seed: int = 0, reg_weight: float = 1e-3,
                       links_field: str = "contacts.links") -> SpatialGraspSearch:
    """Servo references with ``links`` (default: every candidate) pressing ``preload_n``
    each, accepted when :func:`spatial_grasp_report` passes with exactly those touching.

    Raises :class:`ConfigError` naming ``links_field`` when no start succeeds (the last
    reason in the message) or ``--preload-n`` for a preload outside the window.
    """
    f_d = float(cfg.grasp.force_desired_n if preload_n is None else preload_n)
    if not (np.isfinite(f_d) and cfg.grasp.force_min_n <= f_d <= cfg.grasp.force_max_n):
        raise ConfigError(f"{f_d} N is outside the force window [{cfg.grasp.force_min_n}, "
                          f"{cfg.grasp.force_max_n}] N", field="--preload-n")
    links = list(robot.link_names if links is None else links)
    for n in links:
        if n not in robot.link_names:
            raise ConfigError(f"{n!r} is not one of contacts.links "
                              f"({', '.join(robot.link_names)})", field=links_field)
    if len(links) < MIN_CONTACTS:
        raise ConfigError(f"need at least {MIN_CONTACTS} links, have {len(links)}",
                          field=links_field)
    touch = np.array([n in links for n in robot.link_names])
    res = _Residual(cfg, robot, touch, f_d, clearance_m, reg_weight)
    note = "no start converged"
    for count, q, q_ref, report, why in screened_starts(
            cfg, robot, res, res.contacts, spatial_grasp_report, links,
            max_starts=max_starts, seed=seed, clearance_m=clearance_m, max_error=0.05,
            max_nfev=600):
        if not why:
            log.info("start %d accepted (%d residual evaluations in all)", count,
                     res.evaluations)
            return SpatialGraspSearch(q_ref, q, links, report, f_d, count, res.evaluations)
        note = why
        log.info("%s", note)
    raise ConfigError(f"no spatial grasp with {', '.join(links)} at {f_d} N found in "
                      f"{max_starts} starts (last: {note})", field=links_field)
