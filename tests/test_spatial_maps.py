"""Spatial grasp maps: G, J against finite differences of the geometry, M against the
3-D nonlinear statics, F self-balanced, the friction pyramid, the SE(3) pose error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from spatial_helpers import closing_q, finger_rig

from wamqp.model.primitives import ObjectGeometry, Primitive
from wamqp.model.robot import RobotModel
from wamqp.model.spatial_maps import (
    compliant_maps,
    contact_jacobian,
    friction_pyramid,
    grasp_matrix,
    gravity_wrench,
    integrate_pose,
    pose_error,
    pose_weight,
    pyramid_rows,
    quaternion_to_rotation,
    squeeze_free_twists,
    sticking_maps_at,
)
from wamqp.model.spatial_statics import SpatialContactLaw, SpatialStaticSolver

SPHERE = Primitive("sphere", radius_m=0.1)
KN, KT, KTH = 1.0e4, 5.0e3, 200.0


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> RobotModel:
    return finger_rig(Path(tmp_path_factory.mktemp("rig")))


def _geometry(robot: RobotModel) -> ObjectGeometry:
    return ObjectGeometry(SPHERE, robot.radius_m, np.full(robot.n_capsules, 0.1))


def test_grasp_matrix_is_the_wrench_of_the_contact_forces() -> None:
    rng = np.random.default_rng(0)
    frame = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0].T for _ in range(4)])
    lever = rng.normal(size=(4, 3))
    f = rng.normal(size=(4, 3))
    world = np.einsum("kab,ka->kb", frame, f)  # Σ_a f_a axis_a
    expected = np.concatenate([world.sum(0), np.cross(lever, world).sum(0)])
    np.testing.assert_allclose(grasp_matrix(frame, lever) @ f.reshape(-1), expected,
                               atol=1e-12)


def test_contact_jacobian_normal_rows_are_the_penetration_rate(rig: RobotModel) -> None:
    geom = _geometry(rig)
    rng = np.random.default_rng(1)
    q = closing_q(0.118, rng, 0.3)
    p, R = np.array([0.003, -0.002, 0.001]), pin.exp3(np.array([0.1, 0.2, -0.1]))
    kin = rig.kinematics(q)
    geo = geom(kin.seg_a_m, kin.seg_b_m, p, R)
    idx = np.arange(rig.n_capsules)
    J = contact_jacobian(kin.point_jacobian(idx, geo.link_point_m), geo.frame)
    h = 1e-6
    for j in range(rig.n_joints):
        dq = np.zeros(rig.n_joints)
        dq[j] = h

        def pen(qq):
            k = rig.kinematics(qq)
            return geom(k.seg_a_m, k.seg_b_m, p, R).penetration_m

        fd = (pen(q + dq) - pen(q - dq)) / (2 * h)
        np.testing.assert_allclose(J[0::3, j], fd, atol=1e-7)


def test_grasp_matrix_transpose_is_the_object_point_velocity(rig: RobotModel) -> None:
    """dδ/dt under an object twist v_o is −(Gᵀ v_o)_n; tangential rows move the point."""
    geom = _geometry(rig)
    q = closing_q(0.118, np.random.default_rng(2), 0.3)
    kin = rig.kinematics(q)
    p, R = np.zeros(3), np.eye(3)
    geo = geom(kin.seg_a_m, kin.seg_b_m, p, R)
    G = grasp_matrix(geo.frame, geo.lever_m)
    twist = np.random.default_rng(3).normal(size=6)
    h = 1e-6
    pen = [geom(kin.seg_a_m, kin.seg_b_m, *integrate_pose(p, R, s * h * twist)).penetration_m
           for s in (1, -1)]
    np.testing.assert_allclose((pen[0] - pen[1]) / (2 * h), -(G.T @ twist)[0::3], atol=1e-7)


def test_motion_map_matches_the_nonlinear_statics(rig: RobotModel) -> None:
    """M = H⁻¹GKJ against a finite difference of the 3-D equilibrium in q_ref, at
    0.1–1 N preload per contact and no gravity (geometric stiffness is what M leaves
    out)."""
    geom = _geometry(rig)
    law = SpatialContactLaw(KN, KT, 0.8, KTH, np.zeros(6))
    solver = SpatialStaticSolver(rig, geom, law, tol=1e-10)
    q_ref = closing_q(0.1199, np.random.default_rng(4), 0.2)
    eq0 = solver.solve(q_ref, None, q0=q_ref, position0=np.zeros(3), rotation0=np.eye(3),
                       friction=False)
    assert np.all((eq0.forces_n[:, 0] > 0.05) & (eq0.forces_n[:, 0] < 2.0))
    maps, touching = sticking_maps_at(rig, geom, eq0.q_rad, eq0.position_m, eq0.rotation,
                                      KN, KT, KTH)
    assert touching.all() and maps.full_rank
    h = 1e-5
    fd = np.zeros_like(maps.M)
    for j in range(rig.n_joints):
        dq = np.zeros(rig.n_joints)
        dq[j] = h
        poses = []
        for s in (1, -1):
            eq = solver.solve(q_ref + s * dq, eq0, q0=eq0.q_rad + s * dq,
                              position0=eq0.position_m, rotation0=eq0.rotation)
            poses.append(np.concatenate([eq.position_m, pin.log3(eq.rotation @ eq0.rotation.T)]))
        fd[:, j] = (poses[0] - poses[1]) / (2 * h)
    scale = np.abs(maps.M).max()
    assert scale > 0.05  # the object does move with the joints
    np.testing.assert_allclose(maps.M, fd, atol=0.01 * scale)  # measured: 0.2 %
    # self-balanced internal forces and the K-split of the contact motion
    np.testing.assert_allclose(maps.G @ maps.F, 0.0, atol=1e-6 * np.abs(maps.F).max())
    np.testing.assert_allclose(maps.F, maps.K @ (maps.J - maps.G.T @ maps.M), atol=1e-9)
    assert maps.H.shape == (6, 6) and maps.J.shape == (18, 12) and maps.G.shape == (6, 18)


def test_rank_deficient_grasp_is_flagged_not_regularised() -> None:
    # two opposed normal-only contacts cannot hold the six object directions
    frame = np.stack([np.eye(3), -np.eye(3)])
    G = grasp_matrix(frame, np.array([[-0.1, 0, 0], [0.1, 0, 0]]))
    K = np.diag([1e4, 0, 0] * 2)
    maps = compliant_maps(G, np.eye(6), K)
    assert not maps.full_rank and np.all(maps.M == 0.0)


@pytest.mark.parametrize("free", [0, 2, 6])
def test_squeeze_free_twists_are_the_rigid_motions_the_joints_make(free: int) -> None:
    # J = [Gᵀ A, B]: the first joints move every contact rigidly with the object twist
    # A u (no force change); B's six generic columns deform the contacts (B u lies in
    # the 6-D range of Gᵀ only for u = 0 in R^12); so M ker F spans range(A)
    rng = np.random.default_rng(free)
    frame = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(4)])
    G = grasp_matrix(frame, rng.normal(scale=0.2, size=(4, 3)))
    A = rng.normal(size=(6, free))
    J = np.hstack([G.T @ A, rng.normal(size=(12, 6))])
    K = np.diag([1e4, 5e3, 5e3] * 4)
    ell = 0.25
    twists = squeeze_free_twists(compliant_maps(G, J, K), ell)
    assert twists.shape == (6, free)
    S = np.diag([1.0, 1.0, 1.0, ell, ell, ell])
    np.testing.assert_allclose((S @ twists).T @ (S @ twists), np.eye(free), atol=1e-8)
    if free:  # the same span as A: projecting A onto the basis loses nothing
        P = twists @ np.linalg.pinv(twists)
        np.testing.assert_allclose(P @ A, A, atol=1e-8 * np.abs(A).max())


@pytest.mark.parametrize("facets", [4, 6, 8])
def test_friction_pyramid_is_inscribed_in_the_cone(facets: int) -> None:
    mu_s = 0.4
    A = friction_pyramid(facets, mu_s)
    rng = np.random.default_rng(facets)
    phi = rng.uniform(0, 2 * np.pi, 500)
    fn = rng.uniform(0.5, 10, 500)
    for ratio, inside in ((np.cos(np.pi / facets) * 0.999, True), (1.001, False)):
        f = np.column_stack([fn, ratio * mu_s * fn * np.cos(phi), ratio * mu_s * fn * np.sin(phi)])
        ok = np.all(f @ A.T <= 1e-12, axis=1)
        assert ok.all() if inside else not ok.any()
    # the pyramid's vertices lie on the cone
    vert = 2 * np.pi * (np.arange(facets) + 0.5) / facets
    f = np.column_stack([np.ones(facets), mu_s * np.cos(vert), mu_s * np.sin(vert)])
    np.testing.assert_allclose((f @ A.T).max(axis=1), 0.0, atol=1e-12)
    assert pyramid_rows(3, facets, mu_s).shape == (3 * facets, 9)


def test_pose_error_is_the_world_rotation_vector() -> None:
    quat = np.array([0.1, -0.2, 0.3, 0.9])
    rg = quaternion_to_rotation(quat / np.linalg.norm(quat))
    dtheta = np.array([0.05, -0.02, 0.1])
    p, R = integrate_pose(np.array([1.0, 2.0, 3.0]), rg, np.concatenate([[0.1, 0, 0], dtheta]))
    e = pose_error(p, R, np.array([1.0, 2.0, 3.0]), rg)
    np.testing.assert_allclose(e, np.concatenate([[0.1, 0, 0], dtheta]), atol=1e-12)
    np.testing.assert_allclose(np.diag(pose_weight(0.2)), [1, 1, 1, 0.04, 0.04, 0.04])
    w = gravity_wrench(2.0, np.array([0, 0, -9.81]), np.array([0.1, 0, 0]))
    np.testing.assert_allclose(w, [0, 0, -19.62, 0, 1.962, 0])


def test_planar_maps_are_the_three_row_case(cfg, robot, grasp) -> None:
    """On the default planar cradle, compliant_maps (any twist size) gives the planar
    grasp_maps exactly: the spatial maps are a configuration, not a second formula."""
    from wamqp.model.grasp import grasp_maps
    from wamqp.model.grasp import sticking_maps_at as planar_maps_at

    planar = planar_maps_at(robot, grasp.q_rad, grasp.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)
    generic = compliant_maps(planar.G, planar.J, planar.K)
    reference = grasp_maps(planar.G, planar.J, planar.K)
    for name in ("H", "M", "F", "D"):
        np.testing.assert_array_equal(getattr(generic, name), getattr(reference, name))
    assert generic.full_rank and generic.h_condition == reference.h_condition


def test_the_tick_graph_maps_stage_in_3d_matches_the_model() -> None:
    """contact_maps.spatial_maps_function (the planar maps stage's contact_maps configured with
    3-D frames) gives the numpy spatial maps on the Baxter grasp, inactive candidates
    masked out, and flags a rank-deficient grasp."""
    from wamqp.config import data_dir, load_config
    from wamqp.model.contact_maps import spatial_maps_function
    from wamqp.model.robot import load_robot
    from wamqp.model.spatial_grasp import nominal_pose, object_geometry
    from wamqp.model.spatial_statics import initial_equilibrium, spatial_contact_law
    from wamqp.parameters import parameter_layout

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    robot = load_robot(cfg, spatial=True)
    geom = object_geometry(cfg, robot)
    solver = SpatialStaticSolver(robot, geom, spatial_contact_law(cfg))
    eq = initial_equilibrium(solver, np.asarray(cfg.grasp.q_init_rad), *nominal_pose(cfg))
    c = cfg.contacts
    kth = cfg.robot.joint_stiffness_nm_per_rad
    ref, touching = sticking_maps_at(robot, geom, eq.q_rad, eq.position_m, eq.rotation,
                                     c.normal_stiffness_n_per_m,
                                     c.tangential_stiffness_n_per_m, kth)
    lay = parameter_layout(robot.n_joints, 3)
    params = np.zeros(lay.size)
    params[lay.slices["kn"]] = c.normal_stiffness_n_per_m
    params[lay.slices["kt"]] = c.tangential_stiffness_n_per_m
    params[lay.slices["kth"]] = kth
    geo = eq.geometry
    f = spatial_maps_function(robot)
    k = robot.n_capsules
    out = f(q=eq.q_rad, frame=geo.frame.reshape(-1), link_point=geo.link_point_m.reshape(-1),
            lever=geo.lever_m.reshape(-1), active=touching.astype(float), sliding=np.zeros(k),
            slip=np.zeros(2 * k), params=params)
    rows = np.repeat(touching, 3)  # the active contacts' rows of the padded maps
    assert bool(out["full_rank"])
    for name, atol in (("H", 1e-6), ("M", 1e-9), ("F", 1e-6)):
        mine = np.asarray(out[name])
        mine = mine[rows] if name == "F" else mine
        np.testing.assert_allclose(mine, getattr(ref, name), rtol=1e-9, atol=atol)
    np.testing.assert_allclose(np.asarray(out["G"])[:, rows], ref.G, atol=1e-12)
    assert np.all(np.asarray(out["J"])[~rows] == 0.0)
    np.testing.assert_allclose(float(out["cond"]), np.linalg.norm(ref.H, 1)
                               * np.linalg.norm(np.linalg.inv(ref.H), 1), rtol=1e-6)
    # one contact left: rank lost, M zero, D the contact motion itself
    one = np.zeros(k)
    one[int(np.nonzero(touching)[0][0])] = 1.0
    lost = f(q=eq.q_rad, frame=geo.frame.reshape(-1), link_point=geo.link_point_m.reshape(-1),
             lever=geo.lever_m.reshape(-1), active=one, sliding=np.zeros(k),
             slip=np.zeros(2 * k), params=params)
    assert not bool(lost["full_rank"]) and np.all(np.asarray(lost["M"]) == 0.0)
    assert np.isfinite(float(lost["cond"])) and float(lost["cond"]) > 1e8


def _vec(value) -> np.ndarray:
    """A CasADi column as a flat numpy array (numpy functions on a DM misbehave)."""
    return np.asarray(value, dtype=float).ravel()


@pytest.mark.parametrize("shape", ["box", "sphere"])
def test_the_tick_graph_contacts_stage_in_3d_matches_the_model(shape: str) -> None:
    """contact_geometry.spatial_contacts_function on the Baxter arms around the box / a sphere in
    random configurations near the grasp: its symbolic chain and quaternion against
    Pinocchio's kinematics and rotation feeding primitives.py (which evaluates the same
    closed forms, wamqp.model.symbolic), and its penetrations against coal's distances
    (an independent geometry)."""
    from wamqp.config import data_dir, load_config
    from wamqp.model.contact_geometry import spatial_contacts_function
    from wamqp.model.primitives import CoalGeometry, capsule_primitive_geometry, tangent_axis
    from wamqp.model.robot import load_robot
    from wamqp.parameters import parameter_layout

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    robot = load_robot(cfg, spatial=True)
    prim = (Primitive("box", half_extents_m=(0.15, 0.2, 0.15)) if shape == "box"
            else Primitive("sphere", radius_m=0.2))
    f = spatial_contacts_function(robot, prim)
    k, n = robot.n_capsules, robot.n_joints
    params = np.zeros(parameter_layout(n, 3).size)
    params[parameter_layout(n, 3).slices["hysteresis"]] = 5e-4
    rng = np.random.default_rng(9)
    touching = 0
    for _ in range(10):
        q = np.asarray(cfg.grasp.q_init_rad) + rng.normal(0.0, 0.05, n)
        quat = rng.normal(size=4) * np.array([0.05, 0.05, 0.05, 1.0])
        quat /= np.linalg.norm(quat)
        position = np.array([0.55, 0.0, 0.40]) + rng.normal(0.0, 0.01, 3)
        prev_axis = np.zeros((k, 3))
        prev_axis[:, 2] = 1.0
        out = f(q=q, pose=np.concatenate([position, quat]), prev_active=np.zeros(k),
                prev_axis=prev_axis.reshape(-1), params=params)
        kin = robot.kinematics(q)
        R = quaternion_to_rotation(quat)
        ref = capsule_primitive_geometry(kin.seg_a_m, kin.seg_b_m, robot.radius_m, prim,
                                         position, R, previous_axis=np.full(k, 2))
        np.testing.assert_allclose(_vec(out["penetration"]), ref.penetration_m, atol=1e-12)
        lengths = np.linalg.norm(kin.seg_b_m - kin.seg_a_m, axis=1)
        coal_geo = CoalGeometry(prim, robot.radius_m, lengths)(kin.seg_a_m, kin.seg_b_m,
                                                                position, R)
        outside = ref.penetration_m < robot.radius_m
        np.testing.assert_allclose(_vec(out["penetration"])[outside],
                                   coal_geo.penetration_m[outside], atol=1e-8)
        # frames where the capsule's axis is outside the object (deeper, the normal is
        # the medial axis' and floating-point ties pick it)
        ok = ref.penetration_m < robot.radius_m
        np.testing.assert_allclose(_vec(out["frame"]).reshape(k, 3, 3)[ok], ref.frame[ok],
                                   atol=1e-9)
        np.testing.assert_allclose(_vec(out["link_point"]).reshape(k, 3)[ok],
                                   ref.link_point_m[ok], atol=1e-9)
        np.testing.assert_allclose(_vec(out["lever"]).reshape(k, 3)[ok], ref.lever_m[ok],
                                   atol=1e-9)
        axis = np.argmax(_vec(out["axis"]).reshape(k, 3), axis=1)
        np.testing.assert_array_equal(axis[ok], tangent_axis(ref.normal, np.full(k, 2))[ok])
        np.testing.assert_array_equal(_vec(out["active"]), ref.penetration_m > 0)
        touching += int(np.count_nonzero((ref.penetration_m > 0) & ok))
    assert touching >= 8  # penetrating contacts compared, over the ten draws


def test_the_tick_graph_qp_rows_in_3d_are_the_friction_pyramid() -> None:
    """qp_rows.contact_rows configured in 3-D: the window, one barrier row per pyramid
    facet (friction_pyramid's rows), three deformation rows — the planar stage's rows
    are the same function with the two-row cone and two deformation rows."""
    import casadi as ca

    from wamqp.control.qp_rows import contact_rows, friction_facets

    n, m, mu_s, dt, beta = 5, 8, 0.56, 0.002, 0.1
    facets = friction_facets(3, m)
    rows = 2 + m + 3
    C = ca.SX.zeros(rows, n + 1)
    lo, up = [ca.SX(-1e20)] * rows, [ca.SX(1e20)] * rows
    f, F, D = ca.SX.sym("f", 3), ca.SX.sym("F", 3, n), ca.SX.sym("D", 3, n)
    count = contact_rows(C, lo, up, 0, n, n, ca.SX(1.0), ca.SX(1.0), f, F, D, facets, dt=dt,
                         beta=beta, mu_s=mu_s, vc=0.05, force_min=1.0, force_max=30.0)
    assert count == rows
    fun = ca.Function("rows", [f, F, D], [C, ca.vertcat(*lo), ca.vertcat(*up)])
    rng = np.random.default_rng(11)
    fv, Fv, Dv = np.array([12.0, 2.0, -1.5]), rng.normal(size=(3, n)), rng.normal(size=(3, n))
    Cv, lov, upv = (np.asarray(x) for x in fun(fv, Fv, Dv))
    np.testing.assert_allclose(lov[2 + m:, 0], -0.05)  # deformation rates within ±v_c
    A = friction_pyramid(m, mu_s)
    np.testing.assert_allclose(Cv[2:2 + m, :n], dt * (A @ Fv), atol=1e-12)
    np.testing.assert_allclose(Cv[2:2 + m, n], -1.0)
    np.testing.assert_allclose(upv[2:2 + m, 0], -beta * (A @ fv), atol=1e-12)
    np.testing.assert_allclose(Cv[2 + m:, :n], Dv)
    np.testing.assert_allclose(Cv[0, :n], dt * Fv[0])
    assert len(friction_facets(2)) == 2


def test_the_tick_graph_pose_error_lyapunov_and_integration_in_3d() -> None:
    """field.graph.lyapunov_function(n, 3) and integrate_pose_expression against the numpy
    spatial pose error and pose integration; the field's velocity with 6 twist rows."""
    import casadi as ca
    import pinocchio as pin

    from wamqp.field.graph import field_velocity_function, lyapunov_function
    from wamqp.model.pose import integrate_pose_expression

    rng = np.random.default_rng(12)
    n = 5
    rot = pin.exp3(rng.normal(size=3) * 0.5)
    quat = pin.Quaternion(rot).coeffs()  # (x, y, z, w)
    pose = np.concatenate([rng.normal(size=3), quat])
    twist = rng.normal(size=6) * 0.1
    pose_sym, inc = ca.SX.sym("pose", 7), ca.SX.sym("inc", 6)
    integ = ca.Function("i", [pose_sym, inc], [integrate_pose_expression(pose_sym, inc)])
    moved = np.asarray(integ(pose, twist)).ravel()
    p_ref, R_ref = integrate_pose(pose[:3], rot, twist)
    np.testing.assert_allclose(moved[:3], p_ref, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_rotation(moved[3:]), R_ref, atol=1e-12)
    # V and a at a goal 0.3 rad and a few cm away
    turn = pin.exp3(np.array([0.1, -0.2, 0.2]))
    goal = np.concatenate([pose[:3] + 0.03, pin.Quaternion(turn @ rot).coeffs()])
    q, qg, wq, pd = rng.normal(size=n), rng.normal(size=n), np.ones(n), np.diag(pose_weight(0.3))
    M = rng.normal(size=(6, n))
    out = lyapunov_function(n, 3)(q=q, pose=pose, q_goal=qg, pose_goal=goal, has_q=1.0,
                                  has_o=1.0, wq=wq, p=pd, M=M)
    e_o = pose_error(pose[:3], rot, goal[:3], quaternion_to_rotation(goal[3:]))
    np.testing.assert_allclose(np.asarray(out["e_o"]).ravel(), e_o, atol=1e-9)
    V = 0.5 * ((q - qg) @ (q - qg) + e_o @ (pd * e_o))
    np.testing.assert_allclose(float(out["V"]), V, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(out["a"]).ravel(), (q - qg) + M.T @ (pd * e_o),
                               atol=1e-9)
    fv = field_velocity_function(n, 6)(a=np.asarray(out["a"]), V=V, M=M, W=np.eye(n),
                                       gain=1.5, decay=0.5, rho_low=0.6, rho_high=0.9,
                                       pinv_damping=1e-6, correction_cap=3.0)
    u = np.asarray(fv["u"]).ravel()
    assert np.all(np.isfinite(u)) and float(np.asarray(out["a"]).ravel() @ u) < 0.0
