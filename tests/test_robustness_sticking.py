"""A contact that sticks above the configured μ (issue 10): rigid sticking and the
slip-speed sliding test keep the grasp's rank where the force-ratio test called every
contact sliding and ``G K Gᵀ`` lost its rank; a contact that does slip is still sliding;
the slip speed is the link point's tangential velocity relative to the object's."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.control.stages import SLIP_FILTER_S, build_stages, slip_speed_expression
from wamqp.control.types import RobotState
from wamqp.model.contact_maps import RIGID_TANGENTIAL_FACTOR
from wamqp.model.robot import load_robot
from wamqp.parameters import parameter_layout
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)
#: the measured friction ratio |f_t| / f_n of every touching contact (configured μ 0.5)
RATIO = 0.8


def _config(**contacts: object) -> SceneConfig:
    con = CFG.contacts.model_validate({**CFG.contacts.model_dump(), **contacts})
    return CFG.model_copy(update={"contacts": con})


def _held_above_mu(cfg: SceneConfig, ticks: int = 3) -> tuple[np.ndarray, float, np.ndarray]:
    """``(sliding, full_rank, touching)`` after ``ticks`` ticks at the quasi-static
    plant's grasp, at rest, with every touching contact measured at ``RATIO`` — a
    grasp that holds with a μ above the configured one."""
    q, pose, forces = QuasiStaticSim(CFG, robot=ROBOT).true_state()
    touching = forces[:, 0] > 0.0
    forces = forces.copy()
    forces[:, 1] = np.where(touching, RATIO * forces[:, 0], 0.0)
    ctrl = Controller(cfg, robot=ROBOT)
    ctrl.set_goal(reachable_object_goal(cfg, robot=ROBOT))
    dt = 1.0 / cfg.controller.rate_hz
    for i in range(ticks):
        ctrl.step(RobotState(i * dt, q, dq_rad_s=np.zeros_like(q), object_pose=pose,
                             contact_forces_n=forces))
    rep = ctrl.functions.report
    return (rep.view(ctrl._report, "sliding").copy(),
            float(rep.view(ctrl._report, "full_rank")[0]), touching)


def test_the_force_ratio_alone_calls_every_contact_sliding_and_loses_the_rank() -> None:
    sliding, full_rank, touching = _held_above_mu(_config(sticking="spring",
                                                          slip_speed_min_m_s=0.0))
    assert touching.sum() >= 4
    np.testing.assert_array_equal(sliding > 0.5, touching)
    assert full_rank == 0.0


@pytest.mark.parametrize("sticking", ["spring", "rigid"])
def test_rigid_sticking_keeps_rank_when_the_contacts_do_not_slip(sticking: str) -> None:
    sliding, full_rank, _ = _held_above_mu(_config(sticking=sticking, slip_speed_min_m_s=0.002))
    assert not sliding.any()
    assert full_rank == 1.0


def test_rigid_sticking_is_the_stiff_limit_behind_the_servo() -> None:
    """The rigid model's tangential ``K`` is the servo chain's: bounded, and stiffer
    than the spring model's, the contact's compliance negligible (doubling the factor
    changes it by < 5 %)."""
    stages = build_stages(ROBOT, "perturbed")
    lay = stages.params
    q, pose, _ = QuasiStaticSim(CFG, robot=ROBOT).true_state()
    c = stages.contacts(q=q, pose=pose, prev_active=np.zeros(ROBOT.n_capsules),
                        params=_params(CFG))
    act = np.asarray(c["active"]).ravel()

    def tangential_k(kt: float) -> np.ndarray:
        p = _params(CFG)
        p[lay.slices["kt"]] = kt
        mp = stages.maps(q=q, normal=c["normal"], tangent=c["tangent"],
                         link_point=c["link_point"], lever=c["lever"], active=act,
                         sliding=np.zeros_like(act), mu_sign=np.zeros_like(act), params=p)
        K = np.asarray(mp["K"])
        return np.array([K[2 * i + 1, 2 * i + 1] for i in np.flatnonzero(act > 0.5)])

    kn = CFG.contacts.normal_stiffness_n_per_m
    spring = tangential_k(CFG.contacts.tangential_stiffness_n_per_m)
    rigid = tangential_k(RIGID_TANGENTIAL_FACTOR * kn)
    stiffer = tangential_k(2 * RIGID_TANGENTIAL_FACTOR * kn)
    assert np.all(rigid > spring)
    assert np.all(rigid < 0.1 * RIGID_TANGENTIAL_FACTOR * kn)  # the servo sets it
    np.testing.assert_allclose(stiffer, rigid, rtol=0.05)


def _params(cfg: SceneConfig) -> np.ndarray:
    """The scene's ``params`` vector, as the controller builds it."""
    return Controller(cfg, robot=ROBOT)._params.copy()


def test_a_contact_that_slips_is_still_sliding() -> None:
    """The prior-forces stage: above μ and slipping faster than the threshold →
    sliding; above μ but slower → sticking; below μ → sticking whatever the slip."""
    stages = build_stages(ROBOT, "perturbed")
    k = ROBOT.n_capsules
    p = _params(_config(slip_speed_min_m_s=0.002))
    fn = np.full(k, 5.0)
    ratio = np.where(np.arange(k) % 2 == 0, RATIO, 0.3)
    measured = np.column_stack([fn, ratio * fn]).ravel()
    slip = np.where(np.arange(k) < k // 2, 0.01, 0.001)
    out = stages.prior_forces(measured=measured, has_measured=1.0, penetration=np.zeros(k),
                              active=np.ones(k), slip_speed=slip, params=p)
    sliding = np.asarray(out["sliding"]).ravel() > 0.5
    np.testing.assert_array_equal(sliding, (ratio > 0.5) & (slip > 0.002))


def test_slip_speed_is_the_relative_tangential_velocity_low_passed() -> None:
    k, n = ROBOT.n_capsules, ROBOT.n_joints
    rng = np.random.default_rng(4)
    lay = parameter_layout(n)
    p = np.zeros(lay.size)
    dt = 0.002
    p[lay.slices["dt"]] = dt
    sym = ca.MX.sym
    J, G, dq = sym("J", 2 * k, n), sym("G", 3, 2 * k), sym("dq", n)
    pose, prev, s_prev, P = sym("pose", 3), sym("prev", 3), sym("s", k), sym("p", lay.size)
    f = ca.Function("slip", [J, G, dq, pose, prev, s_prev, P], [slip_speed_expression(
        J=J, G=G, dq=dq, pose=pose, pose_prev=prev, slip_prev=s_prev, params=P, layout=lay)])
    Jv, Gv, dqv = rng.normal(size=(2 * k, n)), rng.normal(size=(3, 2 * k)), rng.normal(size=n)
    x_prev = np.array([0.01, 0.3, 3.14])
    twist = np.array([0.02, -0.01, 0.5])
    x = x_prev + dt * twist
    x[2] -= 2 * np.pi  # the angle wraps: the twist does not
    s0 = rng.random(k)
    got = np.asarray(f(Jv, Gv, dqv, x, x_prev, s0, p)).ravel()
    v = Jv @ dqv - Gv.T @ twist
    alpha = dt / (dt + SLIP_FILTER_S)
    np.testing.assert_allclose(got, s0 + alpha * (np.abs(v[1::2]) - s0), rtol=1e-9)
