"""The one tick graph (wamqp.control.stages) against independent references.

References, never a second copy of the pipeline: Pinocchio (joint placements,
frame Jacobians), central finite differences (every map that is a derivative), the
nonlinear statics of :mod:`wamqp.model.equilibrium` (G f = −w_ext at equilibrium;
M and F as the response of the solved equilibrium to a servo step), numpy's least
squares, and qpsolvers (Clarabel, OSQP) on the QP data. The generated C and CasADi's
own evaluation are two evaluations of the same graph and must agree.

States: the default grasp's static equilibrium (preload ≈ 2.5–3.1 N) and small
perturbations of it.
"""

from __future__ import annotations

import copy
import ctypes
import itertools
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest
import qpsolvers

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.native import (
    OPTIONAL_CFLAGS,
    CFunction,
    build_library,
    find_compiler,
    inline_min_max,
    native_target,
)
from wamqp.control.qp import INF
from wamqp.control.types import Goal, Mode, RobotState, TickStatus
from wamqp.exceptions import CompileError, ConfigError
from wamqp.model.chain import point_jacobian, symbolic_chain
from wamqp.model.equilibrium import StaticSolver, contact_law
from wamqp.model.robot import RobotModel
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("wamqp_cache")


@pytest.fixture(scope="module")
def native(cfg: SceneConfig, robot: RobotModel, cache_dir: Path) -> Controller:
    ctrl = Controller(cfg, robot=robot, backend="auto", cache_dir=cache_dir)
    if not ctrl.compiled:
        pytest.skip(f"no compiled tick here: {ctrl.compile_error}")
    return ctrl


@pytest.fixture(scope="module")
def interpreted(cfg: SceneConfig, robot: RobotModel) -> Controller:
    return Controller(cfg, robot=robot, backend="interpreted")


def _np(x: ca.DM) -> np.ndarray:
    return np.asarray(x, dtype=float)


def _vec(x: ca.DM) -> np.ndarray:
    return _np(x).ravel()


def run_stages(ctrl: Controller, q: np.ndarray, pose: np.ndarray,
               forces: np.ndarray | None = None, effort: np.ndarray | None = None,
               prev_active: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Call the named stages one after the other (plumbing only); numpy results."""
    s = ctrl.stages
    k = ctrl.k
    P = ctrl._params
    prev = np.zeros(k) if prev_active is None else prev_active
    c = {key: _vec(v) for key, v in s.contacts(q=q, pose=pose, prev_active=prev,
                                               params=P).items()}
    meas = np.zeros(2 * k) if forces is None else np.asarray(forces, float).ravel()
    pf = s.prior_forces(measured=meas, has_measured=float(forces is not None),
                        penetration=c["penetration"], active=c["active"],
                        slip_speed=np.ones(ctrl.k), params=P)  # slipping: μ decides
    out = dict(c)
    out["sliding"], out["mu_sign"] = _vec(pf["sliding"]), _vec(pf["mu_sign"])
    mp = s.maps(q=q, normal=c["normal"], tangent=c["tangent"], link_point=c["link_point"],
                lever=c["lever"], active=c["active"], sliding=pf["sliding"],
                mu_sign=pf["mu_sign"], params=P)
    out.update({key: _np(v) for key, v in mp.items()})
    out["full_rank"] = bool(_vec(mp["full_rank"])[0] > 0.5)
    f = s.forces(prior=pf["forces"], has_measured=float(forces is not None),
                 has_effort=float(effort is not None),
                 effort=np.zeros(ctrl.n_joints) if effort is None else effort,
                 active=c["active"], G=mp["G"], J=mp["J"], full_rank=mp["full_rank"],
                 params=P)
    out["forces"] = _vec(f["forces"])
    return out


def _fd(fun, x: np.ndarray, h: float) -> np.ndarray:
    """Central differences of a vector function, one column per entry of x."""
    cols = []
    for j in range(x.size):
        e = np.zeros_like(x)
        e[j] = h
        cols.append((np.ravel(fun(x + e)) - np.ravel(fun(x - e))) / (2 * h))
    return np.column_stack(cols)


def _states(grasp, count: int, seed: int):
    """Near the grasp: q ± 50 µrad, pose ± 20 µm / 5 mrad (the contact set is kept)."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield (grasp.q_rad + rng.uniform(-5e-5, 5e-5, grasp.q_rad.size),
               grasp.object_pose + np.concatenate([rng.uniform(-2e-5, 2e-5, 2),
                                                   rng.uniform(-5e-3, 5e-3, 1)]))


# -- kinematics and contacts --------------------------------------------------------


