"""MuJoCo plant: generated scene vs URDF, servo behaviour, wire-convention forces, jamming.

Preloads the force checks hold at: the settled initial grasp (≈ 2–3.5 N per contact) and,
for the squeeze, up to ≈ 85 N.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from wamqp.config import (
    SceneConfig,
    default_config_path,
    load_config,
    parse_config,
    with_section_keys,
)
from wamqp.exceptions import ConfigError, ModelError
from wamqp.sim.mujoco_plant import MujocoPlant, rot90
from wamqp.sim.mujoco_scene import MujocoConfig

DT = 0.002  # bridge tick [s]


@pytest.fixture(scope="module")
def cfg() -> SceneConfig:
    return load_config(default_config_path())


@pytest.fixture()
def plant(cfg: SceneConfig) -> MujocoPlant:
    return MujocoPlant(cfg)


def _pin_capsules(cfg: SceneConfig, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World capsule segments of every link at ``q``, from Pinocchio alone."""
    model = pin.buildModelFromUrdf(str(cfg.urdf_path))
    geom = pin.buildGeomFromUrdf(model, str(cfg.urdf_path), pin.GeometryType.COLLISION)
    data, gdata = model.createData(), geom.createData()
    pin.forwardKinematics(model, data, q)
    pin.updateGeometryPlacements(model, data, geom, gdata)
    out = {}
    for obj, M in zip(geom.geometryObjects, gdata.oMg, strict=True):
        h = obj.geometry.halfLength
        out[model.frames[obj.parentFrame].name] = (
            M.act(np.array([0.0, 0.0, -h])),
            M.act(np.array([0.0, 0.0, h])),
        )
    return out


