"""Obstacle geometry against brute-force sampling; parsing; self-collision; validity."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from wamqp.config import SceneConfig, default_config_path, parse_config
from wamqp.exceptions import ConfigError, InvalidMessageError
from wamqp.model.equilibrium import Equilibrium
from wamqp.model.robot import RobotModel
from wamqp.planner.obstacles import (
    DiscObstacle,
    DiscSpec,
    ObstacleSpec,
    PolygonObstacle,
    PolygonSpec,
    capsules_obstacle_distance,
    chain_ids,
    clearance,
    disc_obstacle_distance,
    parse_obstacle,
    parse_obstacles,
    point_polygon_signed_distance,
    segment_polygon_distance,
    segment_segment_distance,
    self_collision_pairs,
)
from wamqp.planner.validity import StateChecker
from wamqp.service import protocol as wire

RNG = np.random.default_rng(12345)


def _sample_segment(a: np.ndarray, b: np.ndarray, n: int = 2001) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return a + t * (b - a)


def _sample_polygon_boundary(v: np.ndarray, n: int = 2001) -> np.ndarray:
    return np.vstack([_sample_segment(v[i], v[(i + 1) % len(v)], n) for i in range(len(v))])


def _inside_convex(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    e = np.roll(v, -1, axis=0) - v
    rel = p[:, None, :] - v[None, :, :]
    cross = e[None, :, 0] * rel[:, :, 1] - e[None, :, 1] * rel[:, :, 0]
    return np.all(cross >= 0, axis=1)


def _random_convex(center: np.ndarray, scale: float) -> np.ndarray:
    ang = np.sort(RNG.uniform(0, 2 * np.pi, 6))
    rad = RNG.uniform(0.5, 1.0, 6) * scale
    pts = center + np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=1)
    # convex hull (gift wrapping, CCW)
    hull: list[np.ndarray] = []
    start = pts[np.argmin(pts[:, 0])]
    p = start
    while True:
        hull.append(p)
        q = pts[0] if not np.allclose(pts[0], p) else pts[1]
        for r in pts:
            cr = (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])
            if cr < 0:
                q = r
        p = q
        if np.allclose(p, start):
            break
    return np.array(hull)


def test_segment_segment_distance_matches_sampling() -> None:
    for _ in range(40):
        a, b, c, d = (RNG.uniform(-1, 1, 2) for _ in range(4))
        sa, sc = _sample_segment(a, b, 401), _sample_segment(c, d, 401)
        brute = np.min(np.linalg.norm(sa[:, None, :] - sc[None, :, :], axis=2))
        got = float(segment_segment_distance(a[None], b[None], c[None], d[None])[0])
        assert got == pytest.approx(brute, abs=3e-3)
        assert got <= brute + 1e-12  # sampling can only overestimate


def test_crossing_segments_have_zero_distance() -> None:
    got = segment_segment_distance(np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]]),
                                   np.array([[0.0, -1.0]]), np.array([[0.0, 1.0]]))
    assert got[0] == 0.0


def test_point_polygon_signed_distance_matches_sampling() -> None:
    v = _random_convex(np.zeros(2), 0.5)
    boundary = _sample_polygon_boundary(v)
    p = RNG.uniform(-1, 1, (300, 2))
    brute = np.min(np.linalg.norm(p[:, None, :] - boundary[None, :, :], axis=2), axis=1)
    brute = np.where(_inside_convex(p, v), -brute, brute)
    got = point_polygon_signed_distance(p, v)
    np.testing.assert_allclose(got, brute, atol=2e-3)
    assert np.all(np.sign(got[np.abs(brute) > 3e-3]) == np.sign(brute[np.abs(brute) > 3e-3]))


def test_segment_polygon_distance_matches_sampling() -> None:
    v = _random_convex(np.zeros(2), 0.4)
    boundary = _sample_polygon_boundary(v, 301)
    for _ in range(40):
        a, b = RNG.uniform(-1, 1, 2), RNG.uniform(-1, 1, 2)
        s = _sample_segment(a, b, 401)
        overlap = bool(_inside_convex(s, v).any())
        brute = 0.0 if overlap else float(
            np.min(np.linalg.norm(s[:, None, :] - boundary[None, :, :], axis=2)))
        got = float(segment_polygon_distance(a[None], b[None], v)[0])
        assert got == pytest.approx(brute, abs=4e-3)
        if overlap:
            assert got == 0.0


def test_capsule_and_disc_distances_match_sampling() -> None:
    disc = DiscObstacle(np.array([0.1, 0.2]), 0.05)
    poly = PolygonObstacle(_random_convex(np.array([-0.2, 0.1]), 0.1))
    a = RNG.uniform(-0.5, 0.5, (30, 2))
    b = a + RNG.uniform(-0.2, 0.2, (30, 2))
    r = RNG.uniform(0.01, 0.03, 30)
    dd = capsules_obstacle_distance(a, b, r, disc)
    dp = capsules_obstacle_distance(a, b, r, poly)
    boundary = _sample_polygon_boundary(poly.vertices_m, 301)
    for i in range(30):
        s = _sample_segment(a[i], b[i], 401)
        brute_d = np.min(np.linalg.norm(s - disc.center_m, axis=1)) - r[i] - disc.radius_m
        assert dd[i] == pytest.approx(brute_d, abs=1e-3)
        if not _inside_convex(s, poly.vertices_m).any():
            brute_p = np.min(np.linalg.norm(s[:, None] - boundary[None], axis=2)) - r[i]
            assert dp[i] == pytest.approx(brute_p, abs=3e-3)
        else:
            assert dp[i] == pytest.approx(-r[i])
    # held disc
    c = np.array([0.0, 0.0])
    assert disc_obstacle_distance(c, 0.1, disc) == pytest.approx(np.hypot(0.1, 0.2) - 0.15)
    inside = poly.vertices_m.mean(axis=0)
    assert disc_obstacle_distance(inside, 0.01, poly) < -0.01


def test_parse_obstacles_orients_polygons() -> None:
    obs = parse_obstacles([
        {"shape": "disc", "center_m": [0.1, 0.2], "radius_m": 0.01},
        {"shape": "polygon", "vertices_m": [[0, 0], [0, 1], [1, 1], [1, 0]]},  # clockwise
    ])
    assert isinstance(obs[0], DiscObstacle) and obs[0].radius_m == 0.01
    assert isinstance(obs[1], PolygonObstacle)
    v = obs[1].vertices_m
    area2 = float(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(np.roll(v[:, 0], -1), v[:, 1]))
    assert area2 > 0  # re-ordered counter-clockwise
    assert parse_obstacle(obs[0].to_dict()).to_dict() == obs[0].to_dict()
    assert parse_obstacle(obs[1].to_dict()).to_dict() == obs[1].to_dict()


@pytest.mark.parametrize(("data", "field"), [
    ({"shape": "disc", "center_m": [0, 0], "radius_m": -1}, "obstacles.0.radius_m"),
    ({"shape": "disc", "center_m": [0, float("nan")], "radius_m": 1}, "obstacles.0.center_m.1"),
    ({"shape": "disc", "radius_m": 1}, "obstacles.0.center_m"),
    ({"shape": "disc", "center_m": [0, 0], "radius_m": 1, "colour": "red"}, "obstacles.0.colour"),
    ({"shape": "blob"}, "obstacles.0"),  # the message names 'shape' and its values
    ({"type": "disc", "center_m": [0, 0], "radius_m": 1}, "obstacles.0"),  # the key is shape
    ({"shape": "polygon", "vertices_m": [[0, 0], [1, 0]]}, "obstacles.0.vertices_m"),
    ({"shape": "polygon", "vertices_m": [[0, 0], [2, 0], [1, 0.2], [1, 1]]},
     "obstacles.0.vertices_m"),  # not convex
    ({"shape": "polygon", "vertices_m": [[0, 0], [1, 0], [2, 0]]}, "obstacles.0.vertices_m"),
    ({"shape": "polygon", "vertices_m": [[0, 0], [1, 0], [1]]}, "obstacles.0.vertices_m.2"),
])
def test_parse_errors_name_the_field(data: dict, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_obstacles([data])
    assert exc.value.field == field
    # the same schema, the same path: on the wire (goal message) and in a scene file
    with pytest.raises(InvalidMessageError) as wire_exc:
        wire.decode(wire.GoalRequest, json.dumps({"object": [0.0, 0.3, 0.0],
                                                  "obstacles": [data]}))
    assert wire_exc.value.field == field
    scene = tomllib.loads(default_config_path().read_text())
    with pytest.raises(ConfigError) as cfg_exc:
        parse_config({**scene, "obstacles": [data]}, default_config_path().parent)
    assert cfg_exc.value.field == field


def test_one_obstacle_schema_for_wire_config_and_planner() -> None:
    """The wire's obstacle models and the scene config's are the planner's own schema,
    and each builds the planner's geometry."""
    assert wire.DiscObstacle is DiscSpec and wire.PolygonObstacle is PolygonSpec
    assert SceneConfig.model_fields["obstacles"].annotation == list[ObstacleSpec]
    table = {"shape": "polygon", "vertices_m": [[0, 0], [0, 1], [1, 1], [1, 0]]}
    req = wire.decode(wire.GoalRequest, json.dumps({"object": [0.0, 0.3, 0.0],
                                                    "obstacles": [table]}))
    assert req.obstacles is not None
    from_wire = req.obstacles[0].geometry()
    from_dict = parse_obstacle(table)
    assert isinstance(from_wire, PolygonObstacle)
    np.testing.assert_array_equal(from_wire.vertices_m, from_dict.vertices_m)
    # the wire format is unchanged: a decoded obstacle encodes back to the same keys
    again = json.loads(wire.encode(req))["obstacles"][0]
    assert set(again) == {"shape", "vertices_m"} and again["shape"] == "polygon"


