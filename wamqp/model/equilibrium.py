"""Nonlinear quasi-static equilibrium of the compliant enclosure.

Unknowns ``z = (x_o, q)``: the object pose and the *actual* joint positions, which
differ from the servo references ``q_ref`` by the servo deflection. With the
penetration law ``f_n = k_n max(δ(q, x_o), 0)`` and tangential springs
``f_t = k_t s`` capped at ``μ f_n`` (slip), equilibrium is::

    R_o(z) = Σ_i G_i(z) f_i(z) + w_ext = 0                      (object, 3)
    R_q(z) = K_θ (q_ref − q) − Σ_i J_i(z)ᵀ f_i(z) = 0           (joints, n)

The tangential stretch grows with the relative tangential displacement of the
material points at the contact over the step (link minus object), evaluated at the
previous contact frames — the incremental (rolling-aware) spring model: a disc that
rolls on a link without slipping leaves ``s`` unchanged.

Solved by damped Newton iterations on the full nonlinear residual; the tangent used
as the Newton matrix is the contact stiffness, so the *result* is the nonlinear
equilibrium to tolerance, independent of the controller's linearised rates.

Convergence means ``‖(R_o, R_q)‖_∞ < tol`` [N, N·m]. The Newton matrix omits the
geometric stiffness of the preload, so convergence is linear (≈ ×0.6 per iteration on
the default scene): a warm-started step needs a few iterations, a cold start (no
previous state: the initial grasp, a measured state) up to ~50, so cold starts get
``cold_start_iterations``. An unconverged solve raises :class:`EquilibriumError`
carrying the best iterate; a caller that handles non-convergence itself (the
simulator bisects its step) passes ``check=False`` and reads ``Equilibrium.converged``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wamqp.config import SceneConfig
from wamqp.exceptions import EquilibriumError
from wamqp.model.contacts import ContactGeometry, capsule_disc_geometry
from wamqp.model.grasp import contact_jacobian, contact_stiffness, grasp_matrix
from wamqp.model.robot import Kinematics, RobotModel


@dataclass
class ContactLaw:
    """Compliant contact parameters of the simulated (true) system."""

    normal_stiffness_n_per_m: float
    tangential_stiffness_n_per_m: float
    friction_mu: float
    joint_stiffness_nm_per_rad: float
    disc_radius_m: float
    wrench_ext: np.ndarray


@dataclass
class Equilibrium:
    """A solved static state; forces are per candidate link, ``(f_n, f_t)`` [N]."""

    q_ref_rad: np.ndarray
    q_rad: np.ndarray
    object_pose: np.ndarray
    stretch_m: np.ndarray  # (k,) tangential spring stretch
    forces_n: np.ndarray  # (k, 2)
    slipping: np.ndarray  # (k,) bool
    geometry: ContactGeometry
    kinematics: Kinematics
    residual: float
    iterations: int
    #: ``residual < tol`` of the solver that produced it.
    converged: bool = True


class StaticSolver:
    """Solves the equilibrium of one robot + disc under a :class:`ContactLaw`."""

    def __init__(self, robot: RobotModel, law: ContactLaw, tol: float = 1e-9,
                 max_iterations: int = 30, cold_start_iterations: int = 200) -> None:
        self.robot = robot
        self.law = law
        self.tol = tol
        #: Newton budget of a step warm-started from a previous equilibrium.
        self.max_iterations = max_iterations
        #: Newton budget without a previous equilibrium (``prev is None``).
        self.cold_start_iterations = max(cold_start_iterations, max_iterations)

    def _forces(self, kin: Kinematics, pose: np.ndarray, prev: Equilibrium | None):
        law = self.law
        geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, self.robot.radius_m, pose[:2],
                                    law.disc_radius_m)
        touching = geo.penetration_m > 0.0
        fn = law.normal_stiffness_n_per_m * np.where(touching, geo.penetration_m, 0.0)
        k = fn.shape[0]
        if prev is None:
            stretch = np.zeros(k)
        else:
            # relative tangential displacement of the material points at the contact
            idx = np.arange(k)
            Jp = prev.kinematics.point_jacobian(idx, prev.geometry.link_point_m)
            dq = kin.q_rad - prev.q_rad
            d_link = np.einsum("ijn,n->ij", Jp, dq)
            dpose = pose - prev.object_pose
            lever = prev.geometry.lever_m
            d_obj = dpose[None, :2] + dpose[2] * np.stack([-lever[:, 1], lever[:, 0]], axis=1)
            dt = np.einsum("ij,ij->i", prev.geometry.tangent, d_link - d_obj)
            stretch = np.where(prev.forces_n[:, 0] > 0.0, prev.stretch_m, 0.0) + dt
        ft = law.tangential_stiffness_n_per_m * stretch
        cap = law.friction_mu * fn
        slipping = np.abs(ft) > cap
        ft = np.clip(ft, -cap, cap)
        ft = np.where(touching, ft, 0.0)
        stretch = np.where(touching, ft / law.tangential_stiffness_n_per_m, 0.0)
        return geo, touching, np.stack([fn, ft], axis=1), stretch, slipping

    def residual(self, q_ref: np.ndarray, q: np.ndarray, pose: np.ndarray,
                 prev: Equilibrium | None):
        """Residual ``(R_o, R_q)`` and the pieces needed for the Newton step."""
        law = self.law
        kin = self.robot.kinematics(q)
        geo, touching, forces, stretch, slipping = self._forces(kin, pose, prev)
        idx = np.nonzero(touching)[0]
        G = grasp_matrix(geo.normal[idx], geo.tangent[idx], geo.lever_m[idx])
        Jp = kin.point_jacobian(idx, geo.link_point_m[idx])
        J = contact_jacobian(Jp, geo.normal[idx], geo.tangent[idx])
        f = forces[idx].reshape(-1)
        r_o = G @ f + law.wrench_ext
        r_q = law.joint_stiffness_nm_per_rad * (q_ref - q) - J.T @ f
        return kin, geo, forces, stretch, slipping, idx, G, J, r_o, r_q

    def solve(self, q_ref: np.ndarray, prev: Equilibrium | None,
              q0: np.ndarray | None = None, pose0: np.ndarray | None = None,
              *, check: bool = True) -> Equilibrium:
        """Equilibrium at servo references ``q_ref``, starting from ``prev``.

        Raises :class:`EquilibriumError` when the residual is still ``≥ tol`` after the
        iteration budget, unless ``check=False`` (then see ``Equilibrium.converged``).
        """
        law = self.law
        n = self.robot.n_joints
        q = np.array(prev.q_rad if q0 is None else q0, dtype=float)
        pose = np.array(prev.object_pose if pose0 is None else pose0, dtype=float)
        if prev is not None and q0 is None:
            q = q + (q_ref - prev.q_ref_rad)  # warm start: servo motion carries the links
        kth = law.joint_stiffness_nm_per_rad
        res = np.inf
        it = 0
        budget = self.max_iterations if prev is not None else self.cold_start_iterations
        for it in range(1, budget + 1):  # noqa: B007
            kin, geo, forces, stretch, slipping, idx, G, J, r_o, r_q = self.residual(
                q_ref, q, pose, prev)
            res = float(max(np.abs(r_o).max(), np.abs(r_q).max()))
            if res < self.tol:
                break
            # Consistent tangent: a slipping contact's f_t follows ±μ f_n.
            slip = slipping[idx]
            Kc = contact_stiffness(law.normal_stiffness_n_per_m,
                                   law.tangential_stiffness_n_per_m,
                                   law.friction_mu * np.sign(forces[idx, 1]), slip)
            GK = G @ Kc
            JK = J.T @ Kc
            A = np.zeros((3 + n, 3 + n))
            A[:3, :3] = -GK @ G.T
            A[:3, 3:] = GK @ J
            A[3:, :3] = JK @ G.T
            A[3:, 3:] = -kth * np.eye(n) - JK @ J
            # Levenberg damping keeps a free object (no contact) from an undetermined step.
            A[:3, :3] -= 1e-6 * max(law.normal_stiffness_n_per_m, 1.0) * np.eye(3)
            step = np.linalg.solve(A, -np.concatenate([r_o, r_q]))
            # Limit each Newton step to a fraction of the disc radius / a small angle.
            step /= max(1.0, np.abs(step[:2]).max() / (0.05 * law.disc_radius_m),
                        np.abs(step[2:]).max() / 0.05)
            # Backtracking on ‖R‖: stick/slip switches make R only piecewise smooth,
            # and a full step can cycle between the two sides of the friction cone.
            alpha = 1.0
            for _ in range(8):
                out = self.residual(q_ref, q + alpha * step[3:], pose + alpha * step[:3], prev)
                if max(np.abs(out[-2]).max(), np.abs(out[-1]).max()) < res:
                    break
                alpha *= 0.5
            pose = pose + alpha * step[:3]
            q = q + alpha * step[3:]
        else:
            kin, geo, forces, stretch, slipping, idx, G, J, r_o, r_q = self.residual(
                q_ref, q, pose, prev)
            res = float(max(np.abs(r_o).max(), np.abs(r_q).max()))
        eq = Equilibrium(
            q_ref_rad=np.array(q_ref, dtype=float), q_rad=q, object_pose=pose,
            stretch_m=stretch, forces_n=forces, slipping=slipping & (forces[:, 0] > 0),
            geometry=geo, kinematics=kin, residual=res, iterations=it,
            converged=bool(res < self.tol),
        )
        if check and not eq.converged:
            touching = int(np.count_nonzero(forces[:, 0] > 0.0))
            raise EquilibriumError(
                f"static equilibrium not converged: residual {res:.3g} N (tolerance "
                f"{self.tol:.0e}) after {it} Newton iterations, {touching} touching "
                "contact(s)", result=eq)
        return eq


def contact_law(cfg: SceneConfig, stiffness_scale: float = 1.0) -> ContactLaw:
    """The contact law of a scene, with the contact stiffnesses scaled."""
    return ContactLaw(
        normal_stiffness_n_per_m=cfg.contacts.normal_stiffness_n_per_m * stiffness_scale,
        tangential_stiffness_n_per_m=cfg.contacts.tangential_stiffness_n_per_m * stiffness_scale,
        friction_mu=cfg.contacts.friction_mu,
        joint_stiffness_nm_per_rad=cfg.robot.joint_stiffness_nm_per_rad,
        disc_radius_m=cfg.object.radius_m,
        wrench_ext=np.asarray(cfg.object.wrench_ext, dtype=float),
    )


def initial_equilibrium(solver: StaticSolver, q_rad: np.ndarray,
                        pose_guess: np.ndarray) -> Equilibrium:
    """Settle the object in the grasp at servo references ``q_rad``.

    Raises :class:`EquilibriumError` when it does not settle (e.g. no link touches the
    disc, or the contacts cannot balance it).
    """
    q = np.asarray(q_rad, dtype=float)
    return solver.solve(q, None, q0=q, pose0=np.asarray(pose_guess, dtype=float))
