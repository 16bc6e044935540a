"""The squeeze scenario on the default scene (preload 2.5–3.1 N): a joint motion that
moves nothing and raises every contact force; the reach goal along the free direction."""

from __future__ import annotations

import numpy as np

from wamqp.model.equilibrium import StaticSolver, contact_law
from wamqp.model.grasp import sticking_maps_at
from wamqp.scenarios import free_direction, squeeze_direction, squeeze_goal


def _maps(cfg, robot, grasp):
    return sticking_maps_at(robot, grasp.q_rad, grasp.object_pose, cfg.object.radius_m,
                            cfg.contacts.normal_stiffness_n_per_m,
                            cfg.contacts.tangential_stiffness_n_per_m,
                            cfg.robot.joint_stiffness_nm_per_rad)


def test_squeeze_direction_is_object_fixed_and_raises_every_force(cfg, robot, grasp) -> None:
    u, rates = squeeze_direction(cfg, robot)
    maps = _maps(cfg, robot, grasp)
    assert abs(np.linalg.norm(u) - 1.0) < 1e-12
    assert np.abs(maps.M @ u).max() < 1e-9  # u ∈ ker M: the object does not move
    np.testing.assert_allclose(rates, maps.F[0::2] @ u)
    assert rates.shape == (4,) and rates.min() > 100.0  # N/rad, every contact squeezed


def test_squeeze_direction_raises_forces_in_the_nonlinear_model(cfg, robot, grasp) -> None:
    """A small step along û in the true equilibrium: every force up, object still."""
    u, rates = squeeze_direction(cfg, robot)
    step = 1e-3
    after = StaticSolver(robot, contact_law(cfg)).solve(grasp.q_ref_rad + step * u, grasp)
    touching = grasp.forces_n[:, 0] > 0
    dfn = after.forces_n[touching, 0] - grasp.forces_n[touching, 0]
    assert np.all(dfn > 0.0)
    np.testing.assert_allclose(dfn, step * rates, rtol=0.15)  # linear rate, 15 %
    assert np.linalg.norm(after.object_pose[:2] - grasp.object_pose[:2]) < 1e-2 * step


def test_squeeze_goal_predicts_every_force_past_the_window(cfg, robot, grasp) -> None:
    goal = squeeze_goal(cfg, robot, overshoot=2.5)
    u, rates = squeeze_direction(cfg, robot)
    offset = goal.q_rad - np.asarray(cfg.grasp.q_init_rad)
    s = float(offset @ u)
    np.testing.assert_allclose(offset, s * u, atol=1e-12)
    fn = grasp.forces_n[grasp.forces_n[:, 0] > 0, 0]
    predicted = fn + s * rates
    np.testing.assert_allclose(predicted.min(), 2.5 * cfg.grasp.force_max_n)


def test_free_direction_is_unit_in_the_scaled_twist(cfg, robot) -> None:
    d = free_direction(cfg, robot)
    assert abs(np.linalg.norm(d * np.array([1.0, 1.0, cfg.object.radius_m])) - 1.0) < 1e-12
