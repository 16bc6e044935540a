"""Nonlinear quasi-static equilibrium of a spatial compliant enclosure under gravity.

The 3-D counterpart of :mod:`wamqp.model.equilibrium`, written for any twist size so
that the planar solver can become its 2-D configuration later (the residual, the
Newton matrix and the step are the same formulas with 3-D frames). Unknowns: the
object pose ``(p, R)`` [m, SO(3)] and the actual joint positions ``q`` [rad], which
differ from the servo references ``q_ref`` by the servo deflection. Per contact the
normal force is ``f_n = k_n max(δ, 0)`` and the tangential force ``f_t = k_t s`` with
``s`` the tangential spring stretch, a world vector in the tangent plane, capped on the
round cone ``‖f_t‖ ≤ μ f_n`` (slip scales it back radially; the controller's pyramid is
inscribed in this cone, so what it allows the plant allows). Equilibrium::

    R_o = Σ_i G_i f_i + w_ext + w_g = 0                            (object, 6) [N, N·m]
    R_q = K_θ (q_ref − q) − Σ_i J_iᵀ f_i = 0                       (joints, n) [N·m]

with ``w_g = (m g, 0)`` the object's weight at its centre of mass. The stretch grows by
the relative tangential displacement of the material points at the contact since a
reference state (link minus object, ``J_p Δq − (Δp + Δθ × r)``, then projected on the
current tangent plane): rolling leaves it unchanged, the incremental spring model of the
plane.

:func:`initial_equilibrium` is the grasp being taken: first the enclosure closes on the
object held at its nominal pose, tangential springs relaxed; then it is let go, its
weight stretches the tangential springs as it sags, and friction carries the load (the
grasp search arranges that the normal forces alone balance, so it barely moves).

**Line contacts.** A link lying (nearly) flat on a face touches along a line; one
deepest point per link then jumps between the segment's ends as the link tilts through
flat, the residual is discontinuous there, and no equilibrium may exist between the two
sides (the lift of the Baxter scene stalled on exactly this: its forearms turn flat on
the box's side faces after ≈ 4 cm). :class:`LineContactGeometry` keeps the penetration
``δ`` of the deepest point (a maximum of continuous functions: continuous) and puts the
contact at the *centre of pressure* of the penetrating part of the segment, the points
``s_j`` sampled along the link axis weighted by their own penetration
``w_j = max(r − sd(s_j), 0)``: continuous in the configuration, equal to the deepest
point when one point touches, the middle of the overlap when the link lies flat.

**Convergence.** Solved by damped Newton iterations with backtracking on ``‖R‖_∞``
in the unknowns ``x = (Δp, Δθ, q)`` (``Δθ`` the world rotation vector, ``R ← exp(Δθ)
R``). The model matrix :meth:`SpatialStaticSolver.newton_matrix` is the contact
stiffness through frozen ``G`` and ``J``; it leaves out the geometric stiffness (the
derivatives of ``G``, ``J`` and the contact frames by the pose and ``q``), alone it
converges linearly (≈ 8 iterations a 500 Hz step on Baxter). A structured secant
(Broyden) correction ``E`` supplies the missing part: the Newton matrix is
``B_k = A(x_k) + E_k`` with, after each step ``s = x_{k+1} − x_k``,
``y = R(x_{k+1}) − R(x_k)``,

    E ← E + (y − (A(x_{k+1}) + E) s) vᵀ / (vᵀ s),    v = −A(x_{k+1}) s,

so that ``B_{k+1} s = y`` (the secant condition) with the least change of ``E`` in the
stiffness norm ``−A`` (no units to weigh between metres and radians; the Euclidean norm
where slip makes ``−A`` indefinite). The equilibrium keeps ``E`` and the next plant step
starts from it while the same contacts touch (the geometric stiffness changes little
from one step to the next); it is dropped when the touching set changes and when a
corrected step finds no descent. ``E`` only steers the iterations: the residual and its
tolerance, hence the equilibria, are those of the model-matrix solve
(``quasi_newton=False``). A plant step also starts nearer, at the **tangent
predictor**: the equilibrium's first-order move along the new reference increment
through the previous solve's last (corrected) Newton matrix ``B``,
``B Δx = −(0, K_θ Δq_ref)`` (:meth:`SpatialStaticSolver.step`, ``predict``; the
joint rows of the residual are the only ones ``q_ref`` enters). Measured on Baxter
lifting the box: ≈ 3.3 iterations a step instead of 8, 4.5 with the correction alone
(docs/performance.md, "3-D plant", with the earlier predictor, a linear extrapolation
of the previous increment; the tangent one needs about as many at 500 Hz: 3.44 against
3.28 iterations a step on ``wamqp bench statics --goal lift:0.05``). At the planner's
25 Hz the tangent predictor starts close enough that most steps converge without the
bisection: a plan's 25 Hz re-execution on baxter_post took 37 solves (224 residuals)
instead of 77 (521), its RRT rollouts a third of the time.

A step whose residual has not halved within ``stall_iterations`` (5) Newton iterations
gives up early, and the plant bisects it (measured on baxter_post at 25 Hz: every solve
that stalled that long ran its whole budget of 40 without converging, ≈ 390 residuals
each with the line search, while the converged ones never stalled: 3–13 iterations;
the 25 Hz re-execution of a plan went from 4.8 s to 0.7 s). Since the tangent
predictor it is a safety net: it never fired in 9 Baxter plans (3 seeds per scene,
≈ 7 600 solves, the seed-0 ones all converged). Cold starts
(:func:`initial_equilibrium`) take their whole budget. An unconverged solve raises
:class:`~wamqp.exceptions.EquilibriumError` carrying the best iterate.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin

from wamqp.exceptions import EquilibriumError
from wamqp.model.primitives import (
    ObjectGeometry,
    SpatialContactGeometry,
    cross3,
    signed_distance,
    tangent_axis,
    tangent_basis,
)
from wamqp.model.robot import Kinematics, RobotModel
from wamqp.model.spatial_maps import contact_jacobian, contact_stiffness, grasp_matrix


class LineContactGeometry:
    """Contact geometry with each link's contact at its centre of pressure (module
    docstring, "Line contacts"): the penetration and the fallback point of ``base``
    (the closed-form or coal deepest point), the point and normal averaged over
    ``samples`` points along each link axis, weighted by their penetration."""

    def __init__(self, base: ObjectGeometry, samples: int = 25) -> None:
        self.base = base
        self.prim = base.prim
        self.radius_m = base.radius_m
        self._t = np.linspace(0.0, 1.0, samples)

    def __call__(self, seg_a_m: np.ndarray, seg_b_m: np.ndarray, position_m: np.ndarray,
                 rotation: np.ndarray,
                 previous_axis: np.ndarray | None = None) -> SpatialContactGeometry:
        geo = self.base(seg_a_m, seg_b_m, position_m, rotation, previous_axis)
        idx = np.nonzero(geo.penetration_m > 0.0)[0]
        if idx.size == 0:
            return geo
        p = np.asarray(position_m, dtype=float)
        R = np.asarray(rotation, dtype=float)
        a = np.asarray(seg_a_m, dtype=float)[idx]
        x = a[:, None, :] + self._t[None, :, None] * (np.asarray(seg_b_m)[idx] - a)[:, None, :]
        sd, grad = signed_distance(self.prim, (x - p) @ R)  # object frame, (t, m)
        w = np.maximum(self.radius_m[idx, None] - sd, 0.0)
        total = w.sum(axis=1)
        # else only the exact deepest point touches, between two samples: keep it
        idx, w, x, grad, total = (v[total > 0.0] for v in (idx, w, x, grad, total))
        if idx.size == 0:
            return geo
        w /= total[:, None]
        normal = -np.einsum("km,kmj->kj", w, grad) @ R.T
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        frame, axis = geo.frame.copy(), geo.axis.copy()
        link_pt, obj_pt = geo.link_point_m.copy(), geo.object_point_m.copy()
        link_pt[idx] = np.einsum("km,kmj->kj", w, x) + self.radius_m[idx, None] * normal
        obj_pt[idx] = link_pt[idx] - geo.penetration_m[idx, None] * normal
        prev = None if previous_axis is None else np.asarray(previous_axis)[idx]
        axis[idx] = tangent_axis(normal, prev)
        frame[idx] = tangent_basis(normal, axis[idx])
        return SpatialContactGeometry(
            penetration_m=geo.penetration_m, frame=frame, link_point_m=link_pt,
            object_point_m=obj_pt, lever_m=obj_pt - p[None, :], axis=axis)


@dataclass
class SpatialContactLaw:
    """Compliant contact parameters of the (simulated, true) spatial system."""

    normal_stiffness_n_per_m: float
    tangential_stiffness_n_per_m: float
    friction_mu: float
    joint_stiffness_nm_per_rad: float
    #: Weight and any other external wrench at the centre of mass (6,) [N, N·m].
    wrench_ext: np.ndarray
    #: Step limit of the object's translation [m] (a fraction of its size).
    step_m: float = 0.005


@dataclass
class SpatialEquilibrium:
    """A solved static state; forces per candidate link ``(f_n, f_t1, f_t2)`` [N]."""

    q_ref_rad: np.ndarray
    q_rad: np.ndarray
    position_m: np.ndarray
    rotation: np.ndarray
    stretch_m: np.ndarray  # (k, 3) world-frame tangential stretch
    forces_n: np.ndarray  # (k, 3) in the contact frames
    slipping: np.ndarray  # (k,) bool
    geometry: SpatialContactGeometry
    kinematics: Kinematics
    residual: float
    iterations: int
    converged: bool = True
    #: ``‖R‖`` of each Newton iterate (the solve's convergence history).
    history: tuple[float, ...] | None = None
    #: The secant correction ``E`` of the Newton matrix at the solution and the
    #: touching contacts it was learnt with (the next step's start, module docstring).
    secant: tuple[np.ndarray, tuple[int, ...]] | None = field(default=None, repr=False)
    #: The (corrected) Newton matrix of the solve's last iteration: the next step's
    #: tangent predictor (:meth:`SpatialStaticSolver.step`).
    tangent: np.ndarray | None = field(default=None, repr=False)

    @property
    def touching(self) -> np.ndarray:
        return self.forces_n[:, 0] > 0.0

    @property
    def object_pose(self) -> np.ndarray:
        """Position [m] and unit quaternion ``(qx, qy, qz, qw)`` (7,): the spatial
        ``RobotState.object_pose`` and ``object.pose_init`` convention."""
        return np.concatenate([self.position_m, pin.Quaternion(self.rotation).coeffs()])


class SpatialStaticSolver:
    """Equilibrium of one robot and one primitive object under a :class:`SpatialContactLaw`."""

    def __init__(self, robot: RobotModel, geometry: ObjectGeometry, law: SpatialContactLaw,
                 tol: float = 1e-8, max_iterations: int = 40,
                 cold_start_iterations: int = 300, quasi_newton: bool = True,
                 predict: bool = True, stall_iterations: int | None = 5) -> None:
        self.robot = robot
        self.geometry = geometry
        self.law = law
        self.tol = tol
        self.max_iterations = max_iterations
        self.cold_start_iterations = max(cold_start_iterations, max_iterations)
        #: Correct the Newton matrix by secant updates (module docstring, "Convergence");
        #: ``False`` is the contact-stiffness matrix alone (linear convergence).
        self.quasi_newton = quasi_newton
        #: Start :meth:`step` from the tangent predictor (module docstring,
        #: "Convergence"); ``False``: the joints moved by the reference increment, the
        #: object where it was.
        self.predict = predict
        #: Give a solve up once its residual has not halved within this many
        #: iterations (module docstring, "Convergence"); None: run the whole budget.
        self.stall_iterations = stall_iterations

    def _forces(self, kin: Kinematics, p: np.ndarray, R: np.ndarray,
                ref: SpatialEquilibrium | None, friction: bool):
        law = self.law
        geo = self.geometry(kin.seg_a_m, kin.seg_b_m, p, R,
                            None if ref is None else ref.geometry.axis)
        touching = geo.penetration_m > 0.0
        fn = law.normal_stiffness_n_per_m * np.where(touching, geo.penetration_m, 0.0)
        k = fn.shape[0]
        normal = geo.normal
        if ref is None or not friction:
            stretch = np.zeros((k, 3))
        else:
            Jp = ref.kinematics.point_jacobian(np.arange(k), ref.geometry.link_point_m)
            d_link = Jp @ (kin.q_rad - ref.q_rad)
            dtheta = pin.log3(R @ ref.rotation.T)
            d_obj = (p - ref.position_m)[None, :] + cross3(dtheta, ref.geometry.lever_m)
            stretch = np.where(ref.touching[:, None], ref.stretch_m, 0.0) + d_link - d_obj
            stretch -= np.einsum("ij,ij->i", stretch, normal)[:, None] * normal
        ft = law.tangential_stiffness_n_per_m * stretch
        norm = np.linalg.norm(ft, axis=1)
        cap = law.friction_mu * fn
        slipping = norm > cap
        ft *= np.where(slipping, cap / np.maximum(norm, 1e-300), 1.0)[:, None]
        ft[~touching] = 0.0
        stretch = ft / law.tangential_stiffness_n_per_m
        forces = np.column_stack([fn, np.einsum("kj,kj->k", geo.frame[:, 1], ft),
                                  np.einsum("kj,kj->k", geo.frame[:, 2], ft)])
        return geo, touching, forces, stretch, slipping

    def residual(self, q_ref: np.ndarray, q: np.ndarray, p: np.ndarray, R: np.ndarray,
                 ref: SpatialEquilibrium | None, wrench: np.ndarray, friction: bool = True):
        """Residual ``(R_o, R_q)`` and the pieces of the Newton step."""
        kin = self.robot.kinematics(q)
        geo, touching, forces, stretch, slipping = self._forces(kin, p, R, ref, friction)
        idx = np.nonzero(touching)[0]
        G = grasp_matrix(geo.frame[idx], geo.lever_m[idx])
        J = contact_jacobian(kin.point_jacobian(idx, geo.link_point_m[idx]), geo.frame[idx])
        f = forces[idx].reshape(-1)
        r_o = G @ f + wrench
        r_q = self.law.joint_stiffness_nm_per_rad * (q_ref - q) - J.T @ f
        return kin, geo, forces, stretch, slipping, idx, G, J, r_o, r_q

    def newton_matrix(self, out: tuple, *, friction: bool = True) -> np.ndarray:
        """The model part of ``∂(R_o, R_q)/∂(Δp, Δθ, q)`` at :meth:`residual`'s ``out``
        (``Δθ`` the world rotation vector, ``R ← exp(Δθ) R``): the contact stiffness
        ``K_c`` through the frozen ``G`` and ``J``, without the geometric stiffness."""
        law, n = self.law, self.robot.n_joints
        forces, slipping, idx, G, J = out[2], out[4], out[5], out[6], out[7]
        slip = slipping[idx] | (not friction)
        ft = forces[idx, 1:]
        direction = ft / np.maximum(np.linalg.norm(ft, axis=1, keepdims=True), 1e-300)
        Kc = contact_stiffness(law.normal_stiffness_n_per_m,
                               law.tangential_stiffness_n_per_m, slip,
                               direction, law.friction_mu if friction else 0.0)
        GK, JK = G @ Kc, J.T @ Kc
        A = np.zeros((6 + n, 6 + n))
        A[:6, :6] = -GK @ G.T - 1e-6 * max(law.normal_stiffness_n_per_m, 1.0) * np.eye(6)
        A[:6, 6:] = GK @ J
        A[6:, :6] = JK @ G.T
        A[6:, 6:] = -law.joint_stiffness_nm_per_rad * np.eye(n) - JK @ J
        return A

    def solve(self, q_ref: np.ndarray, ref: SpatialEquilibrium | None, *,
              q0: np.ndarray, position0: np.ndarray, rotation0: np.ndarray,
              wrench: np.ndarray | None = None, friction: bool = True,
              hold_object: bool = False, check: bool = True,
              budget: int | None = None) -> SpatialEquilibrium:
        """Equilibrium at servo references ``q_ref``; tangential stretch measured from ``ref``.

        ``friction=False`` keeps the tangential springs relaxed (``f_t = 0``);
        ``hold_object`` keeps the object at ``(position0, rotation0)`` and solves the
        joint equation ``R_q = 0`` alone (the residual is then ``‖R_q‖_∞``);
        ``wrench`` defaults to the law's. Raises :class:`EquilibriumError` when the
        residual is ``≥ tol`` after the budget, unless ``check=False``.
        """
        law = self.law
        n = self.robot.n_joints
        w = law.wrench_ext if wrench is None else np.asarray(wrench, dtype=float)
        q = np.array(q0, dtype=float)
        p = np.array(position0, dtype=float)
        R = np.array(rotation0, dtype=float)
        # the stall exit is for steps (a caller that bisects); cold starts take their budget
        stall = self.stall_iterations if ref is not None and budget is None else None
        if budget is None:
            budget = self.max_iterations if ref is not None else self.cold_start_iterations
        res, it = np.inf, 0
        free = 0.0 if hold_object else 1.0  # weight of R_o in the residual norm

        def norm(r_o: np.ndarray, r_q: np.ndarray) -> float:
            return float(max(free * np.abs(r_o).max(), np.abs(r_q).max()))

        out = self.residual(q_ref, q, p, R, ref, w, friction)
        # the secant correction of the Newton matrix (module docstring, "Convergence"):
        # started from the previous step's when the same contacts touch
        secant = self.quasi_newton and not hold_object
        E, learnt = np.zeros((6 + n, 6 + n)), ()
        if secant and ref is not None and ref.secant is not None:
            E, learnt = ref.secant[0].copy(), ref.secant[1]
        last = None  # (s, y): the last Newton step and the change of the residual
        history: list[float] = []
        B = None  # the last Newton matrix used
        for it in range(1, budget + 1):
            idx, r_o, r_q = out[5], out[-2], out[-1]
            res = norm(r_o, r_q)
            history.append(res)
            if res < self.tol:
                break
            if stall is not None and it > stall and res > 0.5 * min(history[:-stall]):
                break  # stalled: the caller bisects the step or gives it up
            A = self.newton_matrix(out, friction=friction)
            r = np.concatenate([r_o, r_q])
            if secant:
                touching = tuple(idx.tolist())
                if touching != learnt:
                    E[:] = 0.0  # learnt on other contacts: the model matrix alone
                    learnt = touching
                elif last is not None:
                    s_, y_ = last
                    v = -(A @ s_)  # the stiffness norm: no units to weigh
                    if not v @ s_ > 1e-12 * np.linalg.norm(v) * np.linalg.norm(s_):
                        v = s_  # slip can make it indefinite: the plain norm then
                    E += np.outer(y_ - (A + E) @ s_, v) / (v @ s_)
                A = A + E
            B = A
            if hold_object:
                step = np.concatenate([np.zeros(6), np.linalg.solve(A[6:, 6:], -r_q)])
            else:
                try:
                    step = np.linalg.solve(A, -r)
                except np.linalg.LinAlgError:
                    step = np.linalg.solve(A - E, -r)
                    E[:] = 0.0
            step /= max(1.0, np.abs(step[:3]).max() / law.step_m,
                        np.abs(step[3:]).max() / 0.05)
            alpha = 1.0
            for _ in range(10):
                p_try, R_try = p + alpha * step[:3], pin.exp3(alpha * step[3:6]) @ R
                trial = self.residual(q_ref, q + alpha * step[6:], p_try, R_try, ref, w,
                                      friction)
                if norm(trial[-2], trial[-1]) < res:
                    break
                alpha *= 0.5
            else:
                E[:] = 0.0  # no descent along the corrected step: relearn from the model
            last = (alpha * step, np.concatenate(trial[-2:]) - r)
            p, R, q, out = p_try, R_try, q + alpha * step[6:], trial
        else:
            res = norm(out[-2], out[-1])
            history.append(res)
        kin, geo, forces, stretch, slipping = out[:5]
        eq_q_ref = np.array(q_ref, dtype=float)
        eq = SpatialEquilibrium(
            q_ref_rad=eq_q_ref, q_rad=q, position_m=p, rotation=R,
            stretch_m=stretch, forces_n=forces, slipping=slipping & (forces[:, 0] > 0),
            geometry=geo, kinematics=kin, residual=res, iterations=it,
            converged=bool(res < self.tol), history=tuple(history),
            secant=(E, learnt) if secant else None,
            # a solve that needed no step keeps its reference's matrix
            tangent=None if hold_object else B if B is not None
            else None if ref is None else ref.tangent)
        if check and not eq.converged:
            raise EquilibriumError(
                f"spatial static equilibrium not converged: residual {res:.3g} N after "
                f"{it} Newton iterations, {int(np.count_nonzero(eq.touching))} touching "
                "contact(s)", result=eq)
        return eq

    def step(self, q_ref: np.ndarray, prev: SpatialEquilibrium, *,
             check: bool = True) -> SpatialEquilibrium:
        """Equilibrium at new servo references ``q_ref``, started from ``prev``, the
        tangential stretch measured from ``prev`` (the plant's step).

        The start: with ``predict`` and a Newton matrix ``B`` kept by ``prev`` (its
        solve's last, secant-corrected), the **tangent predictor** — the equilibrium's
        first-order move along the reference increment, ``B Δx = −∂R/∂q_ref Δq_ref =
        −(0, K_θ Δq_ref)`` (module docstring, "Convergence"), capped like a Newton
        step; else the joints moved by ``Δq_ref``, the object where it was."""
        q_ref = np.asarray(q_ref, dtype=float)
        dref = q_ref - prev.q_ref_rad
        q0, p0, R0 = prev.q_rad + dref, prev.position_m, prev.rotation
        if self.predict and prev.tangent is not None:
            rhs = np.zeros(prev.tangent.shape[0])
            rhs[6:] = -self.law.joint_stiffness_nm_per_rad * dref
            try:
                dx = np.linalg.solve(prev.tangent, rhs)
            except np.linalg.LinAlgError:
                dx = np.full_like(rhs, np.nan)
            if np.all(np.isfinite(dx)):
                dx /= max(1.0, np.abs(dx[:3]).max() / self.law.step_m,
                          np.abs(dx[3:6]).max() / 0.05)
                q0, p0 = prev.q_rad + dx[6:], prev.position_m + dx[:3]
                R0 = pin.exp3(dx[3:6]) @ prev.rotation
        return self.solve(q_ref, prev, q0=q0, position0=p0, rotation0=R0, check=check)


def initial_equilibrium(solver: SpatialStaticSolver, q_ref: np.ndarray,
                        position_m: np.ndarray, rotation: np.ndarray) -> SpatialEquilibrium:
    """Take the grasp at servo references ``q_ref``: close on the held object, release it.

    Stage 1 keeps the object at its nominal pose (held there while the arms close)
    and solves the joint equation with relaxed tangential springs; stage 2 lets it go
    under its weight and the external wrench, the stretch measured from stage 1.
    """
    q_ref = np.asarray(q_ref, dtype=float)
    closed = solver.solve(q_ref, None, q0=q_ref, position0=position_m, rotation0=rotation,
                          friction=False, hold_object=True)
    closed = replace(closed, stretch_m=np.zeros_like(closed.stretch_m))
    return solver.solve(q_ref, closed, q0=closed.q_rad, position0=closed.position_m,
                        rotation0=closed.rotation, budget=solver.cold_start_iterations)


def spatial_contact_law(cfg, stiffness_scale: float = 1.0) -> SpatialContactLaw:
    """The contact law of a spatial scene: stiffnesses (scaled), weight + external wrench."""
    from wamqp.model.primitives import primitive_from_config
    from wamqp.model.spatial_maps import gravity_wrench

    obj = cfg.object
    size = primitive_from_config(obj).characteristic_length_m
    return SpatialContactLaw(
        normal_stiffness_n_per_m=cfg.contacts.normal_stiffness_n_per_m * stiffness_scale,
        tangential_stiffness_n_per_m=cfg.contacts.tangential_stiffness_n_per_m
        * stiffness_scale,
        friction_mu=cfg.contacts.friction_mu,
        joint_stiffness_nm_per_rad=cfg.robot.joint_stiffness_nm_per_rad,
        wrench_ext=gravity_wrench(obj.mass_kg, obj.gravity_m_s2) + np.asarray(cfg.wrench_ext),
        step_m=0.05 * size)