def test_symbolic_chain_matches_pinocchio_placements_and_jacobians(robot: RobotModel) -> None:
    """Joint placements equal Pinocchio's; point Jacobians equal Pinocchio's frame Jacobians."""
    n = robot.n_joints
    q = ca.SX.sym("q", n)
    chain = symbolic_chain(robot, q)
    place = ca.Function("place", [q], [ca.vertcat(ca.vec(chain.rotation[j]), chain.translation[j])
                                       for j in range(1, robot.model.njoints)])
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(2)
    for _ in range(5):
        qv = rng.uniform(-2.5, 2.5, n)
        pin.computeJointJacobians(model, data, qv)
        pin.updateFramePlacements(model, data)
        for j, val in enumerate(place(qv), start=1):
            val = _vec(val)
            np.testing.assert_allclose(val[:9], data.oMi[j].rotation.ravel(order="F"),
                                       atol=1e-12)
            np.testing.assert_allclose(val[9:], data.oMi[j].translation, atol=1e-12)
        for i, cap in enumerate(robot.capsules):
            local = 0.5 * (cap.p0_local_m + cap.p1_local_m) + np.array([0.0, 0.01, 0.0])
            world = data.oMi[cap.joint_id].act(local)
            jac = ca.Function("J", [q], [point_jacobian(robot, chain, i, ca.DM(world[:2]))])
            # Pinocchio: the frame Jacobian of a point of joint cap.joint_id, world-aligned
            J6 = pin.getJointJacobian(model, data, cap.joint_id, pin.LOCAL_WORLD_ALIGNED)
            offset = world - data.oMi[cap.joint_id].translation
            v = J6[:3] + np.cross(J6[3:].T, offset).T  # v_p = v_j + ω × (p − o_j)
            np.testing.assert_allclose(_np(jac(qv)), v[:2], atol=1e-12, err_msg=f"capsule {i}")


def test_contacts_stage_against_sampled_distance_and_fd(robot: RobotModel, native: Controller,
                                                        grasp, cfg: SceneConfig) -> None:
    """δ = R + r − dist with dist from densely sampled segments; −∂δ/∂centre = n."""
    model, data = robot.model, robot.model.createData()
    R = cfg.object.radius_m
    for q, pose in _states(grasp, 3, seed=4):
        out = run_stages(native, q, pose)
        pin.forwardKinematics(model, data, q)
        s = np.linspace(0.0, 1.0, 20001)
        for i, cap in enumerate(robot.capsules):
            a = data.oMi[cap.joint_id].act(cap.p0_local_m)[:2]
            b = data.oMi[cap.joint_id].act(cap.p1_local_m)[:2]
            pts = a[None] + s[:, None] * (b - a)[None]
            dist = np.min(np.linalg.norm(pts - pose[None, :2], axis=1))
            assert out["penetration"][i] == pytest.approx(R + cap.radius_m - dist, abs=1e-7)

        def pen(c: np.ndarray, q=q, pose=pose) -> np.ndarray:
            return run_stages(native, q, np.array([c[0], c[1], pose[2]]))["penetration"]

        grad = _fd(pen, pose[:2].copy(), 1e-7)
        np.testing.assert_allclose(-grad, out["normal"].reshape(-1, 2), atol=1e-6)
        t = out["tangent"].reshape(-1, 2)
        nn = out["normal"].reshape(-1, 2)
        np.testing.assert_allclose(t, np.column_stack([-nn[:, 1], nn[:, 0]]), atol=1e-15)


def test_activation_hysteresis(native: Controller, grasp, cfg: SceneConfig) -> None:
    """On at δ > 0; a contact that was on stays on down to δ = −hysteresis, then off."""
    h = cfg.contacts.hysteresis_m
    q, pose = grasp.q_rad, grasp.object_pose
    base = run_stages(native, q, pose)
    i = int(np.argmax(base["penetration"]))
    normal = base["normal"][2 * i:2 * i + 2]
    for extra, was_on, expected in [(0.5 * h, True, 1.0), (0.5 * h, False, 0.0),
                                    (2.0 * h, True, 0.0)]:
        # move the disc away from link i along its normal until δ_i = −extra
        shift = base["penetration"][i] + extra
        p = pose + np.concatenate([shift * normal, [0.0]])
        prev = np.zeros(native.k)
        prev[i] = float(was_on)
        out = run_stages(native, q, p, prev_active=prev)
        assert out["penetration"][i] == pytest.approx(-extra, abs=1e-9)
        assert out["active"][i] == expected, (extra, was_on)


# -- maps ------------------------------------------------------------------------------


def test_contact_jacobian_normal_rows_are_the_penetration_gradient(native: Controller,
                                                                   grasp) -> None:
    """Row 2i of J is ∂δ_i/∂q at a fixed object pose (central differences)."""
    for q, pose in _states(grasp, 3, seed=9):
        out = run_stages(native, q, pose)
        active = out["active"] > 0.5
        fd = _fd(lambda x, pose=pose: run_stages(native, x, pose)["penetration"], q, 1e-7)
        np.testing.assert_allclose(out["J"][0::2][active], fd[active], atol=1e-7)


