"""The compiled (CasADi → C) tick map against the numpy path and finite differences.

Preload: the states are the default grasp's static equilibrium (≈ 2.5–3.1 N normal
forces) with small perturbations; forces are "measured" as ``k_n δ`` with zero
tangential part (sticking), the compiled path's domain.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.control.fast_tick import (
    CompileError,
    FastController,
    build_library,
    point_jacobian,
    symbolic_chain,
)
from wamqp.control.qp import GraspQP, QPData
from wamqp.control.types import Goal, RobotState, TickStatus
from wamqp.field.fields import naive_field, perturbed_field
from wamqp.field.lyapunov import goal_errors, lyapunov, lyapunov_gradient
from wamqp.model.contacts import capsule_disc_geometry
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium
from wamqp.model.grasp import active_maps, incompatibility, squeeze_metric
from wamqp.model.robot import RobotModel, load_robot
from wamqp.scenarios import reachable_object_goal, squeeze_goal
from wamqp.sim.quasistatic import QuasiStaticSim

TOL = 1e-9


@pytest.fixture(scope="module")
def cfg() -> SceneConfig:
    return load_config(default_config_path())


@pytest.fixture(scope="module")
def robot(cfg: SceneConfig) -> RobotModel:
    return load_robot(cfg)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("wamqp_cache")


def _fast(cfg: SceneConfig, robot: RobotModel, cache_dir: Path,
          field: str | None = None) -> FastController:
    fc = FastController(cfg, robot=robot, field=field, cache_dir=cache_dir)
    if not fc.compiled:
        pytest.skip(f"no compiled path here: {fc.compile_error}")
    return fc


@pytest.fixture(scope="module")
def fast(cfg: SceneConfig, robot: RobotModel, cache_dir: Path) -> FastController:
    return _fast(cfg, robot, cache_dir)


@pytest.fixture(scope="module")
def equilibrium(cfg: SceneConfig, robot: RobotModel):
    return initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                               np.asarray(cfg.grasp.q_init_rad),
                               np.asarray(cfg.object.pose_init))


def _random_states(cfg: SceneConfig, robot: RobotModel, eq, count: int, seed: int):
    """States near the grasp: q ± 0.05 mrad, pose ± 20 µm / 5 mrad, forces k_n δ (sticking).

    (The penetrations at the grasp are ≈ 0.3 mm, so the contact set stays the same.)
    """
    rng = np.random.default_rng(seed)
    kn = cfg.contacts.normal_stiffness_n_per_m
    out = []
    for _ in range(count):
        q = eq.q_rad + 5e-5 * rng.standard_normal(robot.n_joints)
        pose = eq.object_pose + np.array([2e-5, 2e-5, 5e-3]) * rng.standard_normal(3)
        kin = robot.kinematics(q)
        geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m, pose[:2],
                                    cfg.object.radius_m)
        forces = np.zeros((robot.n_capsules, 2))
        forces[:, 0] = kn * np.maximum(geo.penetration_m, 0.0)
        out.append((q, pose, forces))
    return out


def _numpy_reference(ctrl: Controller, q: np.ndarray, pose: np.ndarray,
                     forces: np.ndarray) -> dict:
    """Everything the numpy tick computes for one state (prev_active = None)."""
    cfg, c = ctrl.cfg, ctrl.cfg.controller
    robot = ctrl.robot
    kin = robot.kinematics(q)
    geo = capsule_disc_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m, pose[:2],
                                cfg.object.radius_m)
    active = geo.penetration_m > 0.0
    idx = np.nonzero(active)[0]
    k = robot.n_capsules
    maps = active_maps(kin, geo, active, np.zeros(k, bool), np.zeros(k),
                       cfg.contacts.normal_stiffness_n_per_m,
                       cfg.contacts.tangential_stiffness_n_per_m,
                       cfg.robot.joint_stiffness_nm_per_rad)
    assert maps.full_rank
    goal, w = ctrl.goal, ctrl._weights
    assert goal is not None and w is not None
    e_q, e_o = goal_errors(q, pose, goal.q_rad, goal.object_pose)
    V = lyapunov(e_q, e_o, w)
    a = lyapunov_gradient(e_q, e_o, maps.M, w)
    W = squeeze_metric(maps.F, maps.K, c.squeeze_metric_weight)
    if ctrl.field == "naive":
        fo = naive_field(a, c.gain_per_s)
    else:
        fo = perturbed_field(a, V, maps.M, W, c.gain_per_s, c.decay_per_s, c.rho_low,
                             c.rho_high, c.pinv_damping)
    lower = np.minimum(np.maximum(-ctrl.velocity_max_rad_s, (ctrl.q_min_rad - q) / ctrl.dt_s),
                       0.0)
    upper = np.maximum(np.minimum(ctrl.velocity_max_rad_s, (ctrl.q_max_rad - q) / ctrl.dt_s),
                       0.0)
    qp = GraspQP(ctrl.n_joints, k, ctrl.params)
    qp.assemble(QPData(u_rad_s=fo.u_rad_s, W=W, active_index=idx,
                       sliding=np.zeros(idx.size, bool), forces_n=forces[idx], F=maps.F,
                       D=maps.J - maps.G.T @ maps.M, M=maps.M, a=a, V=V,
                       dq_lower_rad_s=lower, dq_upper_rad_s=upper))
    return {"geo": geo, "active": active, "idx": idx, "maps": maps, "W": W, "a": a, "V": V,
            "e_q": e_q, "e_o": e_o, "field": fo, "qp": qp}


def _close(actual: np.ndarray, expected: np.ndarray, what: str, scale: float = 1.0) -> None:
    np.testing.assert_allclose(actual, expected, rtol=TOL, atol=TOL * scale, err_msg=what)


@pytest.mark.parametrize("goal_kind", ["object", "joint", "both"])
def test_compiled_map_matches_numpy(cfg: SceneConfig, robot: RobotModel, fast: FastController,
                                    equilibrium, goal_kind: str) -> None:
    obj = reachable_object_goal(cfg, robot=robot)
    joint = squeeze_goal(cfg, robot=robot)
    goal = {"object": obj, "joint": joint,
            "both": Goal(q_rad=joint.q_rad, object_pose=obj.object_pose)}[goal_kind]
    ref_ctrl = Controller(cfg, robot=robot)
    ref_ctrl.set_goal(goal)
    fast.set_goal(goal)
    kn = cfg.contacts.normal_stiffness_n_per_m
    for q, pose, forces in _random_states(cfg, robot, equilibrium, 12, seed=7):
        ref = _numpy_reference(ref_ctrl, q, pose, forces)
        out = fast.evaluate(q, pose, forces, None)
        idx, m = ref["idx"], ref["maps"]
        rows = np.ravel(np.column_stack([2 * idx, 2 * idx + 1]))
        inactive_rows = np.setdiff1d(np.arange(2 * robot.n_capsules), rows)
        _close(out["penetration"], ref["geo"].penetration_m, "penetration")
        np.testing.assert_array_equal(out["active"] > 0.5, ref["active"])
        assert not out["sliding"].any()
        _close(out["G"][:, rows], m.G, "G")
        _close(out["J"][rows], m.J, "J")
        _close(out["K"][np.ix_(rows, rows)], m.K, "K", scale=kn)
        _close(out["M"], m.M, "M")
        _close(out["F"][rows], m.F, "F", scale=kn)
        for name in ("G",):
            assert not out[name][:, inactive_rows].any()
        for name in ("J", "F"):
            assert not out[name][inactive_rows].any(), name
        assert out["cond1"][0] < 1e8 / 3
        _close(out["W"], ref["W"], "W")
        _close(out["e_q"], ref["e_q"], "e_q")
        _close(out["e_o"], ref["e_o"], "e_o")
        _close(out["V"], [ref["V"]], "V")
        _close(out["a"], ref["a"], "a")
        _close(out["u"], ref["field"].u_rad_s, "field u")
        _close(out["rho"], [ref["field"].rho], "rho")
        qp = ref["qp"]
        for name in ("H", "g", "C", "lo", "up", "lb", "ub"):
            _close(getattr(fast.qp, name), getattr(qp, name), f"QP {name}")
        ok, probe, at_goal, distance = out["status"]
        assert ok == 1.0 and np.isfinite(probe)
        e_q, e_o = ref["e_q"], ref["e_o"]
        R = cfg.object.radius_m
        _close([distance], [np.sqrt(e_q @ e_q + e_o[:2] @ e_o[:2] + (R * e_o[2]) ** 2)],
               "distance")
        assert (at_goal == 1.0) == ref_ctrl._at_goal(e_q, e_o)


def test_naive_field_compiles_and_matches(cfg: SceneConfig, robot: RobotModel,
                                          cache_dir: Path, equilibrium) -> None:
    fc = _fast(cfg, robot, cache_dir, field="naive")
    goal = squeeze_goal(cfg, robot=robot)
    ref_ctrl = Controller(cfg, robot=robot, field="naive")
    ref_ctrl.set_goal(goal)
    fc.set_goal(goal)
    for q, pose, forces in _random_states(cfg, robot, equilibrium, 4, seed=3):
        ref = _numpy_reference(ref_ctrl, q, pose, forces)
        out = fc.evaluate(q, pose, forces, None)
        _close(out["u"], ref["field"].u_rad_s, "naive u")
        for name in ("H", "g", "C", "lo", "up", "lb", "ub"):
            _close(getattr(fc.qp, name), getattr(ref["qp"], name), f"QP {name}")


def test_post_matches_numpy(cfg: SceneConfig, robot: RobotModel, fast: FastController,
                            equilibrium) -> None:
    """χ, aᵀq̇ and the predicted forces for the same q̇."""
    ref_ctrl = Controller(cfg, robot=robot)
    goal = reachable_object_goal(cfg, robot=robot)
    ref_ctrl.set_goal(goal)
    fast.set_goal(goal)
    rng = np.random.default_rng(11)
    for q, pose, forces in _random_states(cfg, robot, equilibrium, 6, seed=5):
        ref = _numpy_reference(ref_ctrl, q, pose, forces)
        fast.evaluate(q, pose, forces, None)
        dq = 0.2 * rng.standard_normal(robot.n_joints)
        fast._dq[:] = dq
        assert fast._post() == 0
        n = robot.n_joints
        dq = np.clip(dq, fast.qp.lb[:n], fast.qp.ub[:n])
        np.testing.assert_array_equal(fast.post_out["dq"], dq)
        m = ref["maps"]
        chi = incompatibility(dq, m.J, m.K, m.F)
        pred = forces.copy()
        pred[ref["idx"]] += (fast.dt_s * (m.F @ dq)).reshape(-1, 2)
        _close(fast.post_out["chi"], [chi], "chi")
        _close(fast.post_out["lyapunov_rate"], [ref["a"] @ dq], "a·dq")
        _close(fast.post_out["predicted"].reshape(-1, 2), pred, "predicted forces")


def test_symbolic_chain_matches_pinocchio_and_fd(robot: RobotModel) -> None:
    """Joint placements equal Pinocchio's; point Jacobians equal central differences."""
    n = robot.n_joints
    q = ca.SX.sym("q", n)
    chain = symbolic_chain(robot, q)
    rng = np.random.default_rng(2)
    outs, names = [], []
    for i, cap in enumerate(robot.capsules):
        local = 0.5 * (cap.p0_local_m + cap.p1_local_m) + np.array([0.0, 0.01, 0.0])
        R, t = chain.rotation[cap.joint_id], chain.translation[cap.joint_id]
        p = (t + R @ ca.SX(local))[0:2]
        outs += [p, point_jacobian(robot, chain, i, p)]
        names += [f"p{i}", f"J{i}"]
    f = ca.Function("pts", [q], outs)
    place = ca.Function("place", [q], [ca.vertcat(ca.vec(chain.rotation[j]), chain.translation[j])
                                       for j in range(1, robot.model.njoints)])
    data = robot.model.createData()
    for _ in range(5):
        qv = rng.uniform(-2.5, 2.5, n)
        pin.forwardKinematics(robot.model, data, qv)
        for j, val in enumerate(place(qv), start=1):
            val = np.asarray(val).ravel()
            np.testing.assert_allclose(val[:9], data.oMi[j].rotation.ravel(order="F"),
                                       atol=1e-12)
            np.testing.assert_allclose(val[9:], data.oMi[j].translation, atol=1e-12)
        res = f(qv)
        h = 1e-6
        for i in range(robot.n_capsules):
            jac = np.asarray(res[2 * i + 1])
            fd = np.empty((2, n))
            for j in range(n):
                e = np.zeros(n)
                e[j] = h
                fd[:, j] = (np.asarray(f(qv + e)[2 * i]).ravel()
                            - np.asarray(f(qv - e)[2 * i]).ravel()) / (2 * h)
            np.testing.assert_allclose(jac, fd, atol=1e-8, err_msg=f"capsule {i}")


