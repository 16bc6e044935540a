"""The static equilibrium never returns an unconverged result silently."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.exceptions import EquilibriumError, ModelError
from wamqp.model.equilibrium import StaticSolver, contact_law, initial_equilibrium


def test_unconverged_initial_equilibrium_raises_with_its_best_iterate(cfg, robot) -> None:
    # Two Newton iterations cannot settle the default grasp (it needs ~30).
    solver = StaticSolver(robot, contact_law(cfg), max_iterations=2, cold_start_iterations=2)
    with pytest.raises(EquilibriumError) as err:
        initial_equilibrium(solver, np.asarray(cfg.grasp.q_init_rad),
                            np.asarray(cfg.object.pose_init))
    assert isinstance(err.value, ModelError)
    assert err.value.code == "equilibrium_not_converged"
    assert "not converged" in str(err.value)
    best = err.value.result
    assert best is not None and not best.converged and best.residual >= solver.tol


def test_check_false_returns_the_flag_instead(cfg, robot) -> None:
    solver = StaticSolver(robot, contact_law(cfg), max_iterations=2, cold_start_iterations=2)
    q = np.asarray(cfg.grasp.q_init_rad)
    eq = solver.solve(q, None, q0=q, pose0=np.asarray(cfg.object.pose_init), check=False)
    assert not eq.converged and eq.residual >= solver.tol


def test_warm_started_step_raises_too(cfg, robot, grasp) -> None:
    solver = StaticSolver(robot, contact_law(cfg), max_iterations=1)
    # a large step (0.05 rad on every joint) cannot settle in one Newton iteration
    with pytest.raises(EquilibriumError):
        solver.solve(grasp.q_ref_rad + 0.05, grasp)


def test_cold_start_gets_the_larger_budget(cfg, robot) -> None:
    """The default budget settles the shipped grasp, converged, to the tolerance."""
    solver = StaticSolver(robot, contact_law(cfg))
    eq = initial_equilibrium(solver, np.asarray(cfg.grasp.q_init_rad),
                             np.asarray(cfg.object.pose_init))
    assert eq.converged and eq.residual < solver.tol
    assert eq.iterations <= solver.cold_start_iterations
