"""Lyapunov gradient by finite differences; the perturbed field's guarantees."""

from __future__ import annotations

import numpy as np
import pytest

from tests.test_grasp import _maps
from wamqp.field.fields import naive_field, perturbed_field, scale_into_limits
from wamqp.field.lyapunov import GoalWeights, goal_errors, lyapunov, lyapunov_gradient, wrap_angle
from wamqp.model.grasp import squeeze_metric, weighted_pinv


def test_wrap_angle() -> None:
    np.testing.assert_allclose(wrap_angle(np.array([np.pi + 0.1, -np.pi - 0.1, 0.3])),
                               [-np.pi + 0.1, np.pi - 0.1, 0.3])


def test_gradient_matches_finite_differences(cfg, robot, grasp) -> None:
    maps = _maps(cfg, robot, grasp)
    w = GoalWeights.for_goal(6, True, True, 100.0, 0.12)
    rng = np.random.default_rng(0)
    q0, x0 = grasp.q_rad, grasp.object_pose
    for _ in range(5):
        qg = q0 + rng.normal(scale=0.1, size=6)
        xg = x0 + np.array([0.02, -0.01, np.pi - 0.01])  # angle error near the wrap
        u = rng.normal(size=6)
        h = 1e-7

        def v_along(t: float, qg=qg, xg=xg, u=u) -> float:
            e_q, e_o = goal_errors(q0 + t * u, x0 + t * (maps.M @ u), qg, xg)
            return lyapunov(e_q, e_o, w)

        e_q, e_o = goal_errors(q0, x0, qg, xg)
        a = lyapunov_gradient(e_q, e_o, maps.M, w)
        assert (v_along(h) - v_along(-h)) / (2 * h) == pytest.approx(a @ u, rel=1e-6, abs=1e-9)


@pytest.mark.parametrize("goal_kind", ["object", "joints", "both"])
def test_perturbed_field_decreases_v_in_motion_inducing_set(cfg, robot, grasp, goal_kind) -> None:
    maps = _maps(cfg, robot, grasp)
    W = squeeze_metric(maps.F, maps.K, 1.0)
    P = weighted_pinv(maps.M, W, 0.0) @ maps.M  # undamped: an exact projector
    gamma = 0.5
    w = GoalWeights.for_goal(6, goal_kind != "object", goal_kind != "joints", 100.0, 0.12)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(40):
        qg = grasp.q_rad + rng.normal(scale=0.1, size=6)
        xg = grasp.object_pose + rng.normal(scale=[0.02, 0.02, 0.2])
        e_q, e_o = goal_errors(grasp.q_rad, grasp.object_pose, qg, xg)
        V = lyapunov(e_q, e_o, w)
        a = lyapunov_gradient(e_q, e_o, maps.M, w)
        out = perturbed_field(a, V, maps.M, W, 1.5, gamma, 0.6, 0.9, 0.0)
        np.testing.assert_allclose(P @ out.correction_rad_s, out.correction_rad_s,
                                   atol=1e-8 * (1 + np.abs(out.correction_rad_s).max()))
        if out.progress_possible:
            assert a @ out.u_rad_s <= -gamma * V + 1e-9 * (1 + V)
            checked += 1
    assert checked >= 30  # object goals: always; joint goals: almost always


def test_field_vanishes_at_the_goal(cfg, robot, grasp) -> None:
    maps = _maps(cfg, robot, grasp)
    W = squeeze_metric(maps.F, maps.K, 1.0)
    a = np.zeros(6)
    out = perturbed_field(a, 0.0, maps.M, W, 1.5, 0.5, 0.6, 0.9, 1e-9)
    assert np.all(out.u_rad_s == 0.0) and out.lam == 0.0


def test_naive_field_and_uniform_scaling() -> None:
    a = np.array([1.0, -2.0, 0.5])
    u = naive_field(a, 2.0).u_rad_s
    np.testing.assert_allclose(u, -2.0 * a)
    s = scale_into_limits(u, np.full(3, 0.5))
    assert np.max(np.abs(s)) == pytest.approx(0.5)
    np.testing.assert_allclose(s / np.linalg.norm(s), u / np.linalg.norm(u))
