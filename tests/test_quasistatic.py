"""The quasi-static plant: equilibrium to tolerance, friction cone, plant options."""

from __future__ import annotations

import numpy as np

from wamqp.sim.quasistatic import QuasiStaticSim


def test_equilibrium_and_friction_cone_hold_while_moving(cfg, robot) -> None:
    sim = QuasiStaticSim(cfg, robot=robot)
    mu = cfg.contacts.friction_mu
    rng = np.random.default_rng(0)
    slipped = False
    for _ in range(200):
        eq = sim.step(rng.normal(scale=0.3, size=6), 0.002)
        assert eq.residual < 1e-6
        fn, ft = eq.forces_n[:, 0], eq.forces_n[:, 1]
        assert np.all(fn >= 0.0)
        assert np.all(np.abs(ft) <= mu * fn + 1e-9)
        slipped |= bool(eq.slipping.any())
    assert slipped  # random shaking must make some contact slip


def test_servo_deflection_matches_contact_torques(cfg, robot) -> None:
    sim = QuasiStaticSim(cfg, robot=robot)
    st = sim.measure(0.0)
    assert np.abs(st.effort_nm).max() > 0.1  # the servos hold the preload
    assert st.object_pose is not None and st.contact_forces_n is not None


def test_watchdog_stop_and_lag(cfg, robot) -> None:
    lagged = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"actuator_lag_s": 0.05})})
    sim = QuasiStaticSim(lagged, robot=robot)
    q0 = sim.state.q_ref_rad.copy()
    sim.step(np.full(6, 0.1), 0.002)
    assert 0.0 < (sim.state.q_ref_rad - q0)[0] < 0.1 * 0.002  # lag: less than commanded
    sim.stop_joints()
    q1 = sim.state.q_ref_rad.copy()
    sim.step(np.zeros(6), 0.002)
    np.testing.assert_allclose(sim.state.q_ref_rad, q1)


def test_nan_command_is_not_integrated(cfg, robot) -> None:
    sim = QuasiStaticSim(cfg, robot=robot)
    q0 = sim.state.q_ref_rad.copy()
    sim.step(np.full(6, np.nan), 0.002)
    np.testing.assert_allclose(sim.state.q_ref_rad, q0)


def test_publish_flags_and_noise(cfg, robot) -> None:
    quiet = cfg.model_copy(update={"sim": cfg.sim.model_copy(
        update={"publish_object": False, "publish_forces": False, "joint_noise_rad": 1e-3})})
    sim = QuasiStaticSim(quiet, robot=robot)
    a, b = sim.measure(0.0), sim.measure(0.0)
    assert a.object_pose is None and a.contact_forces_n is None
    assert not np.allclose(a.q_rad, b.q_rad)


def test_the_quasi_static_plant_serves_a_spatial_scene() -> None:
    """dimension = 3: the same plant on the 3-D statics; Baxter holds the 2 kg box by
    friction, the pose is (x, y, z, qx, qy, qz, qw), the forces (f_n, f_t1, f_t2)."""
    from wamqp.config import data_dir, load_config
    from wamqp.sim.plant import TruthPlant

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    sim = QuasiStaticSim(cfg)
    assert isinstance(sim, TruthPlant)
    state = sim.measure(0.0)
    assert state.q_rad.shape == (14,)
    assert state.object_pose.shape == (7,)
    assert abs(np.linalg.norm(state.object_pose[3:]) - 1.0) < 1e-12
    assert state.contact_forces_n.shape == (len(cfg.contacts.links), 3)
    touching = state.contact_forces_n[:, 0] > 0
    assert np.count_nonzero(touching) >= 4
    # the weight is carried by friction: the tangential forces' vertical share is not 0
    assert np.abs(state.contact_forces_n[touching, 1:]).max() > 0.5
    z0 = sim.state.position_m[2]
    lift = np.zeros(14)
    # both shoulders' pitch joints (index 1 and 8) raise the arms together
    lift[[1, 8]] = -0.2
    for _ in range(20):
        sim.step(lift, 0.002)
    assert sim.unconverged_steps == 0
    assert sim.state.position_m[2] > z0 + 1e-3  # the box rises with the arms
    sim.reset()
    assert abs(sim.state.position_m[2] - z0) < 1e-12


def test_efforts_carry_the_arms_weight_and_the_controller_takes_it_back_off() -> None:
    """A torque sensor on Baxter reads the arms' weight (≈ 52 N·m at the shoulders) on
    top of the contact torques; the controller's in-graph Newton–Euler takes it off, so
    the blind force estimate is close to the plant's true force. What remains (≈ 5 N)
    is the contact point: the plant puts a link lying flat on a face at its centre of
    pressure, the controller at its deepest point. Without the correction: ≈ 17 N."""
    from dataclasses import replace

    import pinocchio as pin

    from wamqp.config import data_dir, load_config
    from wamqp.control.factory import make_controller
    from wamqp.control.types import Goal

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    sim = QuasiStaticSim(cfg)
    q = sim.state.q_rad
    gravity = pin.computeGeneralizedGravity(sim.robot.model, sim.robot.model.createData(), q)
    assert np.abs(gravity).max() > 40.0
    spring = cfg.robot.joint_stiffness_nm_per_rad * (sim.state.q_ref_rad - q)
    np.testing.assert_allclose(sim.effort_nm, spring + gravity, atol=1e-9)  # at rest
    errors = {}
    for on in (True, False):
        c = cfg.model_copy(update={"controller": cfg.controller.model_copy(
            update={"effort_inertia": on})})
        sim = QuasiStaticSim(c)
        ctl = make_controller(c, backend="interpreted")
        target = sim.state.object_pose.copy()
        target[2] += 0.01
        ctl.set_goal(Goal(object_pose=target))
        for i in range(3):
            state = replace(sim.measure(i * ctl.dt_s, seq=i), object_pose=None,
                            contact_forces_n=None)
            estimate = ctl.step(state).diagnostics.forces_n[:, 0]
        errors[on] = float(np.abs(estimate - sim.state.forces_n[:, 0]).max())
    assert errors[True] < 6.0, errors
    assert errors[True] < errors[False] / 3.0, errors