def test_chains_and_self_collision(robot: RobotModel, grasp: Equilibrium) -> None:
    chains = chain_ids(list(robot.model.parents), [c.joint_id for c in robot.capsules])
    # the default system: two arms of three links
    assert len(set(chains.tolist())) == 2
    pairs = self_collision_pairs(chains)
    assert len(pairs) == 9
    assert all(chains[i] != chains[j] for i, j in pairs)
    kin = grasp.kinematics
    cl = clearance(kin.seg_a_m, kin.seg_b_m, robot.radius_m, grasp.object_pose[:2], 0.12, [],
                   pairs)
    assert np.isinf(cl.links_m) and np.isinf(cl.object_m)
    # brute force: min over sampled capsule axes of the two arms
    i, j = pairs[:, 0], pairs[:, 1]
    brute = min(
        float(np.min(np.linalg.norm(
            _sample_segment(kin.seg_a_m[a], kin.seg_b_m[a], 401)[:, None]
            - _sample_segment(kin.seg_a_m[b], kin.seg_b_m[b], 401)[None], axis=2)))
        - robot.radius_m[a] - robot.radius_m[b]
        for a, b in zip(i, j, strict=True))
    assert cl.self_m == pytest.approx(brute, abs=1e-3)
    assert cl.what == "self"
    # fold arm b's third link onto arm a: self-collision becomes negative
    seg_b = kin.seg_b_m.copy()
    seg_b[5] = kin.seg_a_m[2]
    cl2 = clearance(kin.seg_a_m, seg_b, robot.radius_m, grasp.object_pose[:2], 0.12, [], pairs)
    assert cl2.self_m < 0


