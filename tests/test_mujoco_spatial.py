"""MuJoCo plant on the spatial scene (Baxter hugging a 2 kg box, issue 11): the generated
scene against the controller's robot model, the grasp holding the box under gravity,
forces in the controller's contact frames checked against independent statics, efforts,
and a sensed closed-loop lift.

Measured on the shipped scene (docs/mujoco.md, "Spatial scenes"): settled preloads
25.2 N (upper arms) and 22.7 N (forearms), the box 0.02 mm (stock) / 0.63 mm (skin)
below ``pose_init``, creeping ≈ 0.05 mm in 1 s of holding.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wamqp.config import SceneConfig, data_dir, load_config
from wamqp.exceptions import ModelError
from wamqp.model.primitives import CoalGeometry, object_inertia, primitive_from_config
from wamqp.model.robot import load_robot
from wamqp.model.spatial_maps import quaternion_to_rotation
from wamqp.sim.plant import TruthPlant

# MuJoCo is an extra (``wamqp[mujoco]``): without it this file is skipped, nothing else
mujoco = pytest.importorskip("mujoco")
from wamqp.sim.mujoco_plant import MujocoPlant  # noqa: E402  (imports mujoco)

SCENE = data_dir() / "spatial" / "baxter_box.toml"
DT = 0.002  # controller tick [s]
#: The shipped grasp's touching links (each arm's forearm and wrist, docs/scenes.md).
HUG = ["left_upper_forearm_visual", "left_wrist", "right_upper_forearm_visual", "right_wrist"]


@pytest.fixture(scope="module")
def cfg() -> SceneConfig:
    return load_config(SCENE)


@pytest.fixture(scope="module")
def plant(cfg: SceneConfig) -> MujocoPlant:
    return MujocoPlant(cfg)


def _weight(cfg: SceneConfig) -> np.ndarray:
    return cfg.object.mass_kg * np.asarray(cfg.object.gravity_m_s2)


def _hold(plant: MujocoPlant, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        plant.step(np.zeros(plant.n_joints), DT)


# ---------------------------------------------------------------------- the scene


def test_scene_is_the_reduced_model_with_capsules_and_a_free_box(cfg, plant) -> None:
    m = plant.model
    robot = load_robot(cfg, spatial=True)  # the controller's model, built independently
    assert plant.n_joints == 14 and m.nu == 14
    assert plant.joint_names == robot.joint_names
    for name in cfg.robot.locked_joints:  # locked: not in the scene at all
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) == -1
    for i, name in enumerate(plant.joint_names):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE
        assert m.actuator_trnid[i, 0] == jid
        np.testing.assert_allclose(m.jnt_range[jid], [robot.q_min_rad[i], robot.q_max_rad[i]])
        assert m.body_gravcomp[m.jnt_bodyid[jid]] == 1.0  # the servos carry the arm
    np.testing.assert_allclose(plant.torque_limits_nm, robot.effort_max_nm)
    np.testing.assert_allclose(m.opt.gravity, cfg.object.gravity_m_s2)
    assert m.nmesh == 0  # collision primitives only
    # the object: a box of the configured size, mass and inertia on 3 slides + a ball
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    assert m.body_mass[body] == pytest.approx(cfg.object.mass_kg)
    np.testing.assert_allclose(m.body_inertia[body], object_inertia(cfg.object))
    kinds = [m.jnt_type[j] for j in range(m.njnt) if m.jnt_bodyid[j] == body]
    assert kinds == [mujoco.mjtJoint.mjJNT_SLIDE] * 3 + [mujoco.mjtJoint.mjJNT_BALL]
    assert m.njnt == 14 + 4
    box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "object_box")
    assert m.geom_type[box] == mujoco.mjtGeom.mjGEOM_BOX
    np.testing.assert_allclose(m.geom_size[box], 0.5 * np.asarray(cfg.object.size_m))
    # only the candidate capsules, each in one pair with the box; nothing else collides
    capsules = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]
    assert len(capsules) == len(cfg.contacts.links) == m.npair
    assert set(m.pair_geom2) == {box}
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


def test_capsules_match_the_controllers_segments_and_radii(cfg, plant) -> None:
    robot = load_robot(cfg, spatial=True)
    m = plant.model
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    geoms = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, plant.scene.link_geoms[n][0])
             for n in robot.link_names]
    for _ in range(5):
        q = rng.uniform(robot.q_min_rad, robot.q_max_rad)
        d.qpos[plant._qadr] = q
        mujoco.mj_kinematics(m, d)
        kin = robot.kinematics(q)
        for i, g in enumerate(geoms):
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
            half = m.geom_size[g, 1]
            ends = sorted([d.geom_xpos[g] - half * axis, d.geom_xpos[g] + half * axis],
                          key=lambda e: float(np.linalg.norm(e - kin.seg_a_m[i])))
            np.testing.assert_allclose(ends[0], kin.seg_a_m[i], atol=1e-9)
            np.testing.assert_allclose(ends[1], kin.seg_b_m[i], atol=1e-9)
            assert m.geom_size[g, 0] == pytest.approx(robot.radius_m[i])


# ---------------------------------------------------------------------- the grasp


@pytest.mark.parametrize("skin", [False, True], ids=["stock", "skin"])
def test_the_grasp_holds_the_box_under_gravity(cfg, skin: bool) -> None:
    plant = MujocoPlant(cfg, tangential_skin=skin)
    assert isinstance(plant, TruthPlant)
    pose0 = plant.object_pose
    # settled close to pose_init (it sags only as far as the friction lets it)
    assert np.linalg.norm(pose0[:3] - np.asarray(cfg.object.pose_init[:3])) < 0.003
    _hold(plant, 1.0)
    pose = plant.object_pose
    assert abs(pose[2] - pose0[2]) < 0.001  # measured: 0.044 mm (stock), 0.052 mm (skin)
    assert np.linalg.norm(pose[:3] - pose0[:3]) < 0.001
    assert abs(abs(pose[3:] @ pose0[3:]) - 1.0) < 1e-6  # no rotation to speak of
    f = plant.contact_forces()
    touching = [plant.link_names[i] for i in np.nonzero(f[:, 0] > 0)[0]]
    assert touching == HUG
    fn = f[f[:, 0] > 0, 0]
    assert np.all((fn > cfg.grasp.force_min_n) & (fn < cfg.grasp.force_max_n))
    plant.reset()
    np.testing.assert_allclose(plant.object_pose, pose0, atol=1e-12)
    assert plant.time_s == 0.0


def test_forces_are_per_link_in_the_controllers_frames_and_carry_the_weight(cfg, plant) -> None:
    plant.reset()
    state = plant.measure(0.0)
    assert state.q_rad.shape == state.dq_rad_s.shape == state.effort_nm.shape == (14,)
    assert state.object_pose.shape == (7,)
    assert abs(np.linalg.norm(state.object_pose[3:]) - 1.0) < 1e-12
    f = state.contact_forces_n
    assert f.shape == (len(cfg.contacts.links), 3)
    idx = [cfg.contacts.links.index(n) for n in HUG]
    fn = f[idx, 0]  # measured at this grasp: 15.4, 38.0, 9.7, 16.3 N
    assert np.all((fn > cfg.grasp.force_min_n) & (fn < cfg.grasp.force_max_n))
    others = [i for i in range(len(cfg.contacts.links)) if i not in idx]
    np.testing.assert_array_equal(f[others], 0.0)
    # Independent frames: coal's GJK/EPA on Pinocchio's kinematics (the plant uses the
    # closed form); back to world forces, they balance the weight — so the normal is
    # link → object, f_n compressive, and (t1, t2) the basis the numbers are in.
    robot = load_robot(cfg, spatial=True)
    kin = robot.kinematics(plant.q)
    pose = plant.object_pose
    geo = CoalGeometry(primitive_from_config(cfg.object), robot.radius_m,
                       np.linalg.norm(kin.seg_b_m - kin.seg_a_m, axis=1))(
        kin.seg_a_m, kin.seg_b_m, pose[:3], quaternion_to_rotation(pose[3:]))
    world = np.einsum("kab,ka->kb", geo.frame, f)
    np.testing.assert_allclose(world.sum(axis=0), -_weight(cfg), atol=0.02)  # at rest
    # the friction carries the weight: the tangents' vertical share is most of it
    assert abs(world[:, 2].sum()) > 0.9 * abs(_weight(cfg)[2])
    # and per link the same force MuJoCo reports, its normal along MuJoCo's own
    by_link = np.zeros((len(cfg.contacts.links), 3))
    for link, _, normal, force in plant.contacts():
        by_link[link] += force
        assert normal @ geo.normal[link] > np.cos(np.radians(2.0))
    np.testing.assert_allclose(world, by_link, atol=1e-6)
    # MuJoCo's constraint force on the object's slides is the same total
    np.testing.assert_allclose(plant.data.qfrc_constraint[plant._obj_vadr[:3]],
                               by_link.sum(axis=0), atol=1e-6)


def test_object_quaternion_is_converted_to_the_wire_order(cfg) -> None:
    plant = MujocoPlant(cfg.model_copy(update={"mujoco": cfg.mujoco.model_copy(
        update={"settle_s": 0.0})}))
    a = 0.3
    plant.data.qpos[plant._obj_qadr[3:]] = [np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)]  # w x y z
    np.testing.assert_allclose(plant.object_pose[3:], [0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])
    plant._set_object_pose(np.array([0.1, 0.2, 0.3, 0.0, np.sin(a / 2), 0.0, np.cos(a / 2)]))
    np.testing.assert_allclose(plant.data.qpos[plant._obj_qadr],
                               [0.1, 0.2, 0.3, np.cos(a / 2), 0.0, np.sin(a / 2), 0.0])


def test_efforts_are_gravity_plus_contact_torques(cfg, plant) -> None:
    """At rest the published effort is ``g(q) + Σ J_kᵀ F_k`` (Pinocchio's gravity torque
    of the reduced model and the contact Jacobians at MuJoCo's contact points): what the
    controller's effort-based force estimate (``wamqp.model.effort``) assumes."""
    plant.reset()
    _hold(plant, 0.2)
    robot = load_robot(cfg, spatial=True)
    q = plant.q
    kin = robot.kinematics(q)
    tau = pin.computeGeneralizedGravity(robot.model, robot.model.createData(), q).copy()
    for link, point, _, force in plant.contacts():
        tau += kin.point_jacobian(np.array([link]), point[None, :])[0].T @ force
    np.testing.assert_allclose(plant.effort_nm, tau, atol=0.05)
    assert np.abs(plant.effort_nm).max() > 10.0  # not trivially zero


def test_contact_frames_are_spatial_only() -> None:
    from wamqp.config import default_config_path

    planar = MujocoPlant(load_config(default_config_path()))
    with pytest.raises(ModelError):
        planar.contact_frames()


# ---------------------------------------------------------------------- the loop


def test_a_sensed_lift_rises_with_forces_in_the_window(cfg) -> None:
    """make_controller(cfg) driving the plant (skin on) to a 2 cm lift within 1 s, the
    loop driven directly (controller.step / plant.step)."""
    from wamqp.control.factory import make_controller
    from wamqp.control.types import Goal, TickStatus

    plant = MujocoPlant(cfg, tangential_skin=True)
    ctl = make_controller(cfg)
    start = plant.object_pose
    target = start.copy()
    target[2] += 0.02
    ctl.set_goal(Goal(object_pose=target, tolerance_pos_m=0.003))
    lo, hi = cfg.grasp.force_min_n, cfg.grasp.force_max_n
    V = []
    for i in range(round(1.0 / ctl.dt_s)):
        cmd = ctl.step(plant.measure(i * ctl.dt_s, seq=i))
        if cmd.diagnostics.status == TickStatus.AT_GOAL:
            break
        assert cmd.diagnostics.status == TickStatus.OK, cmd.diagnostics.reason
        V.append(cmd.diagnostics.lyapunov)
        f = plant.contact_forces()
        assert [plant.link_names[j] for j in np.nonzero(f[:, 0] > 0)[0]] == HUG
        assert np.all((f[f[:, 0] > 0, 0] > lo) & (f[f[:, 0] > 0, 0] < hi))
        plant.step(cmd.dq_rad_s, ctl.dt_s)
    else:
        pytest.fail("the 2 cm lift did not reach its goal within 1 s")
    pose = plant.object_pose
    assert np.linalg.norm(pose[:3] - target[:3]) < 0.003  # risen, never dropped
    assert V[-1] < 0.5 * V[0]


def test_a_stock_move_through_a_sliding_contact_never_fails_the_solve(cfg) -> None:
    """Stock MuJoCo friction (no skin): moving the box 5 cm sideways, a contact reaches
    the friction limit within the first ticks and the controller classifies it sliding
    (at the earlier upper-arm grasp a 3 cm lift did after ≈ 0.18 s; at the forearm +
    wrist grasp the lift sticks throughout). That tick's squeeze form used to be NaN in
    the generated C (a singular ``K_s``, tests/test_squeeze_form.py): the tick held with
    ``solver_failure``. Every tick must solve."""
    from wamqp.control.factory import make_controller
    from wamqp.control.types import Goal, TickStatus

    plant = MujocoPlant(cfg)
    ctl = make_controller(cfg)
    target = plant.object_pose.copy()
    target[1] += 0.05
    ctl.set_goal(Goal(object_pose=target, tolerance_pos_m=0.003))
    sliding_seen = 0
    for i in range(200):
        cmd = ctl.step(plant.measure(i * ctl.dt_s, seq=i))
        assert cmd.diagnostics.status not in (TickStatus.SOLVER_FAILURE,
                                              TickStatus.BAD_INPUT), (i, cmd.diagnostics.reason)
        assert np.all(np.isfinite(cmd.dq_rad_s))
        sliding_seen += bool(np.any(ctl._report[ctl._report_slices.sliding] > 0.5))
        plant.step(cmd.dq_rad_s, ctl.dt_s)
    assert sliding_seen > 0  # the case this test is about did happen


def test_the_mujoco_bridge_factory_builds_and_steps_the_spatial_plant(cfg) -> None:
    from wamqp.service.mujoco_bridge import plant_factory

    plant = plant_factory(tangential_skin=True)(cfg)
    z0 = plant.object_pose[2]
    plant.step(np.zeros(14), DT)
    assert plant.time_s == pytest.approx(DT)
    assert abs(plant.object_pose[2] - z0) < 1e-4


def test_the_skin_springs_balance_the_contact_force_along_and_about_the_axis(cfg) -> None:
    """With ``tangential_skin`` each capsule's skin slides along its axis on ``k_t`` and
    twists about it on ``k_t r²``: at rest the springs carry the contact force's axial
    component and its moment about the axis — the tangential compliance ``1/k_t`` in
    both tangent directions."""
    plant = MujocoPlant(cfg, tangential_skin=True)
    m, d = plant.model, plant.data
    k_t = cfg.contacts.tangential_stiffness_n_per_m * cfg.sim.stiffness_scale
    robot = load_robot(cfg, spatial=True)
    kin = robot.kinematics(plant.q)
    loaded = 0
    for i, link in enumerate(plant.link_names):
        gname = plant.scene.link_geoms[link][0]
        slide = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{gname}_skin_slide")
        twist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{gname}_skin_twist")
        assert m.jnt_stiffness[slide] == pytest.approx(k_t)
        assert m.jnt_stiffness[twist] == pytest.approx(k_t * robot.radius_m[i] ** 2)
        a, b = kin.seg_a_m[i], kin.seg_b_m[i]
        u = (b - a) / np.linalg.norm(b - a)
        axial, moment = 0.0, 0.0
        for li, point, _, force in plant.contacts():  # force of the link on the object
            if li == i:
                axial += float(-force @ u)
                moment += float(np.cross(point - a, -force) @ u)
        s = d.qpos[m.jnt_qposadr[slide]]
        phi = d.qpos[m.jnt_qposadr[twist]]
        # the skin's own axis in the world, as MuJoCo has it (sign of the joint axes)
        u_mj = d.xaxis[slide]
        sign = float(np.sign(u_mj @ u))
        assert sign * k_t * s == pytest.approx(axial, abs=0.02)
        assert sign * k_t * robot.radius_m[i] ** 2 * phi == pytest.approx(moment, abs=0.002)
        loaded += abs(moment) > 0.05
    assert loaded >= 2  # the weight twists the skins: the test is not of zeros


@pytest.mark.parametrize(("shape", "extra", "gtype", "size"), [
    ("sphere", {"radius_m": 0.15}, "mjGEOM_SPHERE", [0.15]),
    ("cylinder", {"radius_m": 0.12, "length_m": 0.40}, "mjGEOM_CYLINDER", [0.12, 0.20]),
])
def test_sphere_and_cylinder_objects_are_generated_from_the_config(shape, extra, gtype,
                                                                   size) -> None:
    import tomllib

    from wamqp.config import MujocoConfig, parse_config
    from wamqp.sim.mujoco_scene import build_model

    data = tomllib.loads(SCENE.read_text())
    data["object"] = {k: v for k, v in data["object"].items() if k != "size_m"}
    data["object"].update(shape=shape, mass_kg=1.5, **extra)
    cfg = parse_config(data, base_dir=SCENE.parent, check_grasp=False)
    n = 14
    m, scene = build_model(cfg, MujocoConfig(), kp=np.full(n, 800.0), kd=np.full(n, 5.0),
                           torque_limits=np.full(n, 50.0))
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, scene.object_geom)
    assert m.geom_type[g] == getattr(mujoco.mjtGeom, gtype)
    np.testing.assert_allclose(m.geom_size[g, :len(size)], size)
    body = m.geom_bodyid[g]
    assert m.body_mass[body] == pytest.approx(1.5)
    np.testing.assert_allclose(m.body_inertia[body], object_inertia(cfg.object))