def test_maps_against_the_nonlinear_statics(cfg: SceneConfig, robot: RobotModel,
                                            native: Controller, grasp) -> None:
    """At the solved equilibrium: G f = −w_ext, Jᵀf = K_θ (q_ref − q); and a servo step
    moves the solved equilibrium by M and its forces by F (to first order)."""
    out = run_stages(native, grasp.q_rad, grasp.object_pose)
    f = grasp.forces_n.ravel()
    np.testing.assert_allclose(out["G"] @ f, -native.wrench_ext, atol=1e-8)
    kth = cfg.robot.joint_stiffness_nm_per_rad
    np.testing.assert_allclose(out["J"].T @ f, kth * (grasp.q_ref_rad - grasp.q_rad), atol=1e-8)
    solver = StaticSolver(robot, contact_law(cfg), tol=1e-12, max_iterations=60)
    h = 1e-6
    dpose, dforce = [], []
    for j in range(robot.n_joints):
        e = np.zeros(robot.n_joints)
        e[j] = h
        plus, minus = solver.solve(grasp.q_ref_rad + e, grasp), solver.solve(
            grasp.q_ref_rad - e, grasp)
        dpose.append((plus.object_pose - minus.object_pose) / (2 * h))
        dforce.append((plus.forces_n - minus.forces_n).ravel() / (2 * h))
    M_statics, F_statics = np.column_stack(dpose), np.column_stack(dforce)
    scale_m, scale_f = np.abs(M_statics).max(), np.abs(F_statics).max()
    np.testing.assert_allclose(out["M"], M_statics, atol=2e-2 * scale_m)
    np.testing.assert_allclose(out["F"], F_statics, atol=2e-2 * scale_f)
    # and the internal-force map is internal: G F = 0
    np.testing.assert_allclose(out["G"] @ out["F"], 0.0, atol=1e-8 * scale_f)


def test_rank_decision_in_graph(native: Controller, grasp) -> None:
    """Full rank at the grasp (cond ≪ 1e8, with numpy's 2-norm cond agreeing within 3×);
    rank lost with no contact (H = 0) — decided without dividing by det H."""
    out = run_stages(native, grasp.q_rad, grasp.object_pose)
    assert out["full_rank"]
    cond2 = np.linalg.cond(out["H"])
    assert cond2 / 3.0 - 1e-6 <= float(out["cond"].ravel()[0]) <= 3.0 * cond2 + 1e-6
    far = run_stages(native, grasp.q_rad, grasp.object_pose + np.array([0.0, 0.8, 0.0]))
    assert not far["full_rank"] and np.all(far["M"] == 0.0)
    assert float(far["cond"].ravel()[0]) == INF  # det H = 0 exactly: reported as INF
    assert np.all(np.isfinite(far["F"])) and np.all(far["H"] == 0.0)


def test_sliding_contact_stiffness(native: Controller, grasp, cfg: SceneConfig) -> None:
    """A measured force on the cone edge marks the contact sliding: f_t follows μ̃ f_n,
    so ḟ_t = μ̃ ḟ_n for that contact."""
    mu = cfg.contacts.friction_mu
    forces = grasp.forces_n.copy()
    i = int(np.argmax(forces[:, 0]))
    forces[i, 1] = -mu * forces[i, 0]
    out = run_stages(native, grasp.q_rad, grasp.object_pose, forces=forces)
    assert out["sliding"][i] == 1.0 and out["sliding"].sum() == 1.0
    assert out["full_rank"]
    np.testing.assert_allclose(out["F"][2 * i + 1], -mu * out["F"][2 * i], atol=1e-9)
    np.testing.assert_allclose(out["G"] @ out["F"], 0.0, atol=1e-6 * np.abs(out["F"]).max())


# -- forces ----------------------------------------------------------------------------


def test_force_estimates(native: Controller, grasp) -> None:
    """Efforts: the least-norm least-squares f of [Jᵀ; G] f = [τ; −w_ext] (numpy lstsq).
    Blind: f_n = k_n δ and the least-norm f_t balancing the object."""
    q, pose = grasp.q_rad, grasp.object_pose
    base = run_stages(native, q, pose)
    idx = np.nonzero(base["active"] > 0.5)[0]
    cols = np.concatenate([2 * idx, 2 * idx + 1])
    cols.sort()
    tau = base["J"].T @ grasp.forces_n.ravel() + np.linspace(-0.2, 0.3, native.n_joints)
    est = run_stages(native, q, pose, effort=tau)["forces"]
    A = np.vstack([base["J"].T, base["G"]])[:, cols]
    ref = np.linalg.lstsq(A, np.concatenate([tau, -native.wrench_ext]), rcond=None)[0]
    # Tikhonov ε = 1e-8 (linalg.LSQ_EPS): the least-norm solution to ~2e-6 relative
    np.testing.assert_allclose(est[cols], ref, atol=1e-5 * np.abs(ref).max())
    assert np.all(np.delete(est, cols) == 0.0)
    blind = run_stages(native, q, pose)["forces"].reshape(-1, 2)
    kn = native.cfg.contacts.normal_stiffness_n_per_m
    np.testing.assert_allclose(blind[:, 0], kn * np.maximum(base["penetration"], 0.0)
                               * (base["active"] > 0.5), atol=1e-12)
    Gt, Gn = base["G"][:, 1::2][:, idx], base["G"][:, 0::2][:, idx]
    ft = np.linalg.lstsq(Gt, -native.wrench_ext - Gn @ blind[idx, 0], rcond=None)[0]
    np.testing.assert_allclose(blind[idx, 1], ft, atol=1e-7)


