"""The efforts' tick takes the arms' own inertial torque off the efforts inside the tick
graph (``inertial_torque`` and the ``contact_torque`` stage of wamqp.control.stages).

References: Pinocchio's ``rnea`` (recursive Newton–Euler, gravity and armature
included) and ``crba`` (the joint-space inertia ``M(q)``), at random states of the
planar default robot and of the 14-joint Baxter (gravity acts there); end to end, a
controller fed the raw efforts against one fed ``τ − rnea(q, q̇, q̈)`` with the
correction off.
"""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from wamqp.config import SceneConfig, load_config
from wamqp.control.controller import Controller
from wamqp.control.stages import build_stages
from wamqp.control.types import RobotState
from wamqp.model.dynamics import inertial_torque_function
from wamqp.model.robot import RobotModel, load_robot
from wamqp.model.symbolic import evaluate
from wamqp.parameters import parameter_layout

BAXTER = Path(__file__).resolve().parents[1] / "config" / "spatial" / "baxter_box.toml"


def _random_q(robot: RobotModel, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(robot.q_min_rad, robot.q_max_rad)


@pytest.fixture(scope="module")
def baxter() -> RobotModel:
    return load_robot(load_config(BAXTER), spatial=True)


@pytest.mark.parametrize("which", ["planar", "baxter"])
def test_inertial_torque_is_pinocchio_rnea(which: str, robot: RobotModel,
                                           baxter: RobotModel) -> None:
    r = robot if which == "planar" else baxter
    f = inertial_torque_function(r)
    data = r.model.createData()
    rng = np.random.default_rng(11)
    for _ in range(25):
        q, dq, ddq = _random_q(r, rng), rng.normal(0, 1.0, r.n_joints), rng.normal(0, 5.0,
                                                                              r.n_joints)
        expected = pin.rnea(r.model, data, q, dq, ddq)
        got = evaluate(f, np.concatenate([q, dq, ddq]))
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-10)
    if which == "baxter":  # gravity: a 14-joint arm pair at rest holds itself up
        assert np.abs(pin.rnea(r.model, data, q, 0 * dq, 0 * dq)).max() > 1.0


