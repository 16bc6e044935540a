"""The tick graph configured for a spatial scene: Baxter lifts the 2 kg box in the
quasi-static loop (the 3-D statics as the plant), the tick evaluated by CasADi."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from wamqp.config import data_dir, load_config
from wamqp.control.qp import QPParams
from wamqp.control.stages import build_stages, build_tick, parameter_values
from wamqp.model.primitives import primitive_from_config
from wamqp.model.robot import load_robot
from wamqp.model.spatial_grasp import nominal_pose, object_geometry
from wamqp.model.spatial_maps import friction_pyramid, pose_weight
from wamqp.model.spatial_statics import (
    SpatialStaticSolver,
    initial_equilibrium,
    spatial_contact_law,
)

SCENE = data_dir() / "spatial" / "baxter_box.toml"


@pytest.fixture(scope="module")
def rig():
    cfg = load_config(SCENE)
    robot = load_robot(cfg, spatial=True)
    stages = build_stages(robot, "perturbed", primitive_from_config(cfg.object),
                          cfg.contacts.friction_pyramid_facets)
    return cfg, robot, build_tick(stages)


def _params(cfg, robot) -> np.ndarray:
    c, g = cfg.controller, cfg.grasp
    qp = QPParams(
        dt_s=1.0 / c.rate_hz, force_min_n=g.force_min_n + c.force_window_margin_n,
        force_max_n=g.force_max_n - c.force_window_margin_n,
        force_desired_n=g.force_desired_n,
        friction_mu_safe=(1.0 - c.friction_margin) * cfg.contacts.friction_mu,
        contact_velocity_max_m_s=c.contact_velocity_max_m_s,
        object_twist_max=tuple(c.object_twist_max), decay_per_s=c.decay_per_s,
        force_barrier_gain=min(1.0, c.force_barrier_rate_per_s / c.rate_hz),
        force_regulation_weight=c.force_regulation_weight,
        velocity_regularization=c.velocity_regularization,
        force_slack_weight=c.force_slack_weight, lyapunov_slack_weight=c.lyapunov_slack_weight)
    vmax = np.minimum(cfg.robot.velocity_max_rad_s, robot.velocity_max_rad_s)
    margin = cfg.robot.position_margin_rad
    return parameter_values(cfg, qp, vmax, robot.q_min_rad + margin, robot.q_max_rad - margin)


def test_the_spatial_tick_lifts_the_box_in_the_quasi_static_loop(rig) -> None:
    cfg, robot, tf = rig
    params = _params(cfg, robot)
    plant = SpatialStaticSolver(robot, object_geometry(cfg, robot), spatial_contact_law(cfg))
    q_ref = np.asarray(cfg.grasp.q_init_rad, dtype=float).copy()
    eq = initial_equilibrium(plant, q_ref, *nominal_pose(cfg))
    start = eq.position_m.copy()
    # goal: the box 1 cm higher, same orientation
    goal = np.zeros(tf.goal.size)
    quat = pin.Quaternion(eq.rotation).coeffs()
    tf.goal.view(goal, "pose_goal")[:] = np.concatenate([start + np.array([0.0, 0.0, 0.01]), quat])
    tf.goal.view(goal, "wq")[:] = 1.0
    ell = primitive_from_config(cfg.object).characteristic_length_m
    tf.goal.view(goal, "p")[:] = cfg.controller.object_weight * np.diag(pose_weight(ell))
    tf.goal.view(goal, "has_o")[:] = 1.0
    tf.goal.view(goal, "tolerances")[:] = [0.02, 0.001, 0.03]
    memory = np.zeros(tf.memory.size)
    tf.memory.view(memory, "axis")[:, 2] = 1.0  # tangents from world z to start with
    mu_s = (1.0 - cfg.controller.friction_margin) * cfg.contacts.friction_mu
    A = friction_pyramid(cfg.contacts.friction_pyramid_facets, mu_s)
    dt = 1.0 / cfg.controller.rate_hz
    V = []
    for _ in range(150):
        state = np.zeros(tf.state.size)
        tf.state.view(state, "q")[:] = eq.q_rad
        tf.state.view(state, "pose")[:] = np.concatenate(
            [eq.position_m, pin.Quaternion(eq.rotation).coeffs()])
        tf.state.view(state, "has_pose")[:] = 1.0
        report, memory_next, _ = (np.asarray(x).ravel() for x in tf.tick(state, goal, memory,
                                                                           params))
        memory = memory_next
        rep = {name: tf.report.view(report, name) for name in tf.report.slices}
        assert np.all(np.isfinite(report))
        assert rep["full_rank"][0] == 1.0
        V.append(float(rep["V"][0]))
        dq = rep["dq"].copy()
        q_ref = q_ref + dt * dq
        eq = plant.solve(q_ref, eq, q0=eq.q_rad + dt * dq, position0=eq.position_m,
                         rotation0=eq.rotation)
        touching = eq.touching
        assert np.count_nonzero(touching) == 4
        fn = eq.forces_n[touching, 0]
        assert np.all((fn > cfg.grasp.force_min_n) & (fn < cfg.grasp.force_max_n))
        assert np.all(eq.forces_n[touching] @ A.T <= 1e-9)  # inside the pyramid
    assert V[-1] < 0.5 * V[0]  # the error shrinks (measured: to 22 % in 150 ticks)
    assert eq.position_m[2] - start[2] > 0.004  # it rises (measured 7.0 mm), held by four links


def test_make_controller_steps_the_baxter_scene_in_the_quasi_static_loop() -> None:
    """make_controller(baxter).step(state): the Controller (CasADi-evaluated tick) on the
    spatial scene, the 3-D statics as the plant, a goal 1 cm above the grasp."""
    from wamqp.control.factory import make_controller
    from wamqp.control.types import Goal, RobotState, TickStatus
    from wamqp.exceptions import InvalidGoalError

    cfg = load_config(SCENE)
    ctl = make_controller(cfg, backend="interpreted")
    robot = ctl.robot
    plant = SpatialStaticSolver(robot, object_geometry(cfg, robot), spatial_contact_law(cfg))
    q_ref = np.asarray(cfg.grasp.q_init_rad, dtype=float).copy()
    eq = initial_equilibrium(plant, q_ref, *nominal_pose(cfg))
    quat = pin.Quaternion(eq.rotation).coeffs()
    with pytest.raises(InvalidGoalError) as err:
        ctl.set_goal(Goal(object_pose=np.array([0.55, 0.0, 0.41])))
    assert err.value.field == "object"
    target = np.concatenate([eq.position_m + np.array([0.0, 0.0, 0.01]), quat])
    ctl.set_goal(Goal(object_pose=target, tolerance_pos_m=0.002))
    dt = ctl.dt_s
    statuses, V = [], []
    for tick in range(600):
        state = RobotState(stamp_s=tick * dt, q_rad=eq.q_rad.copy(), seq=tick,
                           object_pose=np.concatenate(
                               [eq.position_m, pin.Quaternion(eq.rotation).coeffs()]))
        cmd = ctl.step(state)
        statuses.append(cmd.diagnostics.status)
        V.append(cmd.diagnostics.lyapunov)
        assert np.all(np.isfinite(cmd.dq_rad_s))
        q_ref = q_ref + dt * cmd.dq_rad_s
        eq = plant.solve(q_ref, eq, q0=eq.q_rad + dt * cmd.dq_rad_s,
                         position0=eq.position_m, rotation0=eq.rotation)
        fn = eq.forces_n[eq.touching, 0]
        assert np.count_nonzero(eq.touching) == 4
        assert np.all((fn > cfg.grasp.force_min_n) & (fn < cfg.grasp.force_max_n))
    # moving (ok) until the goal is reached, then holding there (at_goal) to the end
    assert TickStatus.AT_GOAL in statuses
    first = statuses.index(TickStatus.AT_GOAL)
    assert all(s == TickStatus.OK for s in statuses[:first])
    assert all(s == TickStatus.AT_GOAL for s in statuses[first:])
    assert V[-1] < 0.15 * V[0]
    # the forearm + wrist grasp leaves every object direction squeeze-free: the box
    # rises the centimetre to the tolerance without drifting
    err = eq.position_m - target[:3]
    assert abs(err[2]) < 0.002 and np.linalg.norm(err) < 0.0025