# -- field and QP ----------------------------------------------------------------------


def test_field_gradient_is_the_lyapunov_rate(native: Controller, grasp, cfg) -> None:
    """a = dV/dq along q̇ with the object moving by M q̇ (central differences)."""
    goal = Goal(q_rad=grasp.q_rad + 0.05,
                object_pose=grasp.object_pose + np.array([0.004, 0.0, 0.05]))
    native.set_goal(goal)
    native._load_goal()
    gb, gl = native._goal, native.functions.goal
    q, pose = grasp.q_rad, grasp.object_pose
    out = run_stages(native, q, pose)

    sliding = float(np.any(out["active"] * out["sliding"] > 0.5))
    squeeze = native.stages.squeeze(sliding, out["F"], out["K"],
                                    np.repeat(out["active"], 2), out["D"])

    def field(qq: np.ndarray, pp: np.ndarray) -> dict[str, np.ndarray]:
        res = native.stages.field(
            q=qq, pose=pp, q_goal=gl.view(gb, "q_goal"), pose_goal=gl.view(gb, "pose_goal"),
            wq=gl.view(gb, "wq"), p=gl.view(gb, "p"), has_q=1.0, has_o=1.0,
            tolerances=gl.view(gb, "tolerances"), M=out["M"], squeeze=squeeze,
            params=native._params)
        return {key: _np(v) for key, v in res.items()}

    f0 = field(q, pose)
    a = f0["a"].ravel()
    rng = np.random.default_rng(3)
    for _ in range(3):
        d = rng.normal(size=q.size)
        h = 1e-6
        vp = field(q + h * d, pose + h * out["M"] @ d)["V"].item()
        vm = field(q - h * d, pose - h * out["M"] @ d)["V"].item()
        assert (vp - vm) / (2 * h) == pytest.approx(a @ d, rel=1e-6, abs=1e-9)
    W = f0["W"]
    np.testing.assert_allclose(W, W.T, atol=1e-12)
    assert np.linalg.eigvalsh(W).min() >= 1.0 - 1e-9  # I + (psd)
    u = f0["u"].ravel()
    assert a @ u < 0.0  # the field decreases V
    native.clear_goal()


@pytest.mark.parametrize("kind", ["measured", "effort", "blind", "sliding"])
def test_in_graph_qp_solution_matches_qpsolvers(cfg: SceneConfig, robot: RobotModel,
                                                native: Controller, grasp, kind) -> None:
    """The in-graph DAQP solution solves the QP it was given (Clarabel and OSQP agree)."""
    ctrl = copy.deepcopy(native)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    forces = grasp.forces_n.copy()
    if kind == "sliding":
        i = int(np.argmax(forces[:, 0]))
        forces[i, 1] = cfg.contacts.friction_mu * forces[i, 0]
        ctrl.functions.memory.view(ctrl._memory, "slip")[:] = 1.0  # it slips [m/s]
    effort = cfg.robot.joint_stiffness_nm_per_rad * (grasp.q_ref_rad - grasp.q_rad)
    state = RobotState(0.0, grasp.q_rad, object_pose=grasp.object_pose,
                       contact_forces_n=forces if kind in ("measured", "sliding") else None,
                       effort_nm=effort if kind == "effort" else None)
    cmd = ctrl.step(state)
    assert cmd.diagnostics.status == TickStatus.OK, cmd.diagnostics.reason
    assert cmd.diagnostics.solve_status == "solved"
    if kind == "sliding":
        assert ctrl.functions.report.view(ctrl._report, "sliding").sum() == 1.0
    qp = ctrl.qp
    keep_u, keep_l = qp.up < INF / 2, qp.lo > -INF / 2
    G = np.vstack([qp.C[keep_u], -qp.C[keep_l]])
    h = np.concatenate([qp.up[keep_u], -qp.lo[keep_l]])
    ub = np.where(qp.ub < INF / 2, qp.ub, np.inf)
    n = ctrl.n_joints
    for solver, tol in (("clarabel", 2e-5), ("osqp", 2e-3)):
        opts = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 200000} if solver == "osqp" else {}
        x = qpsolvers.solve_qp(qp.H, qp.g, G, h, None, None, qp.lb, ub, solver=solver, **opts)
        assert x is not None
        np.testing.assert_allclose(cmd.dq_rad_s, np.clip(x[:n], qp.lb[:n], qp.ub[:n]),
                                   atol=tol, err_msg=solver)


