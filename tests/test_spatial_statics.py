"""3-D static equilibrium under gravity: friction carries the weight, or the object falls."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from spatial_helpers import closing_q, finger_rig

from wamqp.exceptions import EquilibriumError
from wamqp.model.primitives import ObjectGeometry, Primitive
from wamqp.model.robot import RobotModel
from wamqp.model.spatial_maps import gravity_wrench
from wamqp.model.spatial_statics import (
    SpatialContactLaw,
    SpatialStaticSolver,
    initial_equilibrium,
)

SPHERE = Primitive("sphere", radius_m=0.1)
WEIGHT = gravity_wrench(1.0, np.array([0.0, 0.0, -9.81]))


@pytest.fixture(scope="module")
def rig(tmp_path_factory) -> RobotModel:
    return finger_rig(Path(tmp_path_factory.mktemp("rig")))


def _solver(rig: RobotModel, mu: float) -> SpatialStaticSolver:
    geom = ObjectGeometry(SPHERE, rig.radius_m, np.full(rig.n_capsules, 0.1))
    # stiff servos: the slide joints are prismatic, K_θ in N/m here
    return SpatialStaticSolver(rig, geom, SpatialContactLaw(1e4, 5e3, mu, 1e5, WEIGHT))


def test_friction_carries_the_weight(rig: RobotModel) -> None:
    # the four horizontal fingers press ≈ 40 N each (axis 0.116 m from the centre:
    # δ = 4 mm), the vertical pair is withdrawn: friction alone holds the sphere
    q_ref = closing_q(0.116)
    q_ref[[9, 11]] = 0.0
    eq = initial_equilibrium(_solver(rig, 0.8), q_ref, np.zeros(3), np.eye(3))
    assert eq.converged and eq.residual < 1e-8
    world = np.einsum("kab,ka->b", eq.geometry.frame, eq.forces_n)
    np.testing.assert_allclose(world, -WEIGHT[:3], atol=1e-7)  # the contacts hold 9.81 N
    ft = np.linalg.norm(eq.forces_n[:, 1:], axis=1)
    assert np.all(ft <= 0.8 * eq.forces_n[:, 0] + 1e-9)
    lift = np.einsum("kab,ka->b", eq.geometry.frame[:, 1:], eq.forces_n[:, 1:])[2]
    assert lift > 0.95 * 9.81  # friction carries (nearly) all of it
    assert np.count_nonzero(eq.touching) == 4
    assert -2e-3 < eq.position_m[2] < 0.0  # it sags a little


def test_too_little_friction_lets_it_fall(rig: RobotModel) -> None:
    q_ref = closing_q(0.118)
    q_ref[[9, 11]] = 0.0  # the vertical fingers withdrawn: only friction could hold it
    with pytest.raises(EquilibriumError) as err:
        initial_equilibrium(_solver(rig, 0.05), q_ref, np.zeros(3), np.eye(3))
    assert err.value.result.residual > 1.0


def test_warm_started_step_follows_the_servos(rig: RobotModel) -> None:
    q_ref = closing_q(0.116)
    solver = _solver(rig, 0.8)
    eq0 = initial_equilibrium(solver, q_ref, np.zeros(3), np.eye(3))
    dq = np.zeros(rig.n_joints)
    dq[[1, 3]] = [0.002, -0.002]  # push with +x finger, retreat with −x: object moves −x
    eq1 = solver.solve(q_ref + dq, eq0, q0=eq0.q_rad + dq, position0=eq0.position_m,
                       rotation0=eq0.rotation)
    assert eq1.converged and eq1.iterations < solver.max_iterations
    assert eq1.position_m[0] < eq0.position_m[0] - 0.5e-3


def test_a_tilted_cylinder_is_held_under_gravity(rig: RobotModel) -> None:
    """coal's geometry in the Newton loop: six fingers, a cylinder tilted so that no
    finger lies along its side or flat on a cap (those would be line contacts)."""
    import pinocchio as pin

    cylinder = Primitive("cylinder", radius_m=0.1, half_length_m=0.1)
    geom = ObjectGeometry(cylinder, rig.radius_m, np.full(rig.n_capsules, 0.1))
    assert geom.method == "coal"
    R = pin.exp3(np.array([0.5, 0.3, 0.2]))
    q_ref = closing_q(0.10)
    for _ in range(3):  # slide each finger back to a 2 mm penetration
        kin = rig.kinematics(q_ref)
        pen = geom(kin.seg_a_m, kin.seg_b_m, np.zeros(3), R).penetration_m
        q_ref[1::2] -= pen - 0.002
    solver = SpatialStaticSolver(rig, geom, SpatialContactLaw(1e4, 5e3, 0.8, 1e5, WEIGHT))
    eq = initial_equilibrium(solver, q_ref, np.zeros(3), R)
    assert eq.converged and np.count_nonzero(eq.touching) == 6
    world = np.einsum("kab,ka->b", eq.geometry.frame, eq.forces_n)
    np.testing.assert_allclose(world, -WEIGHT[:3], atol=1e-6)
    assert np.all(np.linalg.norm(eq.forces_n[:, 1:], axis=1) <= 0.8 * eq.forces_n[:, 0] + 1e-9)


def _lift_both(sim_new, sim_old, steps: int, dq: np.ndarray) -> tuple[int, int]:
    """Step both plants alike; every solve's iterations counted, the states compared."""
    counts = []
    for sim in (sim_new, sim_old):
        solve, log = getattr(sim.solver.solve, "unwrapped", sim.solver.solve), []

        def counting(*a, _solve=solve, _log=log, **kw):
            eq = _solve(*a, **kw)
            _log.append(eq.iterations)
            return eq

        counting.unwrapped = solve
        sim.solver.solve = counting
        counts.append(log)
    for _ in range(steps):
        new, old = sim_new.step(dq, 0.002), sim_old.step(dq, 0.002)
        assert new.residual < 1e-8 and old.residual < 1e-8
        np.testing.assert_allclose(new.q_rad, old.q_rad, atol=1e-10)
        np.testing.assert_allclose(new.position_m, old.position_m, atol=1e-10)
        np.testing.assert_allclose(new.rotation, old.rotation, atol=1e-10)
        np.testing.assert_allclose(new.forces_n, old.forces_n, atol=1e-6)
        assert np.array_equal(new.slipping, old.slipping)
    return sum(counts[0]), sum(counts[1])