def test_contact_jacobian_normal_rows_fd(cfg: SceneConfig, robot: RobotModel,
                                         fast: FastController, equilibrium) -> None:
    """Row 2i of J is ∂δ_i/∂q at a fixed object pose (central differences).

    A link moving along n (into the object) deepens the penetration: ``δ̇ = n·J_p q̇``.
    """
    fast.set_goal(reachable_object_goal(cfg, robot=robot))
    for q, pose, forces in _random_states(cfg, robot, equilibrium, 3, seed=9):
        J = fast.evaluate(q, pose, forces, None)["J"].copy()
        active = fast.out["active"] > 0.5
        h = 1e-7
        fd = np.empty((robot.n_capsules, robot.n_joints))
        for j in range(robot.n_joints):
            e = np.zeros(robot.n_joints)
            e[j] = h
            dp = fast.evaluate(q + e, pose, forces, None)["penetration"].copy()
            dm = fast.evaluate(q - e, pose, forces, None)["penetration"].copy()
            fd[:, j] = (dp - dm) / (2 * h)
        np.testing.assert_allclose(J[0::2][active], fd[active], atol=1e-7)


def test_fast_controller_closed_loop_matches_numpy(cfg: SceneConfig, robot: RobotModel,
                                                   fast: FastController) -> None:
    """Same states in, same commands out (to the QP tolerance), on the fast path."""
    plant = QuasiStaticSim(cfg, robot=robot)
    ref = Controller(cfg, robot=robot)
    goal = reachable_object_goal(cfg, robot=robot)
    fast.reset()
    ref.set_goal(goal)
    fast.set_goal(goal)
    before = fast.fast_ticks
    t = 0.0
    for i in range(150):
        state = plant.measure(t, seq=i)
        a, b = ref.step(state), fast.step(state)
        assert a.diagnostics.status == b.diagnostics.status
        np.testing.assert_allclose(b.dq_rad_s, a.dq_rad_s, atol=1e-6)
        np.testing.assert_allclose(b.diagnostics.predicted_forces_n,
                                   a.diagnostics.predicted_forces_n, atol=1e-6)
        assert abs(a.diagnostics.rho - b.diagnostics.rho) < 1e-6
        assert np.all(np.isfinite(b.dq_rad_s))
        plant.step(a.dq_rad_s, ref.dt_s)
        t += ref.dt_s
    assert fast.fast_ticks - before > 100


