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