def _mj_capsules(plant: MujocoPlant, q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World capsule segments from MuJoCo after setting the joints by name."""
    m, d = plant.model, plant.data
    for name, qi in zip(plant.joint_names, q, strict=True):
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = qi
    mujoco.mj_kinematics(m, d)
    out = {}
    for g in range(m.ngeom):
        if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            continue
        link = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
        h = m.geom_size[g, 1]
        out[link] = (d.geom_xpos[g] - h * axis, d.geom_xpos[g] + h * axis)
    return out


def _segments_equal(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> bool:
    same = np.allclose(a[0], b[0], atol=1e-9) and np.allclose(a[1], b[1], atol=1e-9)
    flipped = np.allclose(a[0], b[1], atol=1e-9) and np.allclose(a[1], b[0], atol=1e-9)
    return same or flipped


def _grasp_wrench(cfg: SceneConfig, q: np.ndarray, pose: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``w = Σ G_i f_i`` with the contact frames built from Pinocchio's capsules.

    For the disc ``n_i = (p_o − c_i)/‖p_o − c_i‖`` (``c_i`` the closest point of the
    segment to the centre), ``t_i = rot90(n_i)``, lever ``r_i = −R n_i``.
    """
    R = cfg.object.radius_m
    po = pose[:2]
    w = np.zeros(3)
    for link, (a3, b3) in _pin_capsules(cfg, q).items():
        if link not in cfg.contacts.links:
            continue
        fn, ft = f[cfg.contacts.links.index(link)]
        a, b = a3[:2], b3[:2]
        s = np.clip((po - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
        c = a + s * (b - a)
        n = (po - c) / np.linalg.norm(po - c)
        force = fn * n + ft * rot90(n)
        r = -R * n
        w += np.array([force[0], force[1], r[0] * force[1] - r[1] * force[0]])
    return w


# ---------------------------------------------------------------------- the scene


def test_scene_matches_urdf_joints_limits_and_links(cfg: SceneConfig, plant: MujocoPlant) -> None:
    model = pin.buildModelFromUrdf(str(cfg.urdf_path))
    assert plant.joint_names == list(model.names)[1:]
    assert plant.n_joints == model.nq
    assert plant.link_names == list(cfg.contacts.links)
    m = plant.model
    for i, name in enumerate(plant.joint_names):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE
        assert m.jnt_qposadr[jid] == i  # MuJoCo's qpos order is Pinocchio's
        np.testing.assert_allclose(m.jnt_range[jid], [model.lowerPositionLimit[i],
                                                      model.upperPositionLimit[i]])
    np.testing.assert_allclose(plant.torque_limits_nm, [40, 30, 20, 40, 30, 20])
    np.testing.assert_allclose(m.opt.gravity, 0.0)
    rng = np.random.default_rng(1)
    for q in [np.zeros(6), np.asarray(cfg.grasp.q_init_rad), *rng.uniform(-3, 3, (4, 6))]:
        pin_caps, mj_caps = _pin_capsules(cfg, q), _mj_capsules(plant, q)
        assert set(pin_caps) == set(mj_caps)
        for link, seg in pin_caps.items():
            assert _segments_equal(seg, mj_caps[link]), (link, q)
    for g in range(m.ngeom):  # same radius, and only explicit pairs make contacts
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE:
            assert m.geom_size[g, 0] == pytest.approx(0.02)
    assert m.npair == len(cfg.contacts.links)
    np.testing.assert_allclose(m.pair_friction[:, :2], cfg.contacts.friction_mu)


def test_joint_order_follows_pinocchio_not_the_file(tmp_path: Path) -> None:
    """Rename arm a → z: Pinocchio reorders (b first), the plant must follow it."""
    urdf = Path(default_config_path()).parent / "default.urdf"
    (tmp_path / "z.urdf").write_text(urdf.read_text().replace('"a_', '"z_'))
    data = tomllib.loads(default_config_path().read_text())
    data["robot"]["urdf"] = "z.urdf"
    data["contacts"]["links"] = [n.replace("a_", "z_") for n in data["contacts"]["links"]]
    # q_init_rad is in the file's order, not the reordered one: kinematics only, no grasp
    cfg_z = parse_config(data, base_dir=tmp_path, check_grasp=False)
    model = pin.buildModelFromUrdf(str(cfg_z.urdf_path))
    plant = MujocoPlant(cfg_z, params=MujocoConfig(settle_s=0.0))
    assert plant.joint_names == list(model.names)[1:]
    assert plant.joint_names[0].startswith("b_")  # really reordered vs. the file
    q = np.linspace(-1.0, 1.5, 6)
    pin_caps, mj_caps = _pin_capsules(cfg_z, q), _mj_capsules(plant, q)
    for link, seg in pin_caps.items():
        assert _segments_equal(seg, mj_caps[link]), link
    plant.data.qpos[:6] = 0.0
    plant.data.qpos[plant.model.jnt_qposadr[
        mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_JOINT, "z_joint2")]] = 0.7
    assert plant.measure(0.0).q_rad[plant.joint_names.index("z_joint2")] == 0.7


# ---------------------------------------------------------------------- the grasp


def test_initial_grasp_touches_links_2_and_3_only(cfg: SceneConfig, plant: MujocoPlant) -> None:
    f = plant.measure(0.0).contact_forces_n
    assert f.shape == (6, 2)
    touching = {cfg.contacts.links[i] for i in np.nonzero(f[:, 0] > 0.0)[0]}
    assert touching == {"a_link2", "a_link3", "b_link2", "b_link3"}
    assert np.all(f[[0, 3]] == 0.0)
    assert np.all(f[[1, 2, 4, 5], 0] > 0.5)
    # settled: the object rests near its nominal pose, the arms near q_init
    np.testing.assert_allclose(plant.object_pose, cfg.object.pose_init, atol=2e-3)
    np.testing.assert_allclose(plant.q, cfg.grasp.q_init_rad, atol=3e-3)


def test_measure_equals_mujoco_data(plant: MujocoPlant) -> None:
    plant.step(np.array([0.2, -0.1, 0.05, 0.0, 0.1, -0.2]), 0.05)
    s = plant.measure(1.25, seq=7)
    m, d = plant.model, plant.data
    assert s.stamp_s == 1.25 and s.seq == 7
    for i, name in enumerate(plant.joint_names):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert s.q_rad[i] == d.qpos[m.jnt_qposadr[jid]]  # rad, no noise configured
        assert s.dq_rad_s[i] == d.qvel[m.jnt_dofadr[jid]]  # rad/s
        aid = next(a for a in range(m.nu) if m.actuator_trnid[a, 0] == jid)
        assert s.effort_nm[i] == d.actuator_force[aid]  # N·m, gear 1
        assert d.qfrc_actuator[m.jnt_dofadr[jid]] == pytest.approx(s.effort_nm[i])
    # the effort is the clamped PD torque
    tau = plant.kp * (plant.q_ref - s.q_rad) + plant.kd * (plant._dq_ref - s.dq_rad_s)
    np.testing.assert_allclose(
        s.effort_nm, np.clip(tau, -plant.torque_limits_nm, plant.torque_limits_nm), atol=1e-9
    )
    np.testing.assert_array_equal(s.object_pose, d.qpos[plant._obj_qadr])


def test_force_signs_and_balance_at_rest(cfg: SceneConfig, plant: MujocoPlant) -> None:
    s = plant.measure(0.0)
    f = s.contact_forces_n
    assert np.all(f[:, 0] >= 0.0)
    w = _grasp_wrench(cfg, s.q_rad, s.object_pose, f)
    np.testing.assert_allclose(w, 0.0, atol=2e-2)  # N, N, N·m at ≈ 3 N preload
    # the total force of the links on the object is what MuJoCo applies to its joints
    total = sum(force for _, _, _, force in plant.contacts())
    np.testing.assert_allclose(total[:2], plant.data.qfrc_constraint[plant._obj_vadr][:2],
                               atol=1e-9)
    # the soft contact has the configured normal stiffness: f_n ≈ k_n δ
    for k in range(plant.data.ncon):
        out = np.zeros(6)
        mujoco.mj_contactForce(plant.model, plant.data, k, out)
        delta = -plant.data.contact[k].dist
        assert out[0] / delta == pytest.approx(cfg.contacts.normal_stiffness_n_per_m, rel=0.02)


def test_force_signs_under_an_external_wrench(cfg: SceneConfig) -> None:
    """With ``w_ext`` on the object, the link forces must give ``G f = −w_ext`` — this
    fixes the signs of f_n *and* f_t (friction must carry the torque)."""
    w_ext = np.array([0.5, -1.0, 0.3])
    plant = MujocoPlant(with_section_keys(cfg, "object", wrench_ext=list(w_ext)))
    plant.step(np.zeros(6), 0.2)
    s = plant.measure(0.0)
    assert np.all(s.contact_forces_n[:, 0] >= 0.0)
    assert abs(s.contact_forces_n[:, 1]).max() > 0.2
    w = _grasp_wrench(cfg, s.q_rad, s.object_pose, s.contact_forces_n)
    np.testing.assert_allclose(w, -w_ext, atol=1e-2)


# ---------------------------------------------------------------------- the servos


def test_velocity_command_is_tracked_after_the_ramp(plant: MujocoPlant) -> None:
    j, rate = 2, 0.2  # a_joint3 opening: away from the disc
    cmd = np.zeros(6)
    cmd[j] = rate
    plant.step(cmd, DT)
    assert 0.0 < plant.dq[j] < 0.5 * rate  # ramped, no jump from zero
    plant.step(cmd, 0.15)  # > 5 ramp time constants
    q0 = plant.q
    plant.step(cmd, 0.1)
    rate_seen = (plant.q - q0) / 0.1
    assert rate_seen[j] == pytest.approx(rate, rel=0.03)
    assert plant.dq[j] == pytest.approx(rate, rel=0.03)
    others = np.delete(rate_seen, j)
    assert np.abs(others).max() < 0.1 * rate


def test_command_is_clipped_to_the_urdf_velocity_limit(plant: MujocoPlant) -> None:
    plant.step(np.array([0.0, 0.0, 5.0, 0.0, 0.0, 0.0]), 0.3)
    assert plant.dq[2] == pytest.approx(1.0, rel=0.05)


def test_stop_joints_stops_them(plant: MujocoPlant) -> None:
    plant.step(np.array([0.3, -0.3, 0.3, -0.3, 0.3, -0.3]), 0.15)
    assert np.abs(plant.dq).max() > 0.2
    plant.stop_joints()
    q_ref = plant.q_ref
    plant.step(np.zeros(6), 0.05)
    assert np.abs(plant.dq).max() < 1e-2
    q_stop = plant.q
    plant.step(np.zeros(6), 0.2)
    np.testing.assert_allclose(plant.q, q_stop, atol=2e-3)
    np.testing.assert_allclose(plant.q_ref, q_ref)  # references frozen


def test_bad_commands_hold(plant: MujocoPlant) -> None:
    plant.step(np.full(6, 0.2), 0.1)
    plant.step(np.zeros(5), 0.1)  # wrong size: treated as zero
    plant.step(np.array([0.0, np.nan, 0, 0, 0, 0]), 0.1)  # non-finite: zero
    assert np.all(np.isfinite(plant.q)) and np.abs(plant.dq).max() < 1e-2
    with pytest.raises(ModelError):
        plant.step(np.zeros(6), float("nan"))


# ---------------------------------------------------------------------- measurement


def test_publish_flags_off_give_none(cfg: SceneConfig) -> None:
    plant = MujocoPlant(with_section_keys(cfg, "sim", publish_object=False, publish_forces=False))
    s = plant.measure(0.0)
    assert s.object_pose is None and s.contact_forces_n is None
    assert s.q_rad.shape == s.dq_rad_s.shape == s.effort_nm.shape == (6,)


def test_joint_noise_is_seeded(cfg: SceneConfig) -> None:
    noisy = with_section_keys(cfg, "sim", joint_noise_rad=1e-3)
    a, b = MujocoPlant(noisy, seed=3), MujocoPlant(noisy, seed=3)
    qa = np.array([a.measure(0.0).q_rad for _ in range(200)])
    qb = np.array([b.measure(0.0).q_rad for _ in range(200)])
    np.testing.assert_array_equal(qa, qb)
    assert np.std(qa - a.q, axis=0) == pytest.approx(np.full(6, 1e-3), rel=0.2)


def test_reset_returns_to_the_initial_grasp(cfg: SceneConfig, plant: MujocoPlant) -> None:
    s0 = plant.measure(0.0)
    plant.step(np.full(6, 0.3), 0.2)
    plant.reset()
    s1 = plant.measure(0.0)
    assert plant.time_s == 0.0
    np.testing.assert_allclose(s1.q_rad, s0.q_rad, atol=1e-9)
    np.testing.assert_allclose(s1.contact_forces_n, s0.contact_forces_n, atol=1e-6)


def test_mujoco_config_from_toml(tmp_path: Path) -> None:
    path = tmp_path / "mj.toml"
    path.write_text("[mujoco]\ntimestep_s = 0.001\nimpratio = 20.0\n")
    params = MujocoConfig.from_toml(path)
    assert params.timestep_s == 0.001 and params.impratio == 20.0
    assert params.settle_s == MujocoConfig().settle_s


def test_the_old_mujoco_mass_key_names_where_it_moved() -> None:
    data = tomllib.loads(default_config_path().read_text())
    data["mujoco"]["object_mass_kg"] = 0.5
    with pytest.raises(ConfigError, match=r"moved to object\.mass_kg") as err:
        parse_config(data, default_config_path().parent, check_grasp=False)
    assert err.value.field == "mujoco"


# ---------------------------------------------------------------------- jamming


def test_squeeze_jams(cfg: SceneConfig, plant: MujocoPlant) -> None:
    """All arms close on the disc: the normal forces rise far past the 25 N window while
    the object barely moves — the jamming the project is about."""
    q0 = np.asarray(cfg.grasp.q_init_rad)
    target = q0 + np.array([0.10, -0.10, -0.30, -0.10, 0.10, 0.30])
    x0 = plant.object_pose
    f_max, disp_max = 0.0, 0.0
    for k in range(500):  # 1 s
        s = plant.measure(k * DT)
        f_max = max(f_max, float(s.contact_forces_n[:, 0].max()))
        disp_max = max(disp_max, float(np.linalg.norm(s.object_pose[:2] - x0[:2])))
        plant.step(np.clip(2.0 * (target - s.q_rad), -0.5, 0.5), DT)
    print(f"squeeze: max f_n = {f_max:.1f} N, object displacement = {1e3 * disp_max:.2f} mm")
    assert f_max > 40.0
    assert disp_max < 5e-3
    assert abs(plant.object_pose[2] - x0[2]) < 1e-2


def test_torque_limits_and_anti_windup(plant: MujocoPlant) -> None:
    """Closing hard past the jam saturates joint 3 at its 20 N·m, and the reference never
    leads the joint by more than ``τ_max/k_p`` (no stored runaway reference)."""
    rate = np.array([1.0, -1.0, -3.0, -1.0, 1.0, 3.0]) / 6.0
    saturated = False
    for _ in range(60):
        plant.step(rate, 0.02)
        s = plant.measure(0.0)
        assert np.all(np.abs(s.effort_nm) <= plant.torque_limits_nm + 1e-9)
        assert np.all(np.abs(plant.q_ref - s.q_rad) <= plant.torque_limits_nm / plant.kp + 1e-9)
        saturated |= bool(abs(s.effort_nm[2]) > 0.99 * plant.torque_limits_nm[2])
    assert saturated


def test_explicit_gains_and_limits(cfg: SceneConfig) -> None:
    plant = MujocoPlant(cfg, kp=500.0, torque_limits_nm=[10, 10, 5, 10, 10, 5],
                        timestep_s=1e-3)
    np.testing.assert_allclose(plant.kp, 500.0)
    default = MujocoPlant(cfg)
    np.testing.assert_allclose(plant.kd, default.kd * np.sqrt(500.0 / 2000.0))  # ∝ √k_p
    np.testing.assert_allclose(plant.model.actuator_forcerange[:, 1], [10, 10, 5, 10, 10, 5])
    assert plant.model.opt.timestep == 1e-3
    with pytest.raises(ConfigError):
        MujocoPlant(cfg, kp=[1.0, 2.0])


# ---------------------------------------------------------------------- extras


def test_true_state_ignores_publish_flags_and_noise(cfg: SceneConfig) -> None:
    quiet = with_section_keys(cfg, "sim", publish_object=False, publish_forces=False,
                              joint_noise_rad=1e-3)
    plant = MujocoPlant(quiet)
    q, pose, forces = plant.true_state()
    np.testing.assert_array_equal(q, plant.q)
    np.testing.assert_array_equal(pose, plant.object_pose)
    np.testing.assert_array_equal(forces, plant.contact_forces())
    assert forces.shape == (len(cfg.contacts.links), 2) and forces[:, 0].max() > 1.0
    s = plant.measure(0.0)
    assert s.object_pose is None and s.contact_forces_n is None
    assert np.abs(s.q_rad - q).max() > 0.0  # the measurement is noisy, true_state is not


def test_tangential_skin_gives_a_static_tangential_spring(cfg: SceneConfig) -> None:
    """On skins of stiffness k_t a torque on the held disc turns it by a finite angle,
    ≈ τ / (Σ k_t R²) in series with the servos (4 contacts at ≈ 3 N preload: ≈ 1 mrad
    for 0.3 N·m), then only MuJoCo's friction creep remains (≈ 0.2 mrad/s, as without
    skins; docs/mujoco.md)."""
    tau = 0.3
    plant = MujocoPlant(with_section_keys(cfg, "object", wrench_ext=[0.0, 0.0, tau]),
                        tangential_skin=True)
    # + disc + one skin per candidate link
    assert plant.model.njnt == len(plant.joint_names) + 3 + len(cfg.contacts.links)
    plant.step(np.zeros(6), 1.0)
    th1 = plant.object_pose[2]
    plant.step(np.zeros(6), 1.0)
    th2 = plant.object_pose[2]
    k_rot = 4 * cfg.contacts.tangential_stiffness_n_per_m * cfg.object.radius_m**2
    assert 0.5 * tau / k_rot < th2 < 3.0 * tau / k_rot, th2
    assert abs(th2 - th1) < 0.3e-3  # rad in 1 s: creep only
    assert abs(th2 - th1) < 0.2 * abs(th1)
    # the normal stiffness calibration still holds on the skin bodies
    for k in range(plant.data.ncon):
        out = np.zeros(6)
        mujoco.mj_contactForce(plant.model, plant.data, k, out)
        delta = -plant.data.contact[k].dist
        assert out[0] / delta == pytest.approx(cfg.contacts.normal_stiffness_n_per_m, rel=0.02)
    s = plant.measure(0.0)
    w = _grasp_wrench(cfg, s.q_rad, s.object_pose, s.contact_forces_n)
    np.testing.assert_allclose(w, [0.0, 0.0, -tau], atol=2e-2)