def test_post_solve_quantities_by_their_definitions(cfg: SceneConfig, robot: RobotModel,
                                                    native: Controller, grasp) -> None:
    """χ = √(ḟᵀK_s⁻¹ḟ / (Jq̇)ᵀK_s(Jq̇)) on the active block, aᵀq̇, f + dt F q̇."""
    ctrl = copy.deepcopy(native)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    state = RobotState(0.0, grasp.q_rad, object_pose=grasp.object_pose,
                       contact_forces_n=grasp.forces_n)
    cmd = ctrl.step(state)
    assert cmd.diagnostics.status == TickStatus.OK
    out = run_stages(ctrl, grasp.q_rad, grasp.object_pose, forces=grasp.forces_n)
    dq = cmd.dq_rad_s
    pairs = np.repeat(out["active"] > 0.5, 2)
    Ks = 0.5 * (out["K"] + out["K"].T)[np.ix_(pairs, pairs)]
    fdot = (out["F"] @ dq)[pairs]
    ju = (out["J"] @ dq)[pairs]
    chi = np.sqrt(fdot @ np.linalg.solve(Ks, fdot) / (ju @ Ks @ ju))
    assert 0.0 < chi <= 1.0
    assert cmd.diagnostics.chi == pytest.approx(chi, rel=1e-9)
    np.testing.assert_allclose(cmd.diagnostics.predicted_forces_n.ravel(),
                               grasp.forces_n.ravel() + ctrl.dt_s * out["F"] @ dq, atol=1e-12)
    assert cmd.diagnostics.lyapunov_rate < 0.0  # the command decreases V


# -- the tick: kinds, holds, evaluations --------------------------------------------------


def test_generated_c_and_casadi_evaluation_agree(cfg: SceneConfig, robot: RobotModel,
                                                 native: Controller,
                                                 interpreted: Controller) -> None:
    """Two evaluations of the one graph: same commands on a closed loop (both with DAQP)."""
    for ctrl in (native, interpreted):
        ctrl.reset()
        ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    plant = QuasiStaticSim(cfg, robot=robot)
    for i in range(60):
        state = plant.measure(i * native.dt_s, seq=i)
        a, b = native.step(state), interpreted.step(state)
        assert a.diagnostics.status == b.diagnostics.status
        np.testing.assert_allclose(a.dq_rad_s, b.dq_rad_s, atol=1e-9)
        plant.step(a.dq_rad_s, native.dt_s)


@pytest.mark.parametrize("kind", ["measured", "effort", "blind"])
def test_every_tick_kind_runs_the_graph(cfg: SceneConfig, robot: RobotModel,
                                        native: Controller, kind: str) -> None:
    """Closed loop with each kind of force information: moves, one native call a tick."""
    blind_cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(
        update={"publish_object": kind != "blind"})})
    plant = QuasiStaticSim(blind_cfg, robot=robot)
    ctrl = copy.deepcopy(native)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    calls = {"given": 0}
    real = ctrl._evaluator.run_given

    def counting() -> int:
        calls["given"] += 1
        return real()

    ctrl._evaluator.run_given = counting
    ok = 0
    for i in range(80):
        s = plant.measure(i * ctrl.dt_s, seq=i)
        s = RobotState(s.stamp_s, s.q_rad, dq_rad_s=s.dq_rad_s,
                       effort_nm=s.effort_nm if kind == "effort" else None,
                       object_pose=s.object_pose,
                       contact_forces_n=s.contact_forces_n if kind == "measured" else None,
                       seq=s.seq)
        if kind == "effort":
            assert s.effort_nm is not None
        cmd = ctrl.step(s)
        assert np.all(np.isfinite(cmd.dq_rad_s))
        ok += cmd.diagnostics.status == TickStatus.OK
        plant.step(cmd.dq_rad_s, ctrl.dt_s)
    assert ok >= 70
    assert calls["given"] == 0  # no fallback, no second evaluation


def test_rank_loss_then_unsettled_then_lost(cfg: SceneConfig, robot: RobotModel,
                                            native: Controller, grasp) -> None:
    """Object out of the arms: grasp_unsettled, then grasp_rank_deficient after
    grasp_lost_time_s; a hold with zeros, never NaN."""
    ctrl = copy.deepcopy(native)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    far = grasp.object_pose + np.array([0.0, 0.3, 0.0])
    seen = []
    for i in range(60):
        cmd = ctrl.step(RobotState(i * ctrl.dt_s, grasp.q_rad, object_pose=far,
                                   contact_forces_n=np.zeros((robot.n_capsules, 2))))
        assert cmd.mode == Mode.HOLD and np.all(cmd.dq_rad_s == 0.0)
        seen.append(cmd.diagnostics.status)
    assert seen[0] == TickStatus.GRASP_UNSETTLED and seen[-1] == TickStatus.GRASP_RANK
    assert "rank-deficient" in cmd.diagnostics.reason and "0 active" in cmd.diagnostics.reason