def test_the_secant_correction_reaches_the_same_equilibria_in_fewer_iterations() -> None:
    """Baxter lifting the box: the Newton matrix with its secant correction of the
    geometric stiffness (carried from step to step), then also started from the
    extrapolated path, and the contact stiffness alone from the plain start find the
    same equilibria; each addition in fewer iterations (measured: 8 → ≈ 4.6 → ≈ 3.4 a
    step, docs/performance.md "3-D plant")."""
    from wamqp.config import data_dir, load_config
    from wamqp.sim.quasistatic import QuasiStaticSim

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    new = QuasiStaticSim(cfg)
    secant, old = QuasiStaticSim(cfg, robot=new.robot), QuasiStaticSim(cfg, robot=new.robot)
    secant.solver.predict = False
    old.solver.quasi_newton = old.solver.predict = False
    old.reset()
    np.testing.assert_allclose(new.state.q_rad, old.state.q_rad, atol=1e-10)
    lift = np.zeros(14)
    lift[[1, 8]] = -0.2  # both shoulders' pitch joints raise the arms together
    it_new, it_old = _lift_both(new, old, 25, lift)
    assert new.state.secant is not None and old.state.secant is None
    assert it_new < 0.6 * it_old, (it_new, it_old)
    old.reset()
    it_secant, it_old = _lift_both(secant, old, 25, lift)
    assert it_new < it_secant < 0.8 * it_old, (it_new, it_secant, it_old)


def test_the_secant_correction_on_the_finger_rig(rig: RobotModel) -> None:
    """The sphere pushed sideways by steps: the same equilibria, fewer iterations."""
    q_ref = closing_q(0.116)
    solvers = [_solver(rig, 0.8), _solver(rig, 0.8)]
    solvers[1].quasi_newton = solvers[1].predict = False
    eqs = [initial_equilibrium(s, q_ref, np.zeros(3), np.eye(3)) for s in solvers]
    dq = np.zeros(rig.n_joints)
    dq[[1, 3]] = [0.0005, -0.0005]
    total = [0, 0]
    for i in range(1, 9):
        eqs = [s.step(q_ref + i * dq, eq) for s, eq in zip(solvers, eqs, strict=True)]
        total = [t + eq.iterations for t, eq in zip(total, eqs, strict=True)]
        np.testing.assert_allclose(eqs[0].q_rad, eqs[1].q_rad, atol=1e-10)
        np.testing.assert_allclose(eqs[0].position_m, eqs[1].position_m, atol=1e-10)
        np.testing.assert_allclose(eqs[0].forces_n, eqs[1].forces_n, atol=1e-6)
    assert eqs[0].position_m[0] < -1e-3  # it did move
    assert total[0] < 0.75 * total[1], total



