"""The plant's compiled Newton equals the numpy reference (residual, Jacobian, results)."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from wamqp.control.native import find_compiler
from wamqp.model.equilibrium import CompiledStaticSolver, StaticSolver, contact_law
from wamqp.sim.quasistatic import QuasiStaticSim

pytestmark = pytest.mark.skipif(find_compiler() is None, reason="needs a C compiler")


def _moved_states(cfg, robot, steps: int, seed: int):
    """Equilibria along a random shake (slipping contacts included) of the numpy plant."""
    sim = QuasiStaticSim(cfg, robot=robot, compiled=False)
    rng = np.random.default_rng(seed)
    states = [sim.state]
    for _ in range(steps):
        states.append(sim.step(rng.normal(scale=0.3, size=robot.n_joints), 0.002))
    return states


def test_compiled_residual_and_newton_matrix_are_the_numpy_ones(cfg, robot) -> None:
    law = contact_law(cfg)
    ref = StaticSolver(robot, law)
    fast = CompiledStaticSolver(robot, law)
    assert fast.compiled, fast.compile_error
    rng = np.random.default_rng(3)
    states = _moved_states(cfg, robot, 40, seed=1)
    n = robot.n_joints
    slipping = 0
    for prev in states[5::5]:
        q_ref = prev.q_ref_rad + rng.normal(scale=2e-3, size=n)
        fast.load(q_ref, prev)
        for scale in (0.0, 1e-5, 1e-3):  # at, near and away from the start point
            z = np.concatenate([prev.object_pose, prev.q_rad]) + rng.normal(
                scale=scale, size=3 + n)
            r, A = fast.evaluate(z)
            out = ref.residual(q_ref, z[3:], z[:3], prev)
            r_np = np.concatenate([out[-2], out[-1]])
            np.testing.assert_allclose(r, r_np, rtol=0, atol=1e-9 * max(np.abs(r_np).max(), 1))
            A_np = ref.newton_matrix(*out[2:8])
            np.testing.assert_allclose(A, A_np, rtol=0, atol=1e-9 * np.abs(A_np).max())
            slipping += int(out[4][out[5]].sum())
    assert slipping > 0  # the slipping branch of the matrix was compared too


def test_compiled_step_equals_the_reference_newton_result(cfg, robot) -> None:
    law = contact_law(cfg)
    ref = StaticSolver(robot, law)
    fast = CompiledStaticSolver(robot, law)
    rng = np.random.default_rng(5)
    states = _moved_states(cfg, robot, 60, seed=2)
    slipped = False
    for prev in states[::6]:
        q_ref = np.clip(prev.q_ref_rad + 0.002 * rng.normal(scale=0.3, size=robot.n_joints),
                        robot.q_min_rad, robot.q_max_rad)
        a = ref.solve(q_ref, prev, check=False)
        b = fast.solve(q_ref, prev, check=False)
        if a.residual > ref.tol:
            continue  # the reference itself needs the plant's bisection here
        assert b.converged and b.residual < fast.tol
        np.testing.assert_allclose(b.q_rad, a.q_rad, rtol=0, atol=1e-10)
        np.testing.assert_allclose(b.object_pose, a.object_pose, rtol=0, atol=1e-10)
        np.testing.assert_allclose(b.forces_n, a.forces_n, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(b.slipping, a.slipping)
        slipped |= bool(a.slipping.any())
    assert fast.compiled_steps > 0
    assert slipped  # the states include slipping contacts


def test_compiled_plant_follows_the_numpy_plant(cfg, robot) -> None:
    plants = [QuasiStaticSim(cfg, robot=robot, compiled=c) for c in (False, True)]
    rng = np.random.default_rng(0)
    for _ in range(150):
        dq = rng.normal(scale=0.3, size=robot.n_joints)
        for p in plants:
            p.step(dq, 0.002)
    slow, fast = plants
    np.testing.assert_allclose(fast.state.q_rad, slow.state.q_rad, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.state.object_pose, slow.state.object_pose, rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(fast.state.forces_n, slow.state.forces_n, rtol=0, atol=1e-5)
    assert fast.unconverged_steps == slow.unconverged_steps  # the same bisections too
    assert fast.solver.compiled_steps > 100  # type: ignore[attr-defined]


def test_a_copied_plant_has_its_own_buffers(cfg, robot) -> None:
    sim = QuasiStaticSim(cfg, robot=robot)
    twin = copy.deepcopy(sim, memo={id(robot): robot, id(cfg): cfg})
    s, t = sim.solver, twin.solver
    assert isinstance(t, CompiledStaticSolver) and t.compiled
    assert t._fn.inputs[0] is t._z and t._z is not s._z  # type: ignore[union-attr]
    dq = np.full(robot.n_joints, 0.2)
    a, b = sim.step(dq, 0.002), twin.step(dq, 0.002)
    np.testing.assert_array_equal(a.q_rad, b.q_rad)
