"""The spatial default scene (Baxter hugging a 2 kg box): config keys, the load-time
grasp check, the grasp search and ``wamqp grasp`` on it."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from wamqp.config import data_dir, load_config, parse_config
from wamqp.exceptions import ConfigError
from wamqp.grasp_cli import main as grasp_main
from wamqp.model.primitives import object_inertia
from wamqp.model.robot import load_robot
from wamqp.model.spatial_grasp import MIN_CONTACTS, find_spatial_grasp, spatial_grasp_report
from wamqp.model.spatial_maps import friction_pyramid

SCENE = data_dir() / "spatial" / "baxter_box.toml"
#: The shipped grasp's touching links: each arm's forearm and wrist, so that every joint
#: is upstream of a contact (docs/scenes.md, "Finding the grasp").
HUG = ["left_upper_forearm_visual", "left_wrist", "right_upper_forearm_visual", "right_wrist"]


def _data() -> dict:
    return tomllib.loads(SCENE.read_text())


def _parse(data: dict, check_grasp: bool = True):
    return parse_config(data, base_dir=SCENE.parent, check_grasp=check_grasp)


@pytest.fixture(scope="module")
def cfg():
    return load_config(SCENE)  # runs the load-time grasp check


def test_the_shipped_grasp_holds_the_box(cfg) -> None:
    robot = load_robot(cfg, spatial=True)
    assert robot.n_joints == 14 and cfg.dimension == 3
    rep = spatial_grasp_report(cfg, robot, np.asarray(cfg.grasp.q_init_rad))
    assert rep.ok, rep.problems
    assert len(rep.touching) >= MIN_CONTACTS
    eq = rep.equilibrium
    fn = eq.forces_n[eq.touching, 0]
    assert np.all((fn >= cfg.grasp.force_min_n) & (fn <= cfg.grasp.force_max_n))
    mu_s = (1 - cfg.controller.friction_margin) * cfg.contacts.friction_mu
    A = friction_pyramid(cfg.contacts.friction_pyramid_facets, mu_s)
    assert np.all(eq.forces_n[eq.touching] @ A.T <= 0.0)
    # the contacts carry the 2 kg box: total contact force = −weight
    world = np.einsum("kab,ka->b", eq.geometry.frame, eq.forces_n)
    np.testing.assert_allclose(world, [0.0, 0.0, 2.0 * 9.81], atol=1e-7)
    assert 0.0 < 0.40 - eq.position_m[2] < 0.01  # it sagged, by less than a centimetre
    assert rep.h_condition < 100.0
    # forearm + wrist: the sticking links leave every object direction squeeze-free
    assert rep.free_directions == 6


def test_box_inertia_defaults_to_the_uniform_solid(cfg) -> None:
    m, (a, b, c) = 2.0, (0.30, 0.40, 0.30)
    np.testing.assert_allclose(object_inertia(cfg.object),
                               m / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b]))


def test_placeholder_grasp_fails_at_load_naming_the_key() -> None:
    data = _data()
    data["grasp"]["q_init_rad"] = [0.0] * 14
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field == "grasp.q_init_rad"
    assert "does not settle" in str(err.value) and "wamqp grasp" in str(err.value)


def test_too_little_friction_fails_the_pyramid_check() -> None:
    data = _data()
    data["contacts"]["friction_mu"] = 0.25  # μ_s cos(π/8) f_n ≈ 3.7 N < the 6 N needed
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field == "grasp.q_init_rad"
    assert "friction pyramid" in str(err.value) or "does not settle" in str(err.value)


@pytest.mark.parametrize(("edit", "field"), [
    (lambda d: d["object"].update(shape="disc"), "object.shape"),
    (lambda d: d["object"].update(pose_init=[0.5, 0.0, 0.4]), "object.pose_init"),
    (lambda d: d["object"].update(pose_init=[0.5, 0, 0.4, 2.0, 0, 0, 0]), "object.pose_init"),
    (lambda d: d["object"].update(wrench_ext=[0.0, 0.0, 0.0]), "object.wrench_ext"),
    (lambda d: d["object"].pop("size_m"), "object"),
    (lambda d: d["contacts"].update(friction_pyramid_facets=3),
     "contacts.friction_pyramid_facets"),
    (lambda d: d["robot"]["locked_joints"].update(head_tilt=0.0), "robot.locked_joints.head_tilt"),
    (lambda d: d["robot"]["locked_joints"].pop("head_pan"), "grasp.q_init_rad"),
])
def test_bad_spatial_keys_are_named(edit, field) -> None:
    data = _data()
    edit(data)
    with pytest.raises(ConfigError) as err:
        _parse(data, check_grasp=False)
    assert err.value.field == field


def test_planar_scene_with_a_spatial_urdf_names_dimension() -> None:
    data = _data()
    data["dimension"] = 2
    data["object"] = {"shape": "disc", "radius_m": 0.15, "pose_init": [0.55, 0.0, 0.0]}
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field == "dimension"


def test_grasp_search_finds_the_hug_from_a_rough_start() -> None:
    data = _data()
    rough = [-0.8, -0.4, 0.0, 1.0, 0.0, 0.0, 0.0]  # arms forward, elbows bent 1 rad
    data["grasp"]["q_init_rad"] = rough + list(np.multiply(rough, [-1, 1, -1, 1, -1, 1, -1]))
    cfg = _parse(data, check_grasp=False)
    robot = load_robot(cfg, spatial=True)
    # the shipped grasp was accepted at seeded start 13 (the rough start is only the first)
    found = find_spatial_grasp(cfg, robot, HUG, max_starts=13)
    assert found.report.ok and sorted(found.report.touching) == sorted(HUG)
    assert found.report.free_directions == 6
    # the same grasp to 10 µrad: the least squares' minimum is flat to a few µrad along
    # one wrist joint (the box closed form's 24-point rewrite, equal to rounding, moved
    # the found q_init by 2.4e-6 rad there)
    np.testing.assert_allclose(found.q_init_rad, load_config(SCENE).grasp.q_init_rad,
                               atol=1e-5)


def test_cli_writes_a_scene_that_loads(tmp_path: Path, capsys) -> None:
    out = tmp_path / "baxter.toml"
    assert grasp_main(["--config", str(SCENE), "--links", *HUG, "--max-starts", "1",
                       "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "friction pyramid use" in text and "f_t2 [N]" in text
    assert "squeeze-free object directions = 6 of 6" in text
    assert load_config(out).robot.urdf.startswith("package://")
    assert grasp_main(["--config", str(SCENE), "--links", "left_wrist"]) == 1
    assert "need at least 4 links" in capsys.readouterr().err
    assert grasp_main(["--config", str(SCENE), "--links", *HUG, "--preload-n", "90"]) == 2
    assert "--preload-n" in capsys.readouterr().err


def test_planar_only_consumers_refuse_a_spatial_scene_by_name(cfg) -> None:
    with pytest.raises(ConfigError) as err:
        load_robot(cfg)  # what the plants, the planner and the service call
    assert err.value.field == "dimension"


def test_service_entry_points_serve_a_spatial_scene_on_protocol_v2(cfg) -> None:
    # the daemon and the sim bridge take a spatial scene (protocol version 2); the
    # served end to end runs are tests/test_service_spatial.py
    from wamqp.service import protocol as wire
    from wamqp.service.bridge import BridgeOptions
    from wamqp.service.sim_bridge import _quasistatic

    assert wire.messages(cfg.dimension) is wire.SPATIAL
    assert BridgeOptions(dimension=cfg.dimension).dimension == 3
    st = _quasistatic(cfg).measure(0.0)
    assert st.object_pose.shape == (7,)
    assert st.contact_forces_n.shape == (len(cfg.contacts.links), 3)


def test_open_loop_lift_moves_the_box_as_m_predicts(cfg) -> None:
    """Servo references stepped along a (damped) M⁺ lift: the 3-D statics follow, the box
    rises as the summed M-predictions say and stays inside the friction pyramid.
    No force regulation: the squeeze slackens as it rises (the QP's job, issue 11)."""
    from wamqp.model.grasp import weighted_pinv
    from wamqp.model.spatial_grasp import nominal_pose, object_geometry
    from wamqp.model.spatial_maps import sticking_maps_at
    from wamqp.model.spatial_statics import (
        SpatialStaticSolver,
        initial_equilibrium,
        spatial_contact_law,
    )

    robot = load_robot(cfg, spatial=True)
    geom = object_geometry(cfg, robot)
    solver = SpatialStaticSolver(robot, geom, spatial_contact_law(cfg))
    q_ref = np.asarray(cfg.grasp.q_init_rad, dtype=float).copy()
    eq = initial_equilibrium(solver, q_ref, *nominal_pose(cfg))
    c = cfg.contacts
    stiff = (c.normal_stiffness_n_per_m, c.tangential_stiffness_n_per_m,
             cfg.robot.joint_stiffness_nm_per_rad)
    mu_s = (1 - cfg.controller.friction_margin) * c.friction_mu
    A = friction_pyramid(c.friction_pyramid_facets, mu_s)
    z0, predicted = eq.position_m[2], 0.0
    for _ in range(8):
        maps, _ = sticking_maps_at(robot, geom, eq.q_rad, eq.position_m, eq.rotation, *stiff)
        # damped: the box's fore-aft translation is nearly uncontrollable in this grasp
        # (smallest singular value of M 0.006 m/rad), an exact inverse would open the arms
        dq = weighted_pinv(maps.M, np.eye(robot.n_joints), 1e-3) @ [0, 0, 4e-4, 0, 0, 0]
        predicted += float((maps.M @ dq)[2])
        q_ref = q_ref + dq
        eq = solver.solve(q_ref, eq, q0=eq.q_rad + dq, position0=eq.position_m,
                          rotation0=eq.rotation)
        assert np.all(eq.forces_n[eq.touching] @ A.T <= 0.0)
    assert np.count_nonzero(eq.touching) == 4
    assert predicted > 2e-3
    np.testing.assert_allclose(eq.position_m[2] - z0, predicted, rtol=0.15)  # measured 0.4 %