def test_state_checker(cfg: SceneConfig, robot: RobotModel, grasp: Equilibrium) -> None:
    grasp_contacts = grasp.forces_n[:, 0] >= cfg.grasp.force_min_n
    free = StateChecker(cfg, robot, [], 0.002, grasp_contacts)
    v = free.check(grasp)
    assert v.ok, v.reason
    # an obstacle 1 mm above the object's top: clearance 1 mm < d_safe 2 mm
    top = grasp.object_pose[:2] + np.array([0.0, cfg.object.radius_m + 0.011])
    blocked = StateChecker(cfg, robot, [DiscObstacle(top, 0.01)], 0.002, grasp_contacts)
    v = blocked.check(grasp)
    assert not v.ok and "clearance" in v.reason and v.clearance.what == "object"
    assert v.clearance.object_m == pytest.approx(0.001, abs=1e-9)
    ok_far = StateChecker(cfg, robot, [DiscObstacle(top, 0.01)], 0.0005, grasp_contacts)
    assert ok_far.check(grasp).ok
    # forces outside the window
    import copy

    crushed = copy.deepcopy(grasp)
    crushed.forces_n[np.argmax(crushed.forces_n[:, 0]), 0] = cfg.grasp.force_max_n + 1.0
    v = free.check(crushed)
    assert not v.ok and "normal force" in v.reason
    loose = copy.deepcopy(grasp)
    loose.forces_n[np.nonzero(grasp_contacts)[0][0], 0] = 0.5 * cfg.grasp.force_min_n
    v = free.check(loose)
    assert not v.ok and "grasp lost" in v.reason
    loose.residual = 5.0  # unconverged: the lost contact is its symptom, not the reason
    v = free.check(loose)
    assert not v.ok and v.reason.startswith("plant equilibrium not converged"), v.reason
    bent = copy.deepcopy(grasp)
    bent.q_rad[0] = robot.q_max_rad[0] + 0.01
    v = free.check(bent)
    assert not v.ok and v.reason == "joint limit"
