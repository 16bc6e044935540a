"""Finding and checking an initial grasp ``grasp.q_init_rad`` of a scene.

**Check** (:func:`grasp_report`, :func:`check_initial_grasp`, run when a scene loads).
The servo references ``q_ref = q_init_rad`` grasp the disc when their static
equilibrium (:func:`~wamqp.model.equilibrium.initial_equilibrium`, from the nominal
pose ``object.pose_init``) has

1. converged (``‖R‖_∞ < 1e-9`` N, N·m);
2. at least two touching contacts (``δ_i > 0``);
3. a well-conditioned ``H = G K Gᵀ`` (every touching contact sticking, ``K`` the
   contacts in series with the servos): ``cond(S H S) ≤`` :data:`MAX_H_CONDITION`
   with ``S = diag(1, 1, 1/R)``, so that translations [m] and rotations scaled by the
   disc radius [rad·R = m] weigh alike and the number does not depend on the units;
4. every touching contact's normal force inside ``[force_min_n, force_max_n]``.

**Search** (:func:`find_grasp`). Given the links that should touch (set ``T``) and a
preload ``f_d`` [N] per touching contact, find the *actual* joint positions ``q``
with the object held at its nominal pose ``x_o`` such that, with the relaxed
initial springs (``f_t = 0``: the tangential springs start unstretched),

- each ``i ∈ T`` penetrates ``δ_i(q) = δ_d = f_d / k_n`` [m]  (so ``f_n,i = f_d``);
- the object is balanced, ``Σ_i k_n max(δ_i, 0) n_i + w_ext,xy = 0`` [N] (a disc's
  normal forces pass through its centre, so the torque row holds iff ``τ_ext = 0``);
- every other candidate link keeps ``δ_j ≤ −c`` (clearance ``c`` [m]); capsules on
  different chains keep ``c`` from each other (checked on each solution);
- within the URDF limits less ``robot.position_margin_rad``.

These are the residuals of a bounded nonlinear least-squares problem
(``scipy.optimize.least_squares``, trust-region reflective, finite-difference
Jacobian), each divided by ``δ_d`` (i.e. measured in preloads), plus a weak pull
``w_reg (q − q_start)`` toward the start that picks the nearest of the many
solutions. It is restarted from the scene's ``q_init_rad`` and then from seeded
random joint vectors until a start passes the check above. The servo references are
then the joint equation of the equilibrium solved for ``q_ref``::

    K_θ (q_ref − q) = Jᵀ f     ⇒     q_ref = q + K_θ⁻¹ Jᵀ f        [rad]

and the scene's own equilibrium at ``q_ref`` confirms it: it starts from an exact
equilibrium, so the object stays at the nominal pose (to the least-squares tolerance).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from wamqp.config import SceneConfig
from wamqp.exceptions import ConfigError, EquilibriumError
from wamqp.model.contacts import capsule_disc_geometry
from wamqp.model.equilibrium import (
    Equilibrium,
    StaticSolver,
    contact_law,
    initial_equilibrium,
)
from wamqp.model.grasp import sticking_maps_at
from wamqp.model.robot import RobotModel, load_robot
from wamqp.planner.obstacles import chain_ids, segment_segment_distance, self_collision_pairs

log = logging.getLogger("wamqp.grasp")

#: Largest accepted ``cond(S H S)`` of the initial grasp (see module docstring).
#: The default cradle has 1.3; a grasp whose contacts cannot hold one direction of
#: object motion has ∞. 1e4 leaves the controller's own rank test (``cond(H) < 1e8``
#: unscaled) far away for any disc radius above 1 mm.
MAX_H_CONDITION = 1e4
#: Fewest touching contacts of a grasp.
MIN_CONTACTS = 2


@dataclass
class GraspReport:
    """The initial grasp of a scene at servo references ``q_ref_rad``.

    ``equilibrium`` is None when it did not converge; ``problems`` lists every check
    that failed, in words (empty: the grasp is good).
    """

    q_ref_rad: np.ndarray
    equilibrium: Equilibrium | None
    touching: list[str]
    forces_n: np.ndarray  # (k, 2) per candidate link
    residual_n: float  # equilibrium residual ‖R‖_∞ [N, N·m]
    balance_n: float  # ‖G f + w_ext‖_∞ at the equilibrium [N, N·m]
    h_condition: float  # cond(S H S)
    problems: list[str] = field(default_factory=list)
    #: cond(H) in SI units (mixed N/m, N/rad, N·m/rad): what the controller's rank test
    #: (``grasp_maps``, < 1e8) sees.
    h_condition_si: float = float("inf")

    @property
    def ok(self) -> bool:
        return not self.problems


def _scaled_condition(H: np.ndarray, disc_radius_m: float) -> float:
    S = np.diag([1.0, 1.0, 1.0 / disc_radius_m])
    return float(np.linalg.cond(S @ H @ S))


def grasp_report(cfg: SceneConfig, robot: RobotModel, q_ref_rad: np.ndarray) -> GraspReport:
    """Apply checks 1–4 of the module docstring to servo references ``q_ref_rad``."""
    q_ref = np.asarray(q_ref_rad, dtype=float)
    solver = StaticSolver(robot, contact_law(cfg))
    try:
        eq = initial_equilibrium(solver, q_ref, np.asarray(cfg.object.pose_init))
    except EquilibriumError as err:
        best: Equilibrium = err.result  # type: ignore[assignment]
        fn = best.forces_n[:, 0]
        touching = [robot.link_names[i] for i in np.nonzero(fn > 0)[0]]
        why = ("no candidate link touches the disc" if not touching else
               f"only {', '.join(touching)} touch(es) and cannot balance it")
        return GraspReport(q_ref, None, touching, best.forces_n, best.residual, np.inf, np.inf,
                           [f"the object does not settle in static equilibrium ({why}; "
                            f"residual {best.residual:.3g} N after {best.iterations} "
                            "iterations)"], np.inf)
    fn = eq.forces_n[:, 0]
    touch_idx = np.nonzero(fn > 0)[0]
    touching = [robot.link_names[i] for i in touch_idx]
    problems = []
    if touch_idx.size < MIN_CONTACTS:
        problems.append(f"{touch_idx.size} touching contact(s) ({', '.join(touching) or 'none'})"
                        f", need at least {MIN_CONTACTS}")
    maps = sticking_maps_at(robot, eq.q_rad, eq.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)
    cond = _scaled_condition(maps.H, cfg.object.radius_m) if touch_idx.size else np.inf
    if not cond <= MAX_H_CONDITION:
        problems.append(f"H = G K Gᵀ is ill-conditioned: cond(S H S) = {cond:.3g} > "
                        f"{MAX_H_CONDITION:.0e}")
    balance = np.asarray(cfg.object.wrench_ext, dtype=float)
    if touch_idx.size:
        balance = maps.G @ eq.forces_n[touch_idx].reshape(-1) + balance
    lo, hi = cfg.grasp.force_min_n, cfg.grasp.force_max_n
    for i in touch_idx:
        if not lo <= fn[i] <= hi:
            problems.append(f"{robot.link_names[i]} presses {fn[i]:.3g} N, outside the force "
                            f"window [{lo}, {hi}] N")
    moved = float(np.linalg.norm(eq.object_pose[:2] - np.asarray(cfg.object.pose_init[:2])))
    if problems and moved > 0.1 * cfg.object.radius_m:
        problems.append(f"the object settles {moved:.3g} m away from object.pose_init")
    return GraspReport(q_ref, eq, touching, eq.forces_n, eq.residual,
                       float(np.abs(balance).max()), cond, problems, maps.h_condition)


def check_initial_grasp(cfg: SceneConfig, source: str | None = None) -> None:
    """Raise :class:`ConfigError` on ``grasp.q_init_rad`` unless it grasps the object
    (the disc by :func:`grasp_report`; in a spatial scene by
    :func:`~wamqp.model.spatial_grasp.spatial_grasp_report`).

    ``source`` (the scene file) only makes the suggested command concrete.
    """
    robot = load_robot(cfg, spatial=True)
    if cfg.dimension == 3:
        from wamqp.model.spatial_grasp import spatial_grasp_report

        report = spatial_grasp_report(cfg, robot, np.asarray(cfg.grasp.q_init_rad))
    else:
        report = grasp_report(cfg, robot, np.asarray(cfg.grasp.q_init_rad))
    if report.ok:
        return
    where = f" --config {source}" if source else " --config <scene.toml>"
    raise ConfigError(
        "does not grasp the object: " + "; ".join(report.problems)
        + f". Find a grasp with `wamqp grasp{where}`.",
        field="grasp.q_init_rad")


@dataclass
class GraspSearch:
    """Result of :func:`find_grasp`."""

    q_init_rad: np.ndarray  # servo references to write into the scene
    q_rad: np.ndarray  # actual joint positions (servo deflection included)
    links: list[str]  # the links asked to touch
    report: GraspReport
    preload_n: float
    preload_error_n: float  # max |f_n,i − f_d| over the links asked to touch
    starts: int  # least-squares starts used
    evaluations: int  # residual evaluations, all starts


class SearchResidual:
    """What every grasp-search residual holds: the touching set ``touch``, the target
    penetration ``δ_d = f_d / k_n`` [m], the clearance [m], the pull toward the start,
    the arm-arm capsule pairs; counts its evaluations."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel, touch: np.ndarray,
                 preload_n: float, clearance_m: float, reg_weight: float) -> None:
        self.robot = robot
        self.touch = touch
        self.k_n = cfg.contacts.normal_stiffness_n_per_m
        self.delta_d = preload_n / self.k_n
        self.clearance_m = clearance_m
        self.reg_weight = reg_weight
        self.pairs = self_collision_pairs(chain_ids(
            list(robot.model.parents), [c.joint_id for c in robot.capsules]))
        self.q_start = np.zeros(robot.n_joints)
        self.evaluations = 0


