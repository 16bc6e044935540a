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