def test_a_stalled_step_gives_up_early_and_a_converging_one_is_unchanged(rig: RobotModel
                                                                        ) -> None:
    """The stall exit (``stall_iterations``): a step with no equilibrium (friction cut
    to 0.05 under a held sphere: it falls) stops once its residual has not halved in
    5 iterations instead of running the whole budget; a converging step reaches the
    same equilibrium in the same iterations with the exit on and off."""
    q_ref = closing_q(0.116)
    q_ref[[9, 11]] = 0.0  # friction alone holds it
    on, off = _solver(rig, 0.8), _solver(rig, 0.8)
    off.stall_iterations = None
    eq0 = initial_equilibrium(on, q_ref, np.zeros(3), np.eye(3))
    dq = np.zeros(rig.n_joints)
    dq[[1, 3]] = [0.001, -0.001]
    a, b = on.step(q_ref + dq, eq0), off.step(q_ref + dq, eq0)
    assert a.converged and b.converged and a.iterations == b.iterations
    np.testing.assert_array_equal(a.position_m, b.position_m)
    for s in (on, off):
        s.law.friction_mu = 0.05
    a = on.step(q_ref + dq, eq0, check=False)
    b = off.step(q_ref + dq, eq0, check=False)
    assert not a.converged and not b.converged
    assert b.iterations == off.max_iterations
    assert a.iterations < 0.5 * off.max_iterations, a.history


def test_the_tangent_predictor_takes_a_planning_rate_step_whole() -> None:
    """Baxter lifting the box in 25 Hz steps (the planner's rate, 0.008 rad a joint a
    step): started from the tangent predictor most steps converge whole, while from
    the plain start they stall and are bisected — fewer solves and residuals for the
    same motion, every state converged either way."""
    from wamqp.config import data_dir, load_config
    from wamqp.sim.quasistatic import QuasiStaticSim

    cfg = load_config(data_dir() / "spatial" / "baxter_box.toml")
    new = QuasiStaticSim(cfg)
    old = QuasiStaticSim(cfg, robot=new.robot)
    old.solver.predict = False
    lift = np.zeros(14)
    lift[[1, 8]] = -0.2
    counts = []
    for sim in (new, old):
        solve, log = sim.solver.solve, []

        def counting(*a, _solve=solve, _log=log, **kw):
            eq = _solve(*a, **kw)
            _log.append(len(eq.history))
            return eq

        sim.solver.solve = counting
        for _ in range(10):
            assert sim.step(lift, 0.04).residual < 1e-7
        counts.append(log)
    start_z = QuasiStaticSim(cfg, robot=new.robot).state.position_m[2]
    assert new.state.position_m[2] > start_z + 0.005  # it did lift
    assert len(counts[0]) < len(counts[1]) and sum(counts[0]) < 0.8 * sum(counts[1]), counts


def test_cross3_is_numpys_cross() -> None:
    """The written-out cross product of the residual and the frames: ``np.cross`` on
    stacks, on a single vector against a stack and on two vectors."""
    from wamqp.model.primitives import cross3

    rng = np.random.default_rng(3)
    u, v, w = rng.normal(size=(8, 3)), rng.normal(size=(8, 3)), rng.normal(size=3)
    np.testing.assert_allclose(cross3(u, v), np.cross(u, v), atol=1e-15)
    np.testing.assert_allclose(cross3(w, v), np.cross(w, v), atol=1e-15)
    np.testing.assert_allclose(cross3(u, w), np.cross(u, w), atol=1e-15)
    np.testing.assert_allclose(cross3(w, 2 * w + 1), np.cross(w, 2 * w + 1), atol=1e-15)
    stack = rng.normal(size=(4, 5, 3))
    np.testing.assert_allclose(cross3(stack, w), np.cross(stack, w), atol=1e-15)