class _Residual(SearchResidual):
    """The least-squares residual of the search (module docstring), in preloads."""

    def __init__(self, cfg: SceneConfig, robot: RobotModel, touch: np.ndarray,
                 preload_n: float, clearance_m: float, reg_weight: float) -> None:
        super().__init__(cfg, robot, touch, preload_n, clearance_m, reg_weight)
        self.center = np.asarray(cfg.object.pose_init[:2], dtype=float)
        self.disc_radius_m = cfg.object.radius_m
        self.w_xy = np.asarray(cfg.object.wrench_ext[:2], dtype=float)

    def geometry(self, q: np.ndarray):
        kin = self.robot.kinematics(q)
        return kin, capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, self.robot.radius_m,
                                          self.center, self.disc_radius_m)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        _, geo = self.geometry(q)
        d = geo.penetration_m
        fn = self.k_n * np.maximum(d, 0.0)
        return np.concatenate([
            (d[self.touch] - self.delta_d) / self.delta_d,
            (fn @ geo.normal + self.w_xy) / (self.k_n * self.delta_d),
            np.maximum(d[~self.touch] + self.clearance_m, 0.0) / self.delta_d,
            self.reg_weight * (q - self.q_start),
        ])

    def arm_gap_m(self, q: np.ndarray) -> float:
        """Smallest distance between capsules on different chains [m] (inf: one chain).

        Checked on each solution rather than made a residual: it costs more than the
        rest of the residual together and is rarely the active constraint.
        """
        if not self.pairs.size:
            return float("inf")
        kin = self.robot.kinematics(q)
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        d = segment_segment_distance(kin.seg_a_m[i], kin.seg_b_m[i], kin.seg_a_m[j],
                                     kin.seg_b_m[j])
        return float((d - self.robot.radius_m[i] - self.robot.radius_m[j]).min())