def test_generated_daqp_is_warm_started(native: Controller, cfg: SceneConfig,
                                        robot: RobotModel) -> None:
    """The generated DAQP call marks the last multipliers' active set (native.py), and
    leaves out the free rows and the variables then decoupled; the
    multipliers ride in the memory buffer; the answers are the cold solve's (the
    CasADi evaluation, which starts cold, agrees in
    test_generated_c_and_casadi_evaluation_agree)."""
    from wamqp.control.native import compact_daqp_rows, warm_start_daqp

    cg = ca.CodeGenerator("probe.c", {"with_header": False})
    cg.add(native.functions.tick)
    source = cg.dump()
    assert warm_start_daqp(source) != source  # the pattern the patch needs is there
    assert compact_daqp_rows(source) != source  # and the free rows' patch's
    ctrl = copy.deepcopy(native)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    plant = QuasiStaticSim(cfg, robot=robot)
    lam = ctrl.functions.memory.view(ctrl._memory, "lam")
    assert np.all(lam == 0.0)
    cmd = ctrl.step(plant.measure(0.0))
    assert cmd.diagnostics.status == TickStatus.OK
    assert np.any(lam != 0.0)  # the next solve starts from this active set
    # the free rows (an inactive candidate's, both bounds ±INF) were left out of DAQP:
    # each multiplier is where its row is, and a free row's is 0
    free = (ctrl.qp.lo <= -1e19) & (ctrl.qp.up >= 1e19)
    assert np.any(free) and np.all(lam[ctrl.n_joints + ctrl.k + 1:][free] == 0.0)
    # an inactive candidate's force slack is in none of the kept rows: solved alone, at
    # its lower bound 0 with the multiplier DAQP gives a bound there, −(H_jj·0 + g_j)
    n = ctrl.n_joints
    inactive = n + np.flatnonzero(cmd.diagnostics.active == 0)
    assert inactive.size
    np.testing.assert_array_equal(cmd.diagnostics.active == 0,
                                  np.all(ctrl.qp.C[~free][:, n:n + ctrl.k] == 0.0, axis=0))
    np.testing.assert_array_equal(lam[inactive], -ctrl.qp.g[inactive])
    np.testing.assert_array_equal(ctrl.functions.report.view(ctrl._report, "force_slack")
                                  [inactive - n], 0.0)


def test_inlined_min_max_keep_the_nan_rule(tmp_path: Path) -> None:
    """The generated C's ``fmin``/``fmax``, inlined (native.inline_min_max), give what
    CasADi's own evaluation (C's ``fmin``/``fmax``) does: NaN, infinities and signed
    zeros included (a NaN argument yields the other one)."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    f = ca.Function("wamqp_probe_min_max", [x, y], [ca.fmax(x, y), ca.fmin(x, y)])
    cg = ca.CodeGenerator("probe.c", {"with_header": False})
    cg.add(f)
    source = cg.dump()
    assert inline_min_max(source) != source  # the pattern the patch needs is there
    lib = ctypes.PyDLL(str(build_library([f], cache_dir=tmp_path)))
    a, b, hi, lo = np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1)
    call = CFunction(lib, f, [a, b], [hi, lo])
    values = (np.nan, -np.inf, -2.5, -0.0, 0.0, 1e-300, 2.5, np.inf)
    for u, v in itertools.product(values, values):
        a[0], b[0] = u, v
        assert call() == 0
        want = [float(w) for w in f(u, v)]
        np.testing.assert_array_equal([hi[0], lo[0]], want, err_msg=f"fmax/fmin({u}, {v})")


def test_a_compiler_rejecting_an_optional_flag_builds_without(tmp_path: Path) -> None:
    """native.OPTIONAL_CFLAGS: a compiler that names one as unknown gets the build again
    without it, and the library works; any other failure is still an error."""
    real = find_compiler()
    if real is None:
        pytest.skip("no C compiler here")
    picky = tmp_path / "picky-cc"
    rejects = " ".join(OPTIONAL_CFLAGS)
    picky.write_text(f"""#!/bin/sh
for a in "$@"; do
  for r in {rejects}; do
    if [ "$a" = "$r" ]; then echo "picky-cc: unknown argument: '$a'" >&2; exit 1; fi
  done
