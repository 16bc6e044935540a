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
from wamqp.exceptions import CompileError, EquilibriumError
from wamqp.model.chain import capsule_segments, point_jacobian, symbolic_chain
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
        q = np.array(prev.q_rad if q0 is None else q0, dtype=float)
        pose = np.array(prev.object_pose if pose0 is None else pose0, dtype=float)
        if prev is not None and q0 is None:
            q = q + (q_ref - prev.q_ref_rad)  # warm start: servo motion carries the links
        last: list[tuple] = []

        def residual(z: np.ndarray) -> np.ndarray:
            last[:] = [self.residual(q_ref, z[3:], z[:3], prev)]
            return np.concatenate([last[0][-2], last[0][-1]])

        budget = self.max_iterations if prev is not None else self.cold_start_iterations
        z, it, converged = self._newton(np.concatenate([pose, q]), residual,
                                        lambda: self.newton_matrix(*last[0][2:8]), budget)
        if not converged:
            residual(z)
        return self._result(q_ref, z, last[0], it, check)

    def newton_matrix(self, forces: np.ndarray, stretch: np.ndarray, slipping: np.ndarray,
                      idx: np.ndarray, G: np.ndarray, J: np.ndarray) -> np.ndarray:
        """The Newton matrix ``∂(R_o, R_q)/∂(x_o, q)`` without the geometric stiffness
        (contact stiffness only; a slipping contact's ``f_t`` follows ``±μ f_n``), from
        the pieces :meth:`residual` returns."""
        law = self.law
        n = self.robot.n_joints
        kth = law.joint_stiffness_nm_per_rad
        Kc = contact_stiffness(law.normal_stiffness_n_per_m, law.tangential_stiffness_n_per_m,
                               law.friction_mu * np.sign(forces[idx, 1]), slipping[idx])
        GK = G @ Kc
        JK = J.T @ Kc
        A = np.zeros((3 + n, 3 + n))
        A[:3, :3] = -GK @ G.T
        A[:3, 3:] = GK @ J
        A[3:, :3] = JK @ G.T
        A[3:, 3:] = -kth * np.eye(n) - JK @ J
        return A

    def _newton(self, z: np.ndarray, residual, matrix, budget: int
                ) -> tuple[np.ndarray, int, bool]:
        """Damped Newton on ``z = (x_o, q)``: ``residual(z)`` → ``R``; ``matrix()`` → the
        Newton matrix at the last ``z`` given to ``residual``. Returns the last iterate,
        the iterations and whether ``‖R‖∞ < tol`` there."""
        law = self.law
        damping = 1e-6 * max(law.normal_stiffness_n_per_m, 1.0) * np.eye(3)
        for it in range(1, budget + 1):
            r = residual(z)
            res = float(np.abs(r).max())
            if res < self.tol:
                return z, it, True
            A = matrix()
            # Levenberg damping keeps a free object (no contact) from an undetermined step.
            A[:3, :3] -= damping
            step = np.linalg.solve(A, -r)
            # Limit each Newton step to a fraction of the disc radius / a small angle.
            step /= max(1.0, np.abs(step[:2]).max() / (0.05 * law.disc_radius_m),
                        np.abs(step[2:]).max() / 0.05)
            # Backtracking on ‖R‖: stick/slip switches make R only piecewise smooth,
            # and a full step can cycle between the two sides of the friction cone.
            alpha = 1.0
            for _ in range(8):
                if float(np.abs(residual(z + alpha * step)).max()) < res:
                    break
                alpha *= 0.5
            z = z + alpha * step
        return z, budget, False

    def _result(self, q_ref: np.ndarray, z: np.ndarray, out: tuple, it: int,
                check: bool) -> Equilibrium:
        """The :class:`Equilibrium` at ``z`` from :meth:`residual`'s ``out`` there."""
        kin, geo, forces, stretch, slipping, *_, r_o, r_q = out
        res = float(max(np.abs(r_o).max(), np.abs(r_q).max()))
        eq = Equilibrium(
            q_ref_rad=np.array(q_ref, dtype=float), q_rad=z[3:].copy(),
            object_pose=z[:3].copy(), stretch_m=stretch, forces_n=forces,
            slipping=slipping & (forces[:, 0] > 0), geometry=geo, kinematics=kin,
            residual=res, iterations=it, converged=bool(res < self.tol),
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


# ---------------------------------------------------------------------------
# compiled Newton (the plant's fast path)


def build_residual_function(robot: RobotModel, law: ContactLaw):
    """``wamqp_eq_residual``: :meth:`StaticSolver.residual` and
    :meth:`StaticSolver.newton_matrix` as one CasADi function of ``(z, q_ref, prev)``
    (C-compilable), built from the contact blocks of :mod:`wamqp.model.symbolic` (the
    geometry, contact law, wrench columns and ``K_c`` the tick's stages use).

    ``z = (x_o, q)``; ``prev`` packs what the incremental tangential spring reads from
    the previous equilibrium: ``q`` (n), pose (3), the stretch of the contacts that
    carried load (k, zero elsewhere), tangents and levers (k×2 each, row-major) and the
    point Jacobians at the link witness points (k×2×n, row-major). Outputs ``r = (R_o,
    R_q)`` (3+n), the Newton matrix ((3+n)², row-major, no damping) and the smallest
    centre-to-segment distance [m] (below 1e-12 m the closed form has no normal). The
    Newton matrix is the numpy one, not the exact Jacobian, on purpose: friction makes
    the static solution non-unique, and the same iteration lands on the same one.
    """
    import casadi as ca

    from wamqp.model.symbolic import (
        capped_tangential_force,
        capsule_disc,
        jacobian_rows,
        normal_force,
        stiffness_block,
        wrench_column,
    )

    n, k = robot.n_joints, robot.n_capsules
    kn, kt, mu = (law.normal_stiffness_n_per_m, law.tangential_stiffness_n_per_m,
                  law.friction_mu)
    z = ca.SX.sym("z", 3 + n)
    q_ref = ca.SX.sym("q_ref", n)
    prev = ca.SX.sym("prev", n + 3 + k + 4 * k + 2 * k * n)
    pose, q = z[:3], z[3:]
    p_q, p_pose = prev[:n], prev[n:n + 3]
    off = n + 3
    p_stretch = prev[off:off + k]
    p_tan = ca.reshape(prev[off + k:off + 3 * k], 2, k)  # column i: tangent i
    p_lev = ca.reshape(prev[off + 3 * k:off + 5 * k], 2, k)
    p_jac = prev[off + 5 * k:]
    chain = symbolic_chain(robot, q)
    centre = pose[:2]
    kth = np.broadcast_to(np.asarray(law.joint_stiffness_nm_per_rad, dtype=float), (n,))
    r_o = ca.SX(np.asarray(law.wrench_ext, dtype=float).reshape(3))
    r_q = ca.SX(kth) * (q_ref - q)
    A = ca.SX.zeros(3 + n, 3 + n)
    A[3:, 3:] = -ca.diag(ca.SX(kth))
    dq, dpose = q - p_q, pose - p_pose
    min_dist = ca.SX(np.inf)
    for i, (a3, b3) in enumerate(capsule_segments(robot, chain)):
        geo = capsule_disc(a3[:2], b3[:2], float(robot.radius_m[i]), centre, law.disc_radius_m)
        nrm, tan, lever = geo.normal, geo.tangent, geo.lever
        min_dist = ca.fmin(min_dist, geo.distance)
        touch = geo.penetration > 0.0
        fn = normal_force(kn, geo.penetration)
        jp_prev = ca.reshape(p_jac[2 * n * i:2 * n * (i + 1)], n, 2).T  # 2×n
        lp = p_lev[:, i]
        d_obj = dpose[:2] + dpose[2] * ca.vertcat(-lp[1], lp[0])
        ft_free = kt * (p_stretch[i] + ca.dot(p_tan[:, i], jp_prev @ dq - d_obj))
        ft, slip = capped_tangential_force(ft_free, fn, mu)
        force = fn * nrm + ft * tan
        r_o += wrench_column(force, lever)
        Jp = point_jacobian(robot, chain, i, geo.link_point)
        r_q -= Jp.T @ force
        # this contact's blocks of the Newton matrix (StaticSolver.newton_matrix)
        G = ca.horzcat(wrench_column(nrm, lever), wrench_column(tan, lever))
        J = jacobian_rows([nrm, tan], Jp)
        Kc = touch * stiffness_block(kn, kt, slip, [mu * ca.sign(ft)])
        GK, JK = G @ Kc, J.T @ Kc
        A[:3, :3] -= GK @ G.T
        A[:3, 3:] += GK @ J
        A[3:, :3] += JK @ G.T
        A[3:, 3:] -= JK @ J
    r = ca.vertcat(r_o, r_q)
    return ca.Function("wamqp_eq_residual", [z, q_ref, prev],
                       [r, ca.reshape(A.T, (3 + n) ** 2, 1), min_dist],
                       ["z", "q_ref", "prev"], ["r", "newton_matrix", "min_dist"])


def _function_key(robot: RobotModel, law: ContactLaw) -> str:
    """What :func:`build_residual_function` depends on, as a string (the cache key)."""
    model = robot.model
    parts = [repr(law.normal_stiffness_n_per_m), repr(law.tangential_stiffness_n_per_m),
             repr(law.friction_mu), repr(law.disc_radius_m),
             np.asarray(law.joint_stiffness_nm_per_rad, dtype=float).tobytes().hex(),
             np.asarray(law.wrench_ext, dtype=float).tobytes().hex()]
    for j in range(1, model.njoints):
        place = model.jointPlacements[j]
        parts += [model.joints[j].shortname(), str(model.parents[j]),
                  place.homogeneous.tobytes().hex()]
    for cap in robot.capsules:
        parts += [str(cap.joint_id), np.asarray(cap.p0_local_m).tobytes().hex(),
                  np.asarray(cap.p1_local_m).tobytes().hex(), repr(cap.radius_m)]
    return "|".join(parts)


#: In-process cache: function key → (CasADi function, loaded library) (a symbolic
#: build takes ≈ 0.2 s; every plant of a scene shares one).
_LIBRARIES: dict[str, tuple[object, object]] = {}


class CompiledStaticSolver(StaticSolver):
    """:class:`StaticSolver` whose warm-started steps run Newton on the compiled exact
    residual and Jacobian (:func:`build_residual_function`, built once with gcc like
    the controller's fast tick and cached).

    The compiled iterate is only a proposal: the result is the numpy residual
    (:meth:`StaticSolver.residual`, the reference model, independent of the
    controller's maps) evaluated at it, and unless that is below ``tol`` the numpy
    Newton goes on from there. Cold starts (``prev is None``), explicit start points, a
    degenerate contact geometry, and a machine without a C compiler (``compiled``
    False, ``compile_error`` says why) take the numpy path throughout.
    """

    def __init__(self, robot: RobotModel, law: ContactLaw, tol: float = 1e-9,
                 max_iterations: int = 30, cold_start_iterations: int = 200,
                 cache_dir=None, compiler: str | None = None) -> None:
        super().__init__(robot, law, tol, max_iterations, cold_start_iterations)
        n, k = robot.n_joints, robot.n_capsules
        self.compile_error: str | None = None
        #: Steps solved by the compiled Newton / handed to the numpy one.
        self.compiled_steps = 0
        self.numpy_steps = 0
        self._z = np.zeros(3 + n)
        self._q_ref = np.zeros(n)
        self._prev = np.zeros(n + 3 + k + 4 * k + 2 * k * n)
        self._r = np.zeros(3 + n)
        self._matrix = np.zeros((3 + n) ** 2)
        self._min_dist = np.zeros(1)
        self._fn = None
        self._lib: tuple[object, object] | None = None
        try:
            import ctypes

            from wamqp.control.native import build_library

            key = _function_key(robot, law)
            if key not in _LIBRARIES:
                f = build_residual_function(robot, law)
                try:
                    _LIBRARIES[key] = (
                        f, ctypes.PyDLL(str(build_library([f], cache_dir, compiler))))
                except (CompileError, OSError) as err:
                    self.compile_error = str(err)
            self._lib = _LIBRARIES.get(key)
            self._bind()
        except Exception as err:  # an unsupported joint type, no casadi: numpy path
            self.compile_error = f"{type(err).__name__}: {err}"

    def _bind(self) -> None:
        """Bind the compiled function to this instance's own buffers."""
        from wamqp.control.native import CFunction

        if self._lib is not None:
            f, lib = self._lib
            self._fn = CFunction(lib, f, [self._z, self._q_ref, self._prev],  # type: ignore[arg-type]
                                 [self._r, self._matrix, self._min_dist])

    def __deepcopy__(self, memo: dict[int, object]) -> CompiledStaticSolver:
        """A copy with its own buffers (the planner copies a prototype plant)."""
        import copy

        new = object.__new__(type(self))
        memo[id(self)] = new
        for key, value in self.__dict__.items():
            if key not in ("_fn", "_lib"):
                setattr(new, key, copy.deepcopy(value, memo))
        new._lib, new._fn = self._lib, None
        new._bind()
        return new

    @property
    def compiled(self) -> bool:
        return self._fn is not None

    def load(self, q_ref: np.ndarray, prev: Equilibrium) -> None:
        """Set the compiled function's step inputs: servo references, previous state."""
        k = self.robot.n_capsules
        geo = prev.geometry
        jp = prev.kinematics.point_jacobian(np.arange(k), geo.link_point_m)
        self._prev[:] = np.concatenate([
            prev.q_rad, prev.object_pose,
            np.where(prev.forces_n[:, 0] > 0.0, prev.stretch_m, 0.0),
            geo.tangent.reshape(-1), geo.lever_m.reshape(-1), jp.reshape(-1)])
        self._q_ref[:] = q_ref

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Compiled ``(R, Newton matrix)`` at ``z = (x_o, q)`` for the inputs of
        :meth:`load` (copies)."""
        self._z[:] = z
        self._fn()  # type: ignore[misc]
        size = self._z.size
        return self._r.copy(), self._matrix.reshape(size, size).copy()

    def solve(self, q_ref: np.ndarray, prev: Equilibrium | None,
              q0: np.ndarray | None = None, pose0: np.ndarray | None = None,
              *, check: bool = True) -> Equilibrium:
        if self._fn is None or prev is None or q0 is not None or pose0 is not None:
            self.numpy_steps += 1
            return super().solve(q_ref, prev, q0, pose0, check=check)
        self.load(q_ref, prev)
        # the same start as the numpy path: the servo motion carries the links
        z = np.concatenate([prev.object_pose, prev.q_rad + (q_ref - prev.q_ref_rad)])
        size = z.size
        degenerate = False

        def residual(x: np.ndarray) -> np.ndarray:
            nonlocal degenerate
            self._z[:] = x
            self._fn()  # type: ignore[misc]
            degenerate |= bool(self._min_dist[0] < 1e-9)
            return self._r.copy()

        z, it, converged = self._newton(z, residual,
                                        lambda: self._matrix.reshape(size, size).copy(),
                                        self.max_iterations)
        out = self.residual(q_ref, z[3:], z[:3], prev)  # the reference model decides
        res = float(max(np.abs(out[-2]).max(), np.abs(out[-1]).max()))
        if res >= self.tol and (converged or degenerate):
            # rounding at a stick/slip switch, or no normal: the numpy Newton goes on
            self.numpy_steps += 1
            return super().solve(q_ref, prev, z[3:].copy(), z[:3].copy(), check=check)
        self.compiled_steps += 1
        return self._result(q_ref, z, out, it, check)