@pytest.mark.parametrize("which", ["planar", "baxter"])
def test_inertial_torque_derivative_in_qdd_is_crba(which: str, robot: RobotModel,
                                                   baxter: RobotModel) -> None:
    """``∂τ/∂q̈ = M(q)``, by CasADi's derivative of the graph's expression and by
    central differences, against Pinocchio's composite-rigid-body ``M``."""
    r = robot if which == "planar" else baxter
    n = r.n_joints
    f = inertial_torque_function(r)
    x = ca.SX.sym("x", 3 * n)
    jac = ca.Function("dtau_dddq", [x], [ca.jacobian(f(x), x[2 * n:])])
    rng = np.random.default_rng(5)
    q, dq, ddq = _random_q(r, rng), rng.normal(0, 1.0, n), rng.normal(0, 1.0, n)
    M = pin.crba(r.model, r.model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    np.testing.assert_allclose(np.asarray(jac(np.concatenate([q, dq, ddq]))), M,
                               rtol=1e-10, atol=1e-10)
    h = 1e-4
    fd = np.column_stack([
        (evaluate(f, np.concatenate([q, dq, ddq + h * e]))
         - evaluate(f, np.concatenate([q, dq, ddq - h * e]))) / (2 * h) for e in np.eye(n)])
    np.testing.assert_allclose(fd, M, rtol=1e-6, atol=1e-8)


def test_contact_torque_stage(robot: RobotModel) -> None:
    """``τ − rnea(q, q̇, (q̇ − q̇_prev)/dt)``; ``q̈ = 0`` without a previous ``q̇``; the
    efforts unchanged without ``q̇`` or with ``effort_inertia = 0``."""
    stages = build_stages(robot, "perturbed")
    stage = stages.contact_torque
    n = robot.n_joints
    lay = parameter_layout(n)
    params = np.zeros(lay.size)
    params[lay.slices["effort_inertia"]] = 1.0
    data = robot.model.createData()
    rng = np.random.default_rng(7)
    dt = 0.002
    for _ in range(10):
        q, dq, dq_prev = _random_q(robot, rng), rng.normal(size=n), rng.normal(size=n)
        effort = rng.normal(size=n)

        def torque(has_dq: float, has_prev: float, p: np.ndarray = params,
                   q=q, dq=dq, dq_prev=dq_prev, effort=effort) -> np.ndarray:
            return np.asarray(stage(q, dq, has_dq, dq_prev, has_prev, dt, effort, p)).ravel()

        np.testing.assert_allclose(
            torque(1.0, 1.0), effort - pin.rnea(robot.model, data, q, dq, (dq - dq_prev) / dt),
            rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(
            torque(1.0, 0.0), effort - pin.rnea(robot.model, data, q, dq, 0 * dq),
            rtol=1e-10, atol=1e-10)
        np.testing.assert_array_equal(torque(0.0, 1.0), effort)
        np.testing.assert_array_equal(torque(1.0, 1.0, 0 * params), effort)


def _correction_off(cfg: SceneConfig) -> SceneConfig:
    ctl = cfg.controller.model_copy(update={"effort_inertia": False})
    return cfg.model_copy(update={"controller": ctl})


def _blind_states(cfg: SceneConfig, n: int, dt: float, effort: np.ndarray):
    q0 = np.asarray(cfg.grasp.q_init_rad)
    rng = np.random.default_rng(2)
    dq = np.zeros(n)
    for i in range(6):
        dq_prev, dq = dq, rng.normal(0, 0.05, n)
        yield i, q0 + 1e-4 * rng.normal(size=n), dq_prev, dq, effort + 0.1 * rng.normal(size=n)


@pytest.mark.parametrize("backend", ["auto", "interpreted"])
def test_efforts_tick_forces_are_those_of_the_corrected_efforts(
        cfg: SceneConfig, robot: RobotModel, backend: str,
        tmp_path_factory: pytest.TempPathFactory) -> None:
    """A controller fed raw efforts (correction on) estimates the forces a controller
    with the correction off estimates from ``τ − rnea(q, q̇, q̈)``, ``q̈`` the backward
    difference over the measured tick (zero on the first)."""
    cache = tmp_path_factory.mktemp("wamqp_cache")
    on = Controller(cfg, robot=robot, backend=backend, cache_dir=cache)
    off = Controller(_correction_off(cfg), robot=robot, backend=backend,
                     cache_dir=cache)
    assert cfg.controller.effort_inertia and not off.cfg.controller.effort_inertia
    assert on.compiled == (backend == "auto" and not on.compile_error)
    n, dt = on.n_joints, on.dt_s
    data = robot.model.createData()
    effort = np.linspace(-0.3, 0.3, n)
    for i, q, dq_prev, dq, tau in _blind_states(cfg, n, dt, effort):
        stamp = 0.5 * dt * i * (i + 1)  # a measured tick that grows: dt, 2 dt, ...
        ddq = np.zeros(n) if i == 0 else (dq - dq_prev) / min(i * dt, 0.1)
        corrected = tau - pin.rnea(robot.model, data, q, dq, ddq)
        a = on.step(RobotState(stamp_s=stamp, q_rad=q, dq_rad_s=dq, effort_nm=tau))
        b = off.step(RobotState(stamp_s=stamp, q_rad=q, dq_rad_s=dq, effort_nm=corrected))
        fa, fb = a.diagnostics.forces_n, b.diagnostics.forces_n
        assert np.abs(fa).max() > 0.1
        np.testing.assert_allclose(fa, fb, rtol=1e-7, atol=1e-7)
    # the correction mattered: the raw efforts give other forces
    raw = off.step(RobotState(stamp_s=stamp + dt, q_rad=q, dq_rad_s=dq, effort_nm=tau))
    again = on.step(RobotState(stamp_s=stamp + dt, q_rad=q, dq_rad_s=2 * dq, effort_nm=tau))
    assert np.abs(raw.diagnostics.forces_n - again.diagnostics.forces_n).max() > 1e-3


def test_without_velocities_or_with_measured_forces_the_efforts_stand(
        cfg: SceneConfig, robot: RobotModel) -> None:
    """No ``q̇``: no correction, and the next tick has no previous ``q̇`` (``q̈ = 0``);
    measured forces are used as measured, whatever the efforts."""
    on = Controller(cfg, robot=robot, backend="interpreted")
    off = Controller(_correction_off(cfg), robot=robot, backend="interpreted")
    n, dt = on.n_joints, on.dt_s
    q = np.asarray(cfg.grasp.q_init_rad)
    tau = np.linspace(-0.3, 0.3, n)
    dq = np.full(n, 0.02)
    on.step(RobotState(stamp_s=0.0, q_rad=q, dq_rad_s=np.zeros(n), effort_nm=tau))
    a = on.step(RobotState(stamp_s=dt, q_rad=q, effort_nm=tau))
    b = off.step(RobotState(stamp_s=dt, q_rad=q, effort_nm=tau))
    np.testing.assert_allclose(a.diagnostics.forces_n, b.diagnostics.forces_n, atol=1e-9)
    a = on.step(RobotState(stamp_s=2 * dt, q_rad=q, dq_rad_s=dq, effort_nm=tau))
    corrected = tau - pin.rnea(robot.model, robot.model.createData(), q, dq, 0 * dq)
    b = off.step(RobotState(stamp_s=2 * dt, q_rad=q, dq_rad_s=dq, effort_nm=corrected))
    np.testing.assert_allclose(a.diagnostics.forces_n, b.diagnostics.forces_n, atol=1e-9)
    forces = np.full((on.k, 2), 0.5)
    c = on.step(RobotState(stamp_s=3 * dt, q_rad=q, dq_rad_s=2 * dq, effort_nm=tau,
                           contact_forces_n=forces))
    np.testing.assert_allclose(c.diagnostics.forces_n, forces)