done
exec {real} "$@"
""")
    picky.chmod(0o755)
    x = ca.SX.sym("x")
    f = ca.Function("wamqp_probe_twice", [x], [2 * x])
    lib = ctypes.PyDLL(str(build_library([f], cache_dir=tmp_path / "cache",
                                         compiler=str(picky))))
    a, y = np.array([1.5]), np.zeros(1)
    assert CFunction(lib, f, [a], [y])() == 0 and y[0] == 3.0
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'broken-cc: no' >&2\nexit 3\n")
    broken.chmod(0o755)
    with pytest.raises(CompileError, match="broken-cc: no"):
        build_library([f], cache_dir=tmp_path / "cache2", compiler=str(broken))


def test_the_cpu_target_is_part_of_the_cache_key(tmp_path: Path) -> None:
    """``-march=native`` builds for the CPU it runs on: a compiler that reports another
    target (a cache shared by two machines) gets its own library, and the first
    target's library is found again when it comes back."""
    real = find_compiler()
    if real is None:
        pytest.skip("no C compiler here")
    cc = tmp_path / "reporting-cc"

    def reports(cpu: str) -> None:
        cc.write_text(f"""#!/bin/sh
for a in "$@"; do
  if [ "$a" = "-###" ]; then echo "cc1 -march={cpu}" >&2; exit 0; fi
done
exec {real} "$@"
""")
        cc.chmod(0o755)
        native_target.cache_clear()

    x = ca.SX.sym("x")
    f = ca.Function("wamqp_probe_target", [x], [3 * x])
    cache = tmp_path / "cache"
    try:
        reports("skylake")
        assert "-march=skylake" in native_target(str(cc))
        first = build_library([f], cache_dir=cache, compiler=str(cc))
        reports("znver4")
        other = build_library([f], cache_dir=cache, compiler=str(cc))
        reports("skylake")
        again = build_library([f], cache_dir=cache, compiler=str(cc))
    finally:
        native_target.cache_clear()
    assert other != first and again == first
    assert sorted(cache.glob("*.so")) == sorted([first, other])