def test_sliding_or_unmeasured_forces_take_the_numpy_path(cfg: SceneConfig, robot: RobotModel,
                                                          fast: FastController,
                                                          equilibrium) -> None:
    goal = reachable_object_goal(cfg, robot=robot)
    ref = Controller(cfg, robot=robot)
    for ctrl in (ref, fast):
        ctrl.reset()
        ctrl.set_goal(goal)
    forces = equilibrium.forces_n.copy()
    on = forces[:, 0] > 0
    forces[on, 1] = cfg.contacts.friction_mu * forces[on, 0]  # at the cone's edge
    sliding = RobotState(0.0, equilibrium.q_rad, object_pose=equilibrium.object_pose,
                         contact_forces_n=forces)
    unmeasured = RobotState(0.002, equilibrium.q_rad, object_pose=equilibrium.object_pose)
    for state in (sliding, unmeasured):
        n0 = fast.numpy_ticks
        a, b = ref.step(state), fast.step(state)
        assert fast.numpy_ticks == n0 + 1
        assert a.diagnostics.status == b.diagnostics.status
        np.testing.assert_allclose(b.dq_rad_s, a.dq_rad_s, atol=1e-9)


def test_no_compiler_falls_back_to_numpy(cfg: SceneConfig, robot: RobotModel, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # no gcc, no cc
    x = ca.SX.sym("x")
    with pytest.raises(CompileError, match="no C compiler"):
        build_library([ca.Function("f", [x], [2 * x])], cache_dir=tmp_path)
    fc = FastController(cfg, robot=robot, cache_dir=tmp_path / "empty")
    assert not fc.compiled and "no C compiler" in fc.compile_error
    ref = Controller(cfg, robot=robot)
    plant = QuasiStaticSim(cfg, robot=robot)
    goal = reachable_object_goal(cfg, robot=robot)
    fc.set_goal(goal)
    ref.set_goal(goal)
    for i in range(5):
        state = plant.measure(0.002 * i, seq=i)
        a, b = ref.step(state), fc.step(state)
        assert b.diagnostics.status == a.diagnostics.status == TickStatus.OK
        np.testing.assert_allclose(b.dq_rad_s, a.dq_rad_s, atol=1e-12)
        plant.step(a.dq_rad_s, ref.dt_s)
    assert fc.fast_ticks == 0 and fc.numpy_ticks == 5


def test_broken_compiler_is_reported(cfg: SceneConfig, robot: RobotModel,
                                     tmp_path: Path) -> None:
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: broken' >&2\nexit 3\n")
    fake.chmod(0o755)
    fc = FastController(cfg, robot=robot, cache_dir=tmp_path / "cache", compiler=str(fake))
    assert not fc.compiled and "broken" in fc.compile_error


def test_daqp_solver_matches_proxsuite(cfg: SceneConfig, robot: RobotModel,
                                       cache_dir: Path) -> None:
    """The fast tick with DAQP first gives the commands of the one with ProxSuite first.

    Both controllers see the same states (the DAQP run drives the plant); each status
    must say ``solved`` without a fallback, so each solver really ran.
    """
    fd = FastController(cfg, robot=robot, cache_dir=cache_dir, qp_solver="daqp")
    fp = FastController(cfg, robot=robot, cache_dir=cache_dir, qp_solver="proxqp")
    if not fd.compiled:
        pytest.skip(f"no compiled path here: {fd.compile_error}")
    assert fd.qp_solver == "daqp" and fp.qp_solver == "proxqp"
    plant = QuasiStaticSim(cfg, robot=robot)
    goal = reachable_object_goal(cfg, robot=robot)
    fd.set_goal(goal)
    fp.set_goal(goal)
    t = 0.0
    solved = 0
    for i in range(100):
        state = plant.measure(t, seq=i)
        a, b = fd.step(state), fp.step(state)
        assert a.diagnostics.status == b.diagnostics.status
        if a.diagnostics.status == TickStatus.OK:
            assert a.diagnostics.solve_status == b.diagnostics.solve_status == "solved"
            solved += 1
        np.testing.assert_allclose(b.dq_rad_s, a.dq_rad_s, atol=2e-5)
        plant.step(a.dq_rad_s, fd.dt_s)
        t += fd.dt_s
    assert solved > 50 and fd.fast_ticks > 50


def test_fast_input_check_matches_the_base_check(cfg: SceneConfig, robot: RobotModel,
                                                 fast: FastController, equilibrium) -> None:
    q, pose, f = equilibrium.q_rad, equilibrium.object_pose, equilibrium.forces_n
    n = robot.n_joints
    bad_q = q.copy()
    bad_q[2] = np.nan
    bad_f = f.copy()
    bad_f[1, 1] = np.inf
    states = [
        RobotState(0.0, q),
        RobotState(0.0, q, dq_rad_s=np.zeros(n), effort_nm=np.ones(n), object_pose=pose,
                   contact_forces_n=f),
        RobotState(0.0, bad_q, object_pose=pose),
        RobotState(0.0, q, object_pose=pose, contact_forces_n=bad_f),
        RobotState(0.0, q, contact_forces_n=f[:3]),
        RobotState(0.0, q, effort_nm=np.full(n, -np.inf)),
        RobotState(float("nan"), q),
        RobotState(0.0, None),  # type: ignore[arg-type]
        RobotState(0.0, np.full(n, 1e308), object_pose=pose),
    ]
    for state in states:
        assert fast._check_state(state) == Controller._check_state(fast, state)


def test_at_goal_flag(cfg: SceneConfig, robot: RobotModel, fast: FastController,
                      equilibrium) -> None:
    """A goal at the current state is reached; one just outside a tolerance is not."""
    q, pose, f = equilibrium.q_rad, equilibrium.object_pose, equilibrium.forces_n
    for goal, reached in [
        (Goal(q_rad=q + 0.01, object_pose=pose + np.array([0.002, 0.0, 0.02])), True),
        (Goal(q_rad=q + np.array([0.0, 0.0, 0.03, 0.0, 0.0, 0.0])), False),
        (Goal(object_pose=pose + np.array([0.0, 0.004, 0.0])), False),
        (Goal(object_pose=pose + np.array([0.0, 0.0, -0.04])), False),
    ]:
        fast.set_goal(goal)
        out = fast.evaluate(q, pose, f, None)
        assert (out["status"][2] == 1.0) == reached, goal


def test_goal_change_reaches_the_compiled_map(cfg: SceneConfig, robot: RobotModel,
                                              fast: FastController, equilibrium) -> None:
    """Goals replaced many times (addresses get reused) always reach the C inputs."""
    q, pose, f = equilibrium.q_rad, equilibrium.object_pose, equilibrium.forces_n
    for i in range(50):
        target = pose + np.array([0.001 * (i % 7), 0.0, 0.0])
        fast.set_goal(Goal(object_pose=target.copy()))
        np.testing.assert_array_equal(fast.evaluate(q, pose, f, None)["e_o"][:2],
                                      (pose - target)[:2])
    fast.clear_goal()
    fast.evaluate(q, pose, f, None)
    assert fast._in["has_o"][0] == 0.0 and fast._in["has_q"][0] == 0.0


def test_rank_deficient_grasp_takes_the_numpy_path(cfg: SceneConfig, robot: RobotModel,
                                                   fast: FastController, equilibrium) -> None:
    """With the object out of the arms (no contact, H = 0), the numpy tick holds."""
    goal = reachable_object_goal(cfg, robot=robot)
    ref = Controller(cfg, robot=robot)
    for ctrl in (ref, fast):
        ctrl.reset()
        ctrl.set_goal(goal)
    pose = equilibrium.object_pose + np.array([0.0, 0.3, 0.0])
    state = RobotState(0.0, equilibrium.q_rad, object_pose=pose,
                       contact_forces_n=np.zeros((robot.n_capsules, 2)))
    n0 = fast.numpy_ticks
    a, b = ref.step(state), fast.step(state)
    assert fast.numpy_ticks == n0 + 1
    # first tick of the loss: a hold, not yet a lost grasp (controller.grasp_lost_time_s)
    assert a.diagnostics.status == b.diagnostics.status == TickStatus.GRASP_UNSETTLED
    assert b.diagnostics.reason == a.diagnostics.reason


def test_deep_copy_has_its_own_buffers(cfg: SceneConfig, robot: RobotModel,
                                       fast: FastController, equilibrium) -> None:
    """The planner deep-copies a prototype controller: the copy must not share buffers."""
    import copy

    fast.reset()
    goal = reachable_object_goal(cfg, robot=robot)
    fast.set_goal(goal)
    twin = copy.deepcopy(fast, memo={id(fast.robot): fast.robot, id(fast.cfg): fast.cfg})
    assert twin.compiled and twin.qp.C is not fast.qp.C and twin.out["qp_C"] is twin.qp.C
    q, pose, f = equilibrium.q_rad, equilibrium.object_pose, equilibrium.forces_n
    fast.evaluate(q, pose, f, None)
    before = fast.qp.C.copy()
    twin.set_goal(Goal(q_rad=q + 0.05))
    twin.evaluate(q + 1e-5, pose, f, None)
    np.testing.assert_array_equal(fast.qp.C, before)  # the original is untouched
    assert not np.array_equal(twin.qp.C, before)
    state = RobotState(0.0, q, object_pose=pose, contact_forces_n=f)
    assert np.all(np.isfinite(twin.step(state).dq_rad_s))


def test_daemon_factory(cfg: SceneConfig) -> None:
    from wamqp.control.fast_tick import fast_daqp_controller
    from wamqp.service.daemon_main import make_controller

    ctrl = make_controller(cfg, "wamqp.control.fast_tick:fast_daqp_controller")
    assert isinstance(ctrl, FastController) and ctrl.qp_solver == "daqp"
    assert fast_daqp_controller(cfg).n_joints == 6


def test_integrated_object_pose_matches_numpy(cfg: SceneConfig, robot: RobotModel,
                                              fast: FastController) -> None:
    """Bridge without object pose: both integrate v_o = M q̇ the same way."""
    blind = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"publish_object": False})})
    plant = QuasiStaticSim(blind, robot=robot)
    ref = Controller(cfg, robot=robot)
    goal = reachable_object_goal(cfg, robot=robot)
    fast.reset()
    ref.set_goal(goal)
    fast.set_goal(goal)
    before = fast.fast_ticks
    t = 0.0
    for i in range(120):
        state = plant.measure(t, seq=i)
        assert state.object_pose is None
        a, b = ref.step(state), fast.step(state)
        assert a.diagnostics.status == b.diagnostics.status
        np.testing.assert_allclose(b.diagnostics.object_pose, a.diagnostics.object_pose,
                                   atol=1e-9)
        np.testing.assert_allclose(b.dq_rad_s, a.dq_rad_s, atol=1e-6)
        plant.step(a.dq_rad_s, ref.dt_s)
        t += ref.dt_s
    assert fast.fast_ticks - before > 100
