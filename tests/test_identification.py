"""Online contact-stiffness identification and the disc centre from the contact geometry
(wamqp.model.identification): converging on synthetic data and on the quasi-static plant
whose contacts are stiffer or softer than the configured ones; the centre recovered
from the links on the quasi-static and MuJoCo plants."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config
from wamqp.exceptions import ConfigError
from wamqp.model.identification import (
    StiffnessIdentifier,
    disc_centre_from_links,
    penetrations_m,
)
from wamqp.model.robot import load_robot
from wamqp.scenarios import squeeze_goal
from wamqp.sim.quasistatic import QuasiStaticSim

CFG = load_config(default_config_path())
K0 = CFG.contacts.normal_stiffness_n_per_m
R = CFG.object.radius_m
#: periods of the per-joint excitation [s] (incommensurate)
PERIODS_S = np.array([0.31, 0.23, 0.37, 0.29, 0.41, 0.19])


def _sine(n: int, amp_m: float = 1e-4, period: int = 100) -> np.ndarray:
    return 5e-4 + amp_m * np.sin(2 * np.pi * np.arange(n) / period)


def test_synthetic_line_is_found_offset_and_all() -> None:
    ident = StiffnessIdentifier(prior_n_per_m=K0)
    est = ident.initial(3)
    k_true = np.array([3.0 * K0, 0.25 * K0, K0])
    delta = _sine(600, amp_m=4e-4)
    for d in delta:
        pen = np.array([d, d, d])
        est = ident.update(est, penetration_m=pen, normal_force_n=k_true * pen + 1.5,
                           active=np.array([True, True, False]))
    np.testing.assert_allclose(est.stiffness_n_per_m[:2], k_true[:2], rtol=0.03)
    assert est.stiffness_n_per_m[2] == K0 and est.samples[2] == 0  # inactive: untouched


def test_without_excitation_the_prior_holds_and_bounds_clip() -> None:
    ident = StiffnessIdentifier(prior_n_per_m=K0, bounds=(0.5, 2.0))
    est = ident.initial(2)
    for _ in range(300):  # constant force: no information on the slope
        est = ident.update(est, penetration_m=np.full(2, 4e-4),
                           normal_force_n=np.full(2, 30.0), active=np.ones(2, bool))
    np.testing.assert_allclose(est.stiffness_n_per_m, K0)
    slopes = np.array([100.0, 0.01]) * K0  # clipped at the upper / lower bound
    est = ident.initial(2)
    for d in _sine(600, amp_m=4e-4):
        est = ident.update(est, penetration_m=np.full(2, d), normal_force_n=slopes * d,
                           active=np.ones(2, bool))
    np.testing.assert_allclose(est.stiffness_n_per_m, [2.0 * K0, 0.5 * K0])
    est = ident.forget(est, np.array([True, False]))
    assert est.stiffness_n_per_m[0] == K0 and est.samples[0] == 0 and est.samples[1] > 0
    with pytest.raises(ConfigError):
        StiffnessIdentifier(prior_n_per_m=K0, forgetting=1.0)


def test_penetration_noise_leaves_the_slope_unbiased_and_nan_is_skipped() -> None:
    """The penetration is the response of the regression: its noise (here 40 % of the
    excitation's standard deviation) does not attenuate the slope, as it would as the
    regressor (the errors-in-variables bias, −14 % here)."""
    rng = np.random.default_rng(1)
    sigma = 4e-5
    k_true = 2.0 * K0
    delta = _sine(4000, amp_m=1e-4)
    noisy = delta + rng.normal(0.0, sigma, delta.size)
    ident = StiffnessIdentifier(prior_n_per_m=K0, forgetting=0.999)
    est = ident.initial(1)
    for d_true, d_meas in zip(delta, noisy, strict=True):
        est = ident.update(est, penetration_m=np.array([d_meas]),
                           normal_force_n=np.array([k_true * d_true]), active=np.ones(1, bool))
    assert est.stiffness_n_per_m[0] == pytest.approx(k_true, rel=0.05)
    forward = np.polyfit(noisy, k_true * delta, 1)[0]  # regressed on the noisy δ
    assert forward < 0.9 * k_true
    before = est
    est = ident.update(est, penetration_m=np.array([np.nan]), normal_force_n=np.array([1.0]),
                       active=np.ones(1, bool))
    np.testing.assert_array_equal(est.state, before.state)


@pytest.mark.parametrize("scale", [3.0, 0.3])
def test_converges_on_the_quasistatic_plant_with_a_wrong_configured_stiffness(
        scale: float) -> None:
    """The plant's contacts are ``scale ×`` the configured ``k_n``; the identifier
    starts at the configured value and watches a slow squeeze/release with a small
    multi-sine on every joint (persistent excitation: ≥ 0.1 mm of penetration change
    on every touching link, none opens) through the measured q, pose and forces."""
    sim_cfg = CFG.sim.model_validate({**CFG.sim.model_dump(), "stiffness_scale": scale})
    plant_cfg = CFG.model_copy(update={"sim": sim_cfg})
    robot = load_robot(CFG)
    plant = QuasiStaticSim(plant_cfg, robot=robot)
    u = squeeze_goal(CFG, robot).q_rad - np.asarray(CFG.grasp.q_init_rad)
    u /= np.linalg.norm(u)
    ident = StiffnessIdentifier(prior_n_per_m=K0)
    est = ident.initial(robot.n_capsules)
    dt = 1.0 / CFG.controller.rate_hz
    start = None
    for i in range(600):
        s = plant.measure(i * dt)
        pen = penetrations_m(robot, s.q_rad, s.object_pose, R)
        fn = s.contact_forces_n[:, 0]
        est = ident.update(est, penetration_m=pen, normal_force_n=fn, active=fn > 0.0)
        if start is None:
            start = est.stiffness_n_per_m.copy()
        t = i * dt
        plant.step(0.05 * np.sin(2 * np.pi * t / 0.4) * u
                   + 0.008 * np.sin(2 * np.pi * t / PERIODS_S), dt)
    touching = plant.true_state()[2][:, 0] > 0.0
    assert touching.sum() >= 4
    np.testing.assert_allclose(start[touching], K0)
    np.testing.assert_allclose(est.stiffness_n_per_m[touching], scale * K0, rtol=0.05)


def test_disc_centre_from_the_links_on_the_quasistatic_plant() -> None:
    robot = load_robot(CFG)
    plant = QuasiStaticSim(CFG, robot=robot)
    q, pose, forces = plant.true_state()
    touching = forces[:, 0] > 0.0
    guess = pose[:2] + np.array([0.005, -0.003])
    # the quasi-static normal law is f = k_n δ: with δ = f/k_n the fit is exact
    fit = disc_centre_from_links(robot, q, guess, R, touching=touching,
                                 expected_penetration_m=forces[:, 0] / K0)
    assert fit.observable
    np.testing.assert_allclose(fit.centre_m, pose[:2], atol=1e-7)
    # without the penetrations the error is at most of their size
    rigid = disc_centre_from_links(robot, q, guess, R, touching=touching)
    err = np.linalg.norm(rigid.centre_m - pose[:2])
    assert err <= 2.0 * float(np.max(forces[:, 0])) / K0
    # one link cannot fix the centre: the guess comes back, flagged
    one = np.zeros_like(touching)
    one[np.flatnonzero(touching)[0]] = True
    lone = disc_centre_from_links(robot, q, guess, R, touching=one)
    assert not lone.observable
    np.testing.assert_array_equal(lone.centre_m, guess)


def test_disc_centre_from_the_links_on_stock_mujoco() -> None:
    pytest.importorskip("mujoco")
    from wamqp.sim.mujoco_plant import MujocoPlant

    robot = load_robot(CFG)
    plant = MujocoPlant(CFG)
    q, pose, forces = plant.true_state()
    touching = forces[:, 0] > 0.0
    assert touching.sum() >= 2
    guess = pose[:2] + np.array([-0.004, 0.006])
    fit = disc_centre_from_links(robot, q, guess, R, touching=touching,
                                 expected_penetration_m=forces[:, 0] / K0)
    assert fit.observable
    np.testing.assert_allclose(fit.centre_m, pose[:2], atol=2e-4)


def test_inertial_torque_is_m_qdd_plus_c_and_leaves_the_contact_torque() -> None:
    import pinocchio as pin

    from wamqp.model.effort import ArmDynamics

    robot = load_robot(CFG)
    arm = ArmDynamics(robot)
    inertial_torque_nm = arm.inertial_torque_nm
    rng = np.random.default_rng(3)
    q = np.asarray(CFG.grasp.q_init_rad)
    dq, ddq = rng.normal(0, 0.3, 6), rng.normal(0, 5.0, 6)
    M = pin.crba(robot.model, robot.model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    # at rest the torque is M q̈ (no gravity in the plane, no velocity terms)
    np.testing.assert_allclose(inertial_torque_nm(q, np.zeros(6), ddq), M @ ddq,
                               atol=1e-12)
    # velocity terms: c(q, q̇) is quadratic in q̇
    c1 = inertial_torque_nm(q, dq, np.zeros(6))
    c2 = inertial_torque_nm(q, 2 * dq, np.zeros(6))
    np.testing.assert_allclose(c2, 4 * c1, atol=1e-12)
    # a contact torque hidden under the arm's dynamics is recovered
    tau_c = rng.normal(0, 1.0, 6)
    dt = 0.002
    dq_prev = dq - dt * ddq
    effort = tau_c + inertial_torque_nm(q, dq, ddq)
    np.testing.assert_allclose(arm.contact_torque_nm(q_rad=q, dq_rad_s=dq,
                                                     dq_prev_rad_s=dq_prev, dt_s=dt,
                                                     effort_nm=effort), tau_c, atol=1e-9)