def test_no_compiler_uses_casadi_evaluation(cfg: SceneConfig, robot: RobotModel,
                                            tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # no gcc, no cc
    x = ca.SX.sym("x")
    with pytest.raises(CompileError, match="no C compiler"):
        build_library([ca.Function("f", [x], [2 * x])], cache_dir=tmp_path)
    ctrl = Controller(cfg, robot=robot, backend="auto", cache_dir=tmp_path / "empty")
    assert not ctrl.compiled and "no C compiler" in ctrl.compile_error
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    plant = QuasiStaticSim(cfg, robot=robot)
    cmd = ctrl.step(plant.measure(0.0))
    assert cmd.diagnostics.status == TickStatus.OK and cmd.diagnostics.solve_status == "solved"
    with pytest.raises(ConfigError) as err:
        Controller(cfg, robot=robot, backend="compiled", cache_dir=tmp_path / "empty2")
    assert err.value.field == "controller.backend"


def test_broken_compiler_is_reported(cfg: SceneConfig, robot: RobotModel,
                                     tmp_path: Path) -> None:
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: broken' >&2\nexit 3\n")
    fake.chmod(0o755)
    ctrl = Controller(cfg, robot=robot, backend="auto", cache_dir=tmp_path / "cache",
                      compiler=str(fake))
    assert not ctrl.compiled and "broken" in ctrl.compile_error


def test_daqp_first_matches_proxsuite_first(cfg: SceneConfig, robot: RobotModel,
                                            cache_dir: Path) -> None:
    """In-graph DAQP against the ProxSuite binding on the same states: same commands.

    Each status must say ``solved`` without a fallback, so each solver really ran.
    """
    fd = Controller(cfg, robot=robot, cache_dir=cache_dir, qp_solver="daqp")
    fp = Controller(cfg, robot=robot, cache_dir=cache_dir, qp_solver="proxqp")
    assert fd.qp_solver == "daqp" and fp.qp_solver == "proxqp"
    plant = QuasiStaticSim(cfg, robot=robot)
    goal = reachable_object_goal(cfg, robot=robot)
    fd.set_goal(goal)
    fp.set_goal(goal)
    solved = 0
    for i in range(100):
        state = plant.measure(i * fd.dt_s, seq=i)
        a, b = fd.step(state), fp.step(state)
        assert a.diagnostics.status == b.diagnostics.status
        if a.diagnostics.status == TickStatus.OK:
            assert a.diagnostics.solve_status == b.diagnostics.solve_status == "solved"
            assert b.diagnostics.solve_iterations > 0  # ProxSuite reports its iterations
            solved += 1
        np.testing.assert_allclose(b.dq_rad_s, a.dq_rad_s, atol=2e-5)
        plant.step(a.dq_rad_s, fd.dt_s)
    assert solved > 50


def test_input_check_messages(native: Controller, grasp) -> None:
    q, pose, f = grasp.q_rad, grasp.object_pose, grasp.forces_n
    n = native.n_joints
    bad_q = q.copy()
    bad_q[2] = np.nan
    bad_f = f.copy()
    bad_f[1, 1] = np.inf
    cases = [
        (RobotState(0.0, bad_q, object_pose=pose), "q: non-finite values"),
        (RobotState(0.0, q, object_pose=pose, contact_forces_n=bad_f), "forces: non-finite"),
        (RobotState(0.0, q, contact_forces_n=f[:3]), "forces: expected shape"),
        (RobotState(0.0, q, effort_nm=np.full(n, -np.inf)), "effort: non-finite"),
        # unused by a tick with measured forces, and still refused (the tick's state_sum)
        (RobotState(0.0, q, object_pose=pose, contact_forces_n=f,
                    effort_nm=np.full(n, np.nan)), "effort: non-finite"),
        (RobotState(0.0, q, dq_rad_s=np.full(n, np.nan)), "dq: non-finite"),
        (RobotState(float("nan"), q), "stamp_s: non-finite"),
        (RobotState(0.0, None), "q: missing"),  # type: ignore[arg-type]
    ]
    for state, message in cases:
        memory = native._memory.copy()
        cmd = native.step(state)
        assert cmd.diagnostics.status == TickStatus.BAD_INPUT
        assert cmd.diagnostics.reason.startswith(message), cmd.diagnostics.reason
        np.testing.assert_array_equal(native._memory, memory)  # nothing of it is kept
    ok = RobotState(0.0, q, dq_rad_s=np.zeros(n), effort_nm=np.ones(n), object_pose=pose,
                    contact_forces_n=f)
    assert native._load_state(ok) == ""


def test_at_goal_and_goal_changes_reach_the_graph(native: Controller, grasp) -> None:
    """A goal at the current state is reached; one just outside a tolerance is not;
    goals replaced many times (addresses get reused) always reach the inputs."""
    q, pose, f = grasp.q_rad, grasp.object_pose, grasp.forces_n
    state = RobotState(0.0, q, object_pose=pose, contact_forces_n=f)
    for goal, reached in [
        (Goal(q_rad=q + 0.01, object_pose=pose + np.array([0.002, 0.0, 0.02])), True),
        (Goal(q_rad=q + np.array([0.0, 0.0, 0.03, 0.0, 0.0, 0.0])), False),
        (Goal(object_pose=pose + np.array([0.0, 0.004, 0.0])), False),
        (Goal(object_pose=pose + np.array([0.0, 0.0, -0.04])), False),
    ]:
        native.reset()
        native.set_goal(goal)
        assert (native.step(state).diagnostics.status == TickStatus.AT_GOAL) == reached, goal
    for i in range(30):
        native.reset()
        target = pose + np.array([0.001 * (i % 7), 0.0, 0.0])
        native.set_goal(Goal(object_pose=target.copy(), tolerance_pos_m=1e-9))
        d = native.step(state).diagnostics.distance_to_goal
        assert d == pytest.approx(0.001 * (i % 7), abs=1e-9)
    native.clear_goal()
    assert native.step(state).diagnostics.status == TickStatus.NO_GOAL


def test_deep_copy_has_its_own_buffers(cfg: SceneConfig, robot: RobotModel,
                                       native: Controller, grasp) -> None:
    """The planner deep-copies a prototype controller: the copy must not share buffers."""
    native.reset()
    native.set_goal(reachable_object_goal(cfg, robot=robot))
    twin = copy.deepcopy(native)
    assert twin.compiled and twin.qp.C is not native.qp.C
    assert np.shares_memory(twin.qp.C, twin._qp_buf)
    q, pose, f = grasp.q_rad, grasp.object_pose, grasp.forces_n
    native.step(RobotState(0.0, q, object_pose=pose, contact_forces_n=f))
    before = native.qp.C.copy()
    twin.set_goal(Goal(q_rad=q + 0.05))
    cmd = twin.step(RobotState(0.0, q + 1e-5, object_pose=pose, contact_forces_n=f))
    np.testing.assert_array_equal(native.qp.C, before)  # the original is untouched
    assert not np.array_equal(twin.qp.C, before)
    assert np.all(np.isfinite(cmd.dq_rad_s))


def test_one_build_serves_every_scene_of_a_robot(cfg: SceneConfig, robot: RobotModel,
                                                 native: Controller, grasp) -> None:
    """The scene's numbers are the graph's params input: another stiffness or rate
    needs no new C, and the tick follows the new numbers (here k_n → the blind f_n)."""
    stiffer = cfg.model_copy(update={"contacts": cfg.contacts.model_copy(
        update={"normal_stiffness_n_per_m": 2.0 * cfg.contacts.normal_stiffness_n_per_m}),
        "controller": cfg.controller.model_copy(update={"rate_hz": 250.0})})
    other = Controller(stiffer, robot=robot, backend="auto",
                       cache_dir=native.library_path.parent)
    assert other.library_path == native.library_path and other._built is native._built
    assert other.dt_s == pytest.approx(1 / 250.0)
    a = run_stages(native, grasp.q_rad, grasp.object_pose)["forces"].reshape(-1, 2)
    b = run_stages(other, grasp.q_rad, grasp.object_pose)["forces"].reshape(-1, 2)
    np.testing.assert_allclose(b[:, 0], 2.0 * a[:, 0], rtol=1e-12)


def test_daemon_factory(cfg: SceneConfig) -> None:
    from wamqp.service.daemon_main import make_controller

    ctrl = make_controller(cfg, "wamqp.control.factory:make_controller")
    assert isinstance(ctrl, Controller) and ctrl.qp_solver == cfg.controller.qp_solver
    assert ctrl.n_joints == 6