def _joint_box(cfg: SceneConfig, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    margin = cfg.robot.position_margin_rad
    lo, hi = robot.q_min_rad + margin, robot.q_max_rad - margin
    return np.maximum(lo, -np.pi), np.minimum(hi, np.pi)


def _starts(cfg: SceneConfig, robot: RobotModel, count: int, seed: int):
    """The scene's ``q_init_rad`` (clipped into the box), then seeded uniform draws."""
    lo, hi = _joint_box(cfg, robot)
    yield np.clip(np.asarray(cfg.grasp.q_init_rad, dtype=float), lo, hi)
    rng = np.random.default_rng(seed)
    for _ in range(count - 1):
        yield rng.uniform(lo, hi)


def reachable_links(cfg: SceneConfig, robot: RobotModel, preload_n: float, *,
                    starts: int = 6, seed: int = 0,
                    links: Sequence[str] | None = None) -> list[str]:
    """Candidate links that can, one at a time, press the nominal disc with ``preload_n``.

    A link reaches when some joint vector in the box gives it ``δ ≥ δ_d`` (residual
    ``δ_i − δ_d`` alone, a few starts).
    """
    names = list(robot.link_names if links is None else links)
    lo, hi = _joint_box(cfg, robot)
    out = []
    for name in names:
        touch = np.array([n == name for n in robot.link_names])
        res = _Residual(cfg, robot, touch, preload_n, 0.0, 0.0)
        i = int(np.nonzero(touch)[0][0])

        def single(q: np.ndarray, res: _Residual = res, i: int = i) -> np.ndarray:
            _, geo = res.geometry(q)
            return np.array([(geo.penetration_m[i] - res.delta_d) / res.delta_d])

        for q0 in _starts(cfg, robot, starts, seed):
            sol = least_squares(single, q0, bounds=(lo, hi), max_nfev=200)
            if sol.fun[0] > -1e-3:
                out.append(name)
                break
    return out


def servo_references(kin, normal: np.ndarray, link_point_m: np.ndarray,
                     penetration_m: np.ndarray, touch: np.ndarray,
                     normal_stiffness_n_per_m: float, joint_stiffness_nm_per_rad: float
                     ) -> np.ndarray:
    """``q_ref = q + K_θ⁻¹ Jᵀ f`` [rad]: the joint equation at the actual ``q = kin.q_rad``
    with relaxed springs, ``f = (k_n max(δ, 0), 0…)`` on the ``touch`` links (any dimension)."""
    idx = np.nonzero(touch)[0]
    fn = normal_stiffness_n_per_m * np.maximum(penetration_m[idx], 0.0)
    Jp = kin.point_jacobian(idx, link_point_m[idx])
    return kin.q_rad + np.einsum("ij,ijn->n", fn[:, None] * normal[idx], Jp) \
        / joint_stiffness_nm_per_rad


def solve_start(res, q0: np.ndarray, bounds: tuple[np.ndarray, np.ndarray], count: int,
                clearance_m: float, *, max_error: float, max_nfev: int
                ) -> tuple[np.ndarray, str]:
    """One least-squares start of a grasp search: the solution and, when it is rejected,
    why (empty when kept). ``res`` is the search's residual (``q_start``, ``arm_gap_m``).

    A local minimum far from every target (a residual entry other than the pull to the
    start above ``max_error`` preloads) is rejected before the costlier equilibrium
    check, and so is a solution whose arms come closer than ``clearance_m``.
    """
    res.q_start = q0
    sol = least_squares(res, q0, bounds=bounds, max_nfev=max_nfev,
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    if np.abs(sol.fun[:-q0.shape[0]]).max() > max_error:
        log.debug("start %d: local minimum, cost %.3g", count, sol.cost)
        return sol.x, f"start {count}: least squares stopped at a local minimum"
    gap = res.arm_gap_m(sol.x)
    if gap < clearance_m:
        log.debug("start %d: arms %.1f mm apart", count, gap * 1e3)
        return sol.x, f"start {count}: arms {gap * 1e3:.1f} mm apart"
    return sol.x, ""


def screened_starts(cfg: SceneConfig, robot: RobotModel, res, geometry, report_fn,
                    links: list[str], *, max_starts: int, seed: int, clearance_m: float,
                    max_error: float, max_nfev: int):
    """The starts of a grasp search, each solved, turned into servo references and
    checked: yields ``(count, q, q_ref, report, note)``, ``note`` empty when the start
    passed (``report.ok`` with exactly ``links`` touching), else why not (``q_ref`` and
    ``report`` are then None when it failed before the check). ``geometry(q)`` gives
    ``(kin, contact geometry)``, ``report_fn(cfg, robot, q_ref)`` the check."""
    lo, hi = _joint_box(cfg, robot)
    touch = np.array([n in links for n in robot.link_names])
    for count, q0 in enumerate(_starts(cfg, robot, max_starts, seed), start=1):
        q, note = solve_start(res, q0, (lo, hi), count, clearance_m, max_error=max_error,
                              max_nfev=max_nfev)
        if note:
            yield count, q, None, None, note
            continue
        kin, geo = geometry(q)
        q_ref = servo_references(kin, geo.normal, geo.link_point_m, geo.penetration_m, touch,
                                 cfg.contacts.normal_stiffness_n_per_m,
                                 cfg.robot.joint_stiffness_nm_per_rad)
        if np.any(q_ref < robot.q_min_rad) or np.any(q_ref > robot.q_max_rad):
            yield count, q, None, None, f"start {count}: servo references outside the URDF limits"
            continue
        report = report_fn(cfg, robot, q_ref)
        extra = sorted(set(report.touching) - set(links))
        problems = report.problems + ([f"{', '.join(extra)} touch(es) too"] if extra else [])
        if problems:
            log.debug("start %d rejected: %s", count, "; ".join(problems))
        yield count, q, q_ref, report, (f"start {count}: " + "; ".join(problems)
                                        if problems else "")


def find_grasp(cfg: SceneConfig, robot: RobotModel | None = None,
               links: Sequence[str] | None = None, *, preload_n: float | None = None,
               clearance_m: float = 0.002, preload_tolerance: float = 0.05,
               max_starts: int = 24, seed: int = 0, reg_weight: float = 1e-3,
               links_field: str = "contacts.links") -> GraspSearch:
    """A balanced ``grasp.q_init_rad`` with ``links`` touching at ``preload_n`` each.

    ``links``: default, the scene's ``contacts.links`` that can reach
    (:func:`reachable_links`). ``preload_n``: default ``grasp.force_desired_n``.
    Accepted when the check of :func:`grasp_report` passes, exactly ``links`` touch,
    and every one of them presses ``f_d (1 ± preload_tolerance)``.
    Raises :class:`ConfigError` naming ``links_field`` (a link that is not a
    candidate, cannot reach, or no start succeeding), ``object.wrench_ext``
    (an external torque: relaxed normal forces cannot balance it) or
    ``--preload-n``.
    """
    robot = robot or load_robot(cfg)
    f_d = float(cfg.grasp.force_desired_n if preload_n is None else preload_n)
    if not (np.isfinite(f_d) and cfg.grasp.force_min_n <= f_d <= cfg.grasp.force_max_n):
        raise ConfigError(f"{f_d} N is outside the force window [{cfg.grasp.force_min_n}, "
                          f"{cfg.grasp.force_max_n}] N", field="--preload-n")
    if abs(cfg.object.wrench_ext[2]) > 0.0:
        raise ConfigError("an external torque cannot be balanced by the initial grasp "
                          "(its springs are relaxed: every force passes through the disc's "
                          "centre)", field="object.wrench_ext")
    if links is None:
        links = reachable_links(cfg, robot, f_d)
        dropped = [n for n in robot.link_names if n not in links]
        log.info("links that can reach the disc: %s%s", ", ".join(links) or "none",
                 f" (not: {', '.join(dropped)})" if dropped else "")
    else:
        links = list(links)
        for n in links:
            if n not in robot.link_names:
                raise ConfigError(f"{n!r} is not one of contacts.links "
                                  f"({', '.join(robot.link_names)})", field=links_field)
        far = [n for n in links if n not in reachable_links(cfg, robot, f_d, links=[n])]
        if far:
            raise ConfigError(f"{', '.join(far)} cannot reach the disc at object.pose_init "
                              f"with {f_d} N", field=links_field)
    if len(links) < MIN_CONTACTS:
        raise ConfigError(f"need at least {MIN_CONTACTS} links that reach the disc, have "
                          f"{len(links)} ({', '.join(links) or 'none'})", field=links_field)
    touch = np.array([n in links for n in robot.link_names])
    res = _Residual(cfg, robot, touch, f_d, clearance_m, reg_weight)
    best_note = "no start converged"
    best: GraspSearch | None = None
    for count, q, q_ref, report, note in screened_starts(
            cfg, robot, res, res.geometry, grasp_report, list(links), max_starts=max_starts,
            seed=seed, clearance_m=clearance_m, max_error=0.5, max_nfev=400):
        if note:
            best_note = note
            continue
        err = float(np.abs(report.forces_n[touch, 0] - f_d).max())
        found = GraspSearch(q_ref, q, list(links), report, f_d, err, count, res.evaluations)
        if best is None or err < best.preload_error_n:
            best = found
        if err <= preload_tolerance * f_d:
            log.info("start %d converged (%d residual evaluations in all)", count,
                     res.evaluations)
            return found
        log.info("start %d: balanced, but a preload is off by %.3g N", count, err)
    if best is not None:
        fn = best.report.forces_n[touch, 0]
        raise ConfigError(
            f"the best balanced grasp with {', '.join(links)} presses {fn.min():.3g}–"
            f"{fn.max():.3g} N, off the {f_d} N preload by {best.preload_error_n:.3g} N "
            f"(tolerance {preload_tolerance * f_d:.3g} N): with these contact directions "
            "equal forces cannot balance the disc; allow a larger preload tolerance or "
            "choose other links", field=links_field)
    raise ConfigError(f"no balanced grasp with {', '.join(links)} at {f_d} N found in "
                      f"{max_starts} starts (last: {best_note})", field=links_field)
