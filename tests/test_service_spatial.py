"""Spatial scenes served: protocol version 2 and the daemon, bridge and CLI on it.

The first part is pure unit tests of the version 2 messages (pose = position + unit
quaternion ``[x, y, z, qw, qx, qy, qz]`` on the wire, forces ``[f_n, f_t1, f_t2]``,
spheres / boxes / capsules): the spatial counterparts of tests/test_protocol.py's
malformed messages, and of the daemon parts' tests (intake, goals, status, plan replies).
The second part runs ``wamqp daemon`` and ``wamqp sim`` on the Baxter scene
(config/spatial/baxter_box.toml) as processes on a fresh loopback port (scouting off),
every wait for its event with a generous bound; every process is stopped by its handle.
"""

from __future__ import annotations

import json
import math
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from service_helpers import CFG, KEYS, PY, SPATIAL_SCENE, WAIT_S, Rig, lift, wait_for

from wamqp.config import load_config
from wamqp.control.types import Diagnostics, Goal, RobotState
from wamqp.exceptions import InvalidGoalError, InvalidJointsError, InvalidMessageError
from wamqp.planner.obstacles import parse_spatial_obstacles, pose_from_wire, pose_to_wire
from wamqp.service import protocol as wire
from wamqp.service.goals import ObjectClearance, goal_from_request
from wamqp.service.intake import StateIntake, parse_state
from wamqp.service.planning import plan_reply
from wamqp.service.status import status_msg

SCFG = load_config(SPATIAL_SCENE)
SKEYS = wire.Keys(SCFG.robot.name)
#: The scene's nominal pose on the wire (internal (x, y, z, qx, qy, qz, qw) → wire order).
HOME = pose_to_wire(SCFG.object.pose_init)
Q14 = [float(v) for v in SCFG.grasp.q_init_rad]


def _field(model: type, payload: bytes | str) -> tuple[str | None, str, str]:
    with pytest.raises(InvalidMessageError) as info:
        wire.decode(model, payload)
    return info.value.field, str(info.value), info.value.code.value


def _goal(**fields: object) -> bytes:
    return json.dumps({"version": 2, **fields}, allow_nan=True).encode()


# ------------------------------------------------------------------------- poses


def test_the_wire_order_is_scalar_first_and_converts_in_one_place() -> None:
    internal = np.array([0.5, 0.1, 0.4, 0.1, 0.2, 0.3, math.sqrt(1 - 0.14)])
    wire_pose = pose_to_wire(internal)
    assert wire_pose[3] == internal[6] and wire_pose[4:] == list(internal[3:6])
    np.testing.assert_array_equal(pose_from_wire(wire_pose), internal)
    req = wire.decode(wire.GoalRequestV2, _goal(object=wire_pose))
    np.testing.assert_allclose(req.object_pose(), internal, rtol=0, atol=1e-15)


def test_a_nearly_unit_quaternion_is_renormalised_beyond_it_refused() -> None:
    tol = wire.QUATERNION_TOLERANCE
    near = [0.55, 0.0, 0.4, 0.7071, 0.0, 0.0, 0.7071]  # typed by hand: ‖q‖ ≈ 0.99999
    req = wire.decode(wire.GoalRequestV2, _goal(object=near))
    assert abs(np.linalg.norm(req.object[3:]) - 1.0) < 1e-15
    np.testing.assert_allclose(req.object[3:], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)])
    for norm in (1.0 + 2 * tol, 1.0 - 2 * tol, 2.0, 0.0):
        bad = [0.55, 0.0, 0.4, norm, 0.0, 0.0, 0.0]
        field, text, code = _field(wire.GoalRequestV2, _goal(object=bad))
        assert (field, code) == ("object", "invalid_goal"), text
        assert "quaternion" in text and "norm" in text


# ------------------------------------------------------------------------- round trips


def test_v2_state_round_trip() -> None:
    msg = wire.StateMsgV2(version=2, seq=3, stamp_s=0.25, q=Q14, object=HOME,
                          forces=[[20.0, 1.0, -0.5]] * 6)
    raw = wire.encode(msg)
    assert json.loads(raw)["version"] == 2
    assert wire.decode(wire.StateMsgV2, raw) == msg


@pytest.mark.parametrize("model,kwargs", [
    (wire.StateMsgV2, dict(seq=0, stamp_s=0.0, q=Q14)),
    (wire.GoalRequestV2, dict(object=HOME, tolerance_angle_rad=0.05)),
    (wire.PlanReplyV2, dict(planning_time_s=0.1, waypoints=[dict(
        object=HOME, tolerance_q_rad=0.02, tolerance_pos_m=0.003, tolerance_angle_rad=0.03)])),
    (wire.StatusMsgV2, dict(stamp_s=1.0, forces=[[1.0, 0.0, 0.0]], object=HOME)),
    (wire.CmdMsg, dict(seq=1, stamp_s=1.0, state_seq=0, dq=[0.0] * 14, mode="hold")),
    (wire.GoalReply, dict(goal_id="a", state="accepted")),
    (wire.CancelRequest, dict()),
    (wire.CancelReply, dict(goal_id="a", state="canceling")),
    (wire.ErrorReply, dict(error_code="invalid_goal", message="object: bad", field="object")),
    (wire.StatusRequest, dict(id="a")),
    (wire.EventMsg, dict(stamp_s=1.0, code="x", message="y")),
])
def test_every_v2_message_carries_version_2(model: type, kwargs: dict) -> None:
    msg = model(version=2, **kwargs)
    raw = wire.encode(msg)
    assert json.loads(raw)["version"] == 2
    assert wire.decode(model, raw) == msg


def test_goal_with_spatial_obstacles_round_trip() -> None:
    obstacles = [
        {"shape": "sphere", "center_m": [0.9, 0.0, 0.4], "radius_m": 0.05},
        {"shape": "box", "pose": [0.9, 0.3, 0.1, 1, 0, 0, 0], "size_m": [0.6, 0.6, 0.05]},
        {"shape": "capsule", "pose": [0.9, -0.3, 0.8, 0.7071068, 0.7071068, 0, 0],
         "length_m": 0.5, "radius_m": 0.03},
    ]
    req = wire.decode(wire.GoalRequestV2, _goal(object=HOME, obstacles=obstacles))
    assert wire.decode(wire.GoalRequestV2, wire.encode(req)) == req
    assert [type(o) for o in req.obstacles] == [
        wire.SphereObstacle, wire.BoxObstacle, wire.CapsuleObstacle]
    # the schema is the planner's input and the scene files' too
    assert parse_spatial_obstacles(obstacles) == list(req.obstacles)


def test_encode_cmd_writes_the_scene_version() -> None:
    raw = wire.encode_cmd(seq=0, stamp_s=1.0, state_seq=0, dq=[0.0] * 14, mode="hold",
                          version=2)
    assert wire.decode(wire.CmdMsg, raw).version == 2


# ------------------------------------------------------------------------- versions


@pytest.mark.parametrize("model,payload", [
    # a planar message at a spatial daemon: missing or wrong version, whatever its shape
    (wire.GoalRequestV2, b'{"object": [0.55, 0.0, 0.4]}'),
    (wire.GoalRequestV2, b'{"version": 1, "object": [0.55, 0.0, 0.4]}'),
    (wire.GoalRequestV2, b'{"version": 1, "object": [0.55, 0.0, 0.4, 1, 0, 0, 0]}'),
    (wire.StateMsgV2, b'{"seq": 0, "stamp_s": 0, "q": [0], "object": [0, 0, 0]}'),
    (wire.StateMsgV2, b'{"version": 1, "seq": 0, "stamp_s": 0, "q": [0]}'),
    # a spatial message at a planar daemon
    (wire.GoalRequest, b'{"version": 2, "object": [0.55, 0, 0.4, 1, 0, 0, 0]}'),
    (wire.StateMsg, b'{"version": 2, "seq": 0, "stamp_s": 0, "q": [0]}'),
    (wire.CmdMsg, b'{"version": 3, "seq": 0, "stamp_s": 0, "state_seq": 0, "dq": [0], '
                  b'"mode": "hold"}'),
])
def test_a_message_of_the_wrong_version_names_version(model: type, payload: bytes) -> None:
    field, text, code = _field(model, payload)
    assert (field, code) == ("version", "unsupported_version"), text


def test_scene_message_sets() -> None:
    assert wire.messages(2) is wire.PLANAR and wire.messages(3) is wire.SPATIAL
    assert wire.messages(SCFG.dimension).state is wire.StateMsgV2
    assert wire.messages(CFG.dimension).state is wire.StateMsg  # v1: the model it was
    planar = wire.StatusMsg(stamp_s=1.0, object=[0.0, 0.3, 0.1])
    spatial = wire.StatusMsgV2(stamp_s=1.0, object=HOME)
    assert type(wire.decode_status(wire.encode(planar))) is wire.StatusMsg
    assert type(wire.decode_status(wire.encode(spatial))) is wire.StatusMsgV2


# ------------------------------------------------------------------------- malformed



def _o(extra: str) -> str:
    """A version 2 goal to the pose 1 cm above the grasp with ``extra`` keys."""
    return '{"version": 2, "object": [0.55, 0.0, 0.41, 1, 0, 0, 0], ' + extra + "}"

MALFORMED_GOALS = [
    (b'{"version": 2, "object": [0.55', "<payload>"),
    (b'{"version": 2}', "q"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.41]}', "object"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.41, 1, 0, 0]}', "object"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.41, 1, 0, 0, 0, 0]}', "object"),
    (b'{"version": 2, "object": [0.55, 0.0, NaN, 1, 0, 0, 0]}', "object.2"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.41, 1, Infinity, 0, 0]}', "object.4"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.41, 2, 0, 0, 0]}', "object"),
    (b'{"version": 2, "object": [0.55, 0.0, 0.41, 0, 0, 0, 0]}', "object"),
    (b'{"version": 2, "q": [1, NaN]}', "q.1"),
    (_o('"colour": "red"'), "colour"),
    # version 1's angle tolerance is not a version 2 key
    (_o('"tolerance_theta_rad": 0.1'), "tolerance_theta_rad"),
    (_o('"tolerance_angle_rad": -1'), "tolerance_angle_rad"),
    (_o('"tolerance_pos_m": NaN'), "tolerance_pos_m"),
    (_o('"obstacles": [{"shape": "disc", "center_m": [0, 0], '
        '"radius_m": 0.1}]'), "obstacles.0"),
    (_o('"obstacles": [{"shape": "sphere", "center_m": [0, 0], '
        '"radius_m": 0.1}]'), "obstacles.0.center_m"),
    (_o('"obstacles": [{"shape": "sphere", "center_m": [0, 0, NaN], '
        '"radius_m": 0.1}]'), "obstacles.0.center_m.2"),
    (_o('"obstacles": [{"shape": "sphere", "center_m": [0, 0, 0], '
        '"radius_m": 0}]'), "obstacles.0.radius_m"),
    (_o('"obstacles": [{"shape": "box", "pose": [0, 0, 0, 3, 0, 0, 0], '
        '"size_m": [1, 1, 1]}]'), "obstacles.0.pose"),
    (_o('"obstacles": [{"shape": "box", "pose": [0, 0, 0, 1, 0, 0, 0], '
        '"size_m": [1, -1, 1]}]'), "obstacles.0.size_m.1"),
    (_o('"obstacles": [{"shape": "capsule", "pose": [0, 0, 0, 1, 0, 0, 0], '
        '"radius_m": 0.1}]'), "obstacles.0.length_m"),
    (_o('"obstacles": [{"shape": "capsule", "pose": [0, 0, 0, 1, 0, 0, 0], '
        '"radius_m": 0.1, "length_m": 1, "colour": 2}]'), "obstacles.0.colour"),
]


@pytest.mark.parametrize("payload,field", MALFORMED_GOALS)
def test_malformed_v2_goal_names_its_field(payload: bytes | str, field: str) -> None:
    got, text, code = _field(wire.GoalRequestV2, payload)
    assert got == field, text
    assert text.startswith(f"{field}: ")
    assert code == ("invalid_joints" if field.startswith("q") else
                    "invalid_message" if field == "<payload>" else "invalid_goal")


_S = b'{"version": 2, "seq": 0, "stamp_s": 0, "q": [0]'
MALFORMED_STATES = [
    (_S + b', "object": [0, 0, 0]}', "object"),
    (_S + b', "object": [0, 0, 0, 1, 0, 0, 0, 0]}', "object"),
    (_S + b', "object": [0, 0, 0, 0.5, 0, 0, 0]}', "object"),
    (_S + b', "object": [0, 0, 0, NaN, 0, 0, 0]}', "object.3"),
    (_S + b', "forces": [[1, 2]]}', "forces.0"),
    (_S + b', "forces": [[1, 2, 3, 4]]}', "forces.0"),
    (_S + b', "forces": [[1, 2, NaN]]}', "forces.0.2"),
    (_S + b', "temperature": 3}', "temperature"),
    (b'{"version": 2, "seq": 0, "stamp_s": 0}', "q"),
    (b'{"version": 2, "seq": -1, "stamp_s": 0, "q": [0]}', "seq"),
]


@pytest.mark.parametrize("payload,field", MALFORMED_STATES)
def test_malformed_v2_state_names_its_field(payload: bytes, field: str) -> None:
    assert _field(wire.StateMsgV2, payload)[0] == field


# ------------------------------------------------------------------------- daemon parts


def test_parse_state_v2_gives_wamqp_order_and_checks_sizes() -> None:
    internal = np.asarray(SCFG.object.pose_init, dtype=float)
    raw = wire.encode(wire.StateMsgV2(version=2, seq=0, stamp_s=0.0, q=Q14, object=HOME,
                                      forces=[[20.0, 1.0, 2.0]] * 6))
    s = parse_state(raw, n_joints=14, n_links=6, model=wire.StateMsgV2)
    np.testing.assert_array_equal(s.object_pose, internal)
    assert s.contact_forces_n.shape == (6, 3)
    for n_joints, n_links, field in ((6, 6, "q"), (14, 4, "forces")):
        with pytest.raises(InvalidMessageError) as err:
            parse_state(raw, n_joints=n_joints, n_links=n_links, model=wire.StateMsgV2)
        assert err.value.field == field
    with pytest.raises(InvalidMessageError) as err:  # a v1 state at a spatial daemon
        parse_state(b'{"seq": 0, "stamp_s": 0, "q": [0]}', n_joints=14, n_links=6,
                    model=wire.StateMsgV2)
    assert err.value.field == "version"


def test_v2_goal_request_becomes_a_goal_in_wamqp_order() -> None:
    req = wire.decode(wire.GoalRequestV2, _goal(object=HOME, tolerance_angle_rad=0.07))
    g = goal_from_request(req, n_joints=14, service=SCFG.service)
    np.testing.assert_array_equal(g.object_pose, SCFG.object.pose_init)
    assert g.tolerance_theta_rad == 0.07
    assert g.tolerance_pos_m == SCFG.service.goal_tolerance_pos_m
    with pytest.raises(InvalidJointsError) as err:
        goal_from_request(wire.decode(wire.GoalRequestV2, _goal(q=[0.0] * 6)), n_joints=14,
                          service=SCFG.service)
    assert (err.value.field, err.value.code.value) == ("q", "invalid_joints")


def test_an_obstacle_overlapping_the_object_is_refused_by_name() -> None:
    home = np.asarray(SCFG.object.pose_init, dtype=float)  # a 0.30 × 0.40 × 0.30 m box
    check = ObjectClearance(SCFG)
    specs = parse_spatial_obstacles([
        {"shape": "sphere", "center_m": [0.55, 0.0, 0.80], "radius_m": 0.05},  # clear
        {"shape": "sphere", "center_m": [0.55, 0.22, 0.40], "radius_m": 0.05},  # in the side
        # along y (z turned 90° about x), 3 cm above the top face (z = 0.55 m) at home
        {"shape": "capsule", "pose": [0.55, 0.0, 0.60, 0.7071068, 0.7071068, 0, 0],
         "length_m": 0.2, "radius_m": 0.02},
    ])
    check.check(specs[:1], [("current", home), ("goal", None)])
    with pytest.raises(InvalidGoalError) as err:
        check.check(specs, [("current", home)])
    assert err.value.field == "obstacles.1" and "overlaps the object" in str(err.value)
    check.check(specs[2:], [("current", home)])
    raised = home.copy()
    raised[2] += 0.05  # the goal pose puts the box's top face into the capsule
    with pytest.raises(InvalidGoalError) as err:
        check.check(specs[2:], [("current", home), ("goal", raised)])
    assert err.value.field == "obstacles.0" and "goal pose" in str(err.value)


def test_v2_status_reports_three_force_components_and_the_wire_pose() -> None:
    intake = StateIntake(state_timeout_s=1.0, clock=lambda: 0.0)
    pose = np.asarray(SCFG.object.pose_init, dtype=float)
    state = RobotState(stamp_s=0.0, q_rad=np.asarray(Q14), object_pose=pose, seq=0)
    intake.admit(state, 0.0, 0)
    diag = Diagnostics(forces_n=np.array([[20.0, 1.0, -2.0]] * 6), object_pose=pose,
                       distance_to_goal=math.nan)
    msg = status_msg(None, current=None, diag=diag, intake=intake, tick=wire.TickStats(),
                     link_names=list(SCFG.contacts.links), now_mono=0.0, stamp_s=1.0, seq=0,
                     msgs=wire.SPATIAL)
    assert isinstance(msg, wire.StatusMsgV2) and msg.version == 2
    assert msg.forces == [[20.0, 1.0, -2.0]] * 6 and msg.max_normal_force_n == 20.0
    assert msg.object == HOME and len(msg.q) == 14
    assert wire.decode_status(wire.encode(msg)) == msg


def test_v2_plan_reply_is_in_wire_order() -> None:
    g = Goal(object_pose=np.asarray(SCFG.object.pose_init, dtype=float),
             tolerance_theta_rad=0.04)
    rep = plan_reply([g], 0.5, wire.SPATIAL)
    assert isinstance(rep, wire.PlanReplyV2)
    assert rep.waypoints[0].object == HOME and rep.waypoints[0].tolerance_angle_rad == 0.04
    assert wire.decode(wire.PlanReplyV2, wire.encode(rep)) == rep


# ------------------------------------------------------------------------- served


@pytest.fixture(scope="module")
def spatial(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    """One spatial daemon (no planner) + lockstep quasi-static bridge for the module."""
    rig = Rig(tmp_path_factory.mktemp("spatial"), SPATIAL_SCENE)
    try:
        rig.serve("--no-planner")
        yield rig
    finally:
        rig.close()


def _cli(rig: Rig, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [PY, "-m", "wamqp.cli", *args, "--config", str(SPATIAL_SCENE),
         "--connect", rig.endpoint], capture_output=True, text=True, timeout=WAIT_S * 5)


@pytest.mark.timeout(600)
def test_cli_lift_goal_and_joint_goal_succeed_and_status_shows_spatial_fields(
        spatial: Rig) -> None:
    st0 = spatial.wait_ready()
    assert st0.version == 2 and len(st0.object) == 7 and len(st0.q) == 14
    assert all(len(f) == 3 for f in st0.forces) and len(st0.forces) == len(SCFG.contacts.links)
    target = lift(st0.object)
    run = _cli(spatial, "goal", "--object", *map(str, target), "--tolerance-pos", "0.004",
               "--wait", "--no-progress")
    assert run.returncode == 0, run.stderr + run.stdout
    assert "succeeded" in run.stdout
    st1 = spatial.status()
    assert st1.state is wire.GoalState.SUCCEEDED
    assert st1.object[2] - st0.object[2] > 0.006  # it rose (1 cm asked, 4 mm tolerance)
    assert SCFG.grasp.force_min_n <= st1.goal_max_normal_force_n <= SCFG.grasp.force_max_n
    # a joint goal of all 14 joints: where the arms are now
    run = _cli(spatial, "goal", "--q", *map(str, st1.q), "--wait", "--no-progress")
    assert run.returncode == 0, run.stderr + run.stdout
    # and one of the planar robot's size: refused naming q
    run = _cli(spatial, "goal", "--q", *["0.1"] * 6)
    assert run.returncode == 1 and "invalid_joints: q: has 6 entries" in run.stderr
    run = _cli(spatial, "status")
    assert run.returncode == 0, run.stderr
    assert "object [x y z | qw qx qy qz]" in run.stdout
    assert "[f_n f_t1 f_t2]" in run.stdout and "left_upper_elbow_visual" in run.stdout
    status_json = json.loads(_cli(spatial, "status", "--json").stdout)
    assert status_json["version"] == 2 and len(status_json["object"]) == 7


@pytest.mark.timeout(600)
def test_daemon_client_sends_spatial_goals_in_wamqp_order(spatial: Rig) -> None:
    """The Python client takes poses in wamqp's order ``(x, y, z, qx, qy, qz, qw)`` and
    sends them as version 2 (scalar first); a Goal's angle tolerance goes as
    ``tolerance_angle_rad``."""
    from wamqp.service.api_client import DaemonClient

    with DaemonClient(endpoint=spatial.endpoint, config=SCFG, query_timeout_s=30.0) as client:
        st0 = client.status()
        assert isinstance(st0, wire.StatusMsgV2)
        pose = pose_from_wire(lift(st0.object))  # wamqp's order
        gid = client.send_goal(Goal(object_pose=pose, tolerance_pos_m=0.004,
                                    tolerance_theta_rad=0.05))
        end = client.wait(gid, timeout_s=WAIT_S * 4)
        assert end.state is wire.GoalState.SUCCEEDED, end
        assert end.object[3] > 0.99  # the status pose is the wire's: qw first
        with pytest.raises(InvalidMessageError) as err:  # a planar pose: named, not sent
            client.send_goal(object_pose=[0.55, 0.0, 0.4])
        assert err.value.field == "object"


@pytest.mark.timeout(600)
def test_cli_reachable_is_planar_only(spatial: Rig) -> None:
    run = _cli(spatial, "goal", "--reachable", "0.01")
    assert run.returncode == 2 and "--reachable" in run.stderr


def _bad_goals() -> list[tuple[bytes, str, str]]:
    far = [1.55, 0.0, 0.4, 1, 0, 0, 0]
    inside = {"shape": "sphere", "center_m": HOME[:3], "radius_m": 0.05}
    clear = {"shape": "sphere", "center_m": [0.55, 0.0, 1.2], "radius_m": 0.05}
    return [
        (b'{"version": 2, "object": [0.55', "invalid_message", "<payload>"),
        (json.dumps({"object": HOME[:3]}).encode(), "unsupported_version", "version"),
        (json.dumps({"version": 1, "object": HOME}).encode(), "unsupported_version", "version"),
        (_goal(object=[*HOME[:3], 2.0, 0, 0, 0]), "invalid_goal", "object"),
        (_goal(object=[*HOME[:3], 0.0, 0, 0, 0]), "invalid_goal", "object"),
        (b'{"version": 2, "object": [0.55, 0, NaN, 1, 0, 0, 0]}', "invalid_goal", "object.2"),
        (_goal(object=HOME[:6]), "invalid_goal", "object"),
        (_goal(object=HOME, speed=2), "invalid_goal", "speed"),
        (_goal(object=far), "invalid_goal", "object"),  # out of the workspace
        (_goal(q=[0.1] * 6), "invalid_joints", "q"),
        (b'{"version": 2, "q": [0, NaN, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]}',
         "invalid_joints", "q.1"),
        (_goal(q=[9.0] * 14), "invalid_joints", "q.0"),  # outside the joint limits
        (_goal(object=HOME, obstacles=[clear, inside]), "invalid_goal", "obstacles.1"),
        (_goal(object=HOME, obstacles=[clear]), "planning_unavailable", "obstacles"),
        (_goal(object=HOME, version=99), "unsupported_version", "version"),
    ]


@pytest.mark.timeout(600)
def test_bad_v2_goals_and_states_get_errors_and_the_daemon_serves_the_next(
        spatial: Rig) -> None:
    for payload, code, field in _bad_goals():
        ok, rep = spatial.query(SKEYS.goal, payload)
        assert not ok, (payload, rep)
        assert (rep["error_code"], rep["field"]) == (code, field), (payload, rep)
        assert rep["message"].startswith(f"{field}: ") and rep["version"] == 2, rep
    # the plan queryable refuses (no planner here) without touching anything
    ok, rep = spatial.query(SKEYS.plan, _goal(object=HOME))
    assert not ok and rep["error_code"] == "planning_unavailable", rep
    events: list[dict] = []
    assert spatial.session is not None
    sub = spatial.session.declare_subscriber(
        SKEYS.events, lambda s: events.append(json.loads(s.payload.to_bytes())))
    before = spatial.status().invalid_states
    bad_states = [  # a v1 state, a non-unit quaternion, NaN, planar-sized forces
        json.dumps({"seq": 10**6, "stamp_s": 1e6, "q": Q14}).encode(),
        json.dumps({"version": 2, "seq": 10**6, "stamp_s": 1e6, "q": Q14,
                    "object": [*HOME[:3], 0.5, 0, 0, 0]}).encode(),
        b'{"version": 2, "seq": 1000000, "stamp_s": 1e6, "q": [0, NaN]}',
        json.dumps({"version": 2, "seq": 10**6, "stamp_s": 1e6, "q": Q14,
                    "forces": [[1.0, 0.0]] * 6}).encode(),
    ]
    fields = {"version", "object", "q.1", "forces.0"}
    seen: set[str] = set()

    def put_bad_states() -> None:
        # latest value wins at the daemon: a put can be superseded by the bridge's next
        # state unseen, so they are sent again until the events show each was judged
        for raw in bad_states:
            spatial.session.put(SKEYS.state, raw)

    def judged() -> bool:
        for e in events:
            if e["code"] == "invalid_state":
                seen.update(f for f in fields if f"{f}:" in e["message"])
        return spatial.status().invalid_states > before and bool(seen)

    try:
        wait_for(judged, what="invalid_state events naming the field", poll_s=0.2,
                 on_retry=put_bad_states)
    finally:
        sub.undeclare()
    assert seen <= fields and spatial.daemon is not None and spatial.daemon.alive()
    st = spatial.wait_ready()
    ok, rep = spatial.goal(id="after-bad", q=st.q)
    assert ok, rep
    assert spatial.wait_terminal("after-bad").state is wire.GoalState.SUCCEEDED


@pytest.mark.timeout(600)
def test_a_planar_daemon_refuses_v2_messages_naming_version(tmp_path: Path) -> None:
    rig = Rig(tmp_path)  # the planar default scene, no bridge: version is judged first
    try:
        rig.start_daemon("--no-planner")
        rig.connect()
        wait_for(lambda: _answers(rig), what="the planar daemon answering status")
        ok, rep = rig.query(KEYS.goal, _goal(object=HOME))
        assert not ok and (rep["error_code"], rep["field"]) == ("unsupported_version",
                                                                "version"), rep
        assert rep["version"] == 1
        assert rig.status().version == 1
    finally:
        rig.close()


def _answers(rig: Rig) -> bool:
    try:
        rig.status()
    except AssertionError:
        return False
    return True


@pytest.mark.timeout(600)
def test_planner_hook_and_plan_query_on_a_spatial_scene(tmp_path: Path) -> None:
    """A spatial daemon in this process with a stand-in planner, a real ``wamqp sim``
    bridge: ``…/plan`` answers version 2 waypoints (wire order), the planner gets the
    spatial obstacles as wire dicts and the start state in wamqp's order, a planned goal
    tracks its waypoints in turn, and an obstacle overlapping the object is refused
    before the planner is asked."""
    from dataclasses import replace

    from wamqp.control.factory import make_controller
    from wamqp.service import zenoh_session as zs
    from wamqp.service.daemon import Daemon, DaemonOptions

    calls: list[tuple[RobotState | None, Goal, list[dict]]] = []

    def planner(start: RobotState | None, goal: Goal, obstacles: list[dict]) -> list[Goal]:
        calls.append((start, goal, obstacles))
        assert start is not None and start.object_pose is not None
        mid = start.object_pose.copy()
        mid[2] += 0.005  # halfway up
        return [replace(goal, object_pose=mid), goal]

    r = Rig(tmp_path, SPATIAL_SCENE)
    session = zs.open_session(zs.SessionOptions(mode="peer", listen=[r.endpoint]))
    daemon = Daemon(SCFG, make_controller(SCFG), session,
                    DaemonOptions.from_config(SCFG, state_timeout_s=5.0), planner)
    post = {"shape": "capsule", "pose": [0.9, 0.0, 0.4, 1, 0, 0, 0], "length_m": 0.6,
            "radius_m": 0.03}
    try:
        daemon.start()
        r.start_bridge()
        r.connect()
        st0 = r.wait_ready()
        target = lift(st0.object)
        ok, rep = r.query(SKEYS.plan, _goal(object=target, obstacles=[post],
                                            tolerance_pos_m=0.004))
        assert ok, rep
        plan = wire.PlanReplyV2.model_validate(rep)
        assert len(plan.waypoints) == 2 and plan.version == 2
        np.testing.assert_allclose(plan.waypoints[-1].object, target, atol=1e-12)
        assert plan.waypoints[0].object[2] == pytest.approx(st0.object[2] + 0.005, abs=1e-9)
        start, goal, obstacles = calls[-1]
        # wamqp's order inside: the measured pose, qw last (the box is nearly level)
        np.testing.assert_allclose(start.object_pose, pose_from_wire(st0.object), atol=1e-3)
        assert start.object_pose[6] > 0.99
        assert obstacles == [{**post, "pose": [0.9, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0]}]
        np.testing.assert_allclose(goal.object_pose, pose_from_wire(target), atol=1e-12)
        assert r.status().state is wire.GoalState.IDLE  # nothing was executed
        ok, rep = r.goal(id="planned", object=target, obstacles=[post], tolerance_pos_m=0.004,
                         timeout_s=120)
        assert ok and rep["state"] == "planning", rep
        end = r.wait_terminal("planned", 240)
        assert end.state is wire.GoalState.SUCCEEDED, end
        assert end.waypoints == 2 and end.waypoint == 1
        asked = len(calls)
        inside = {"shape": "sphere", "center_m": end.object[:3], "radius_m": 0.02}
        ok, rep = r.goal(id="inside", object=target, obstacles=[post, inside])
        assert not ok and (rep["error_code"], rep["field"]) == ("invalid_goal",
                                                                "obstacles.1"), rep
        assert len(calls) == asked  # refused before planning
    finally:
        daemon.stop()
        r.close()
        zs.close_session(session)


@pytest.mark.timeout(900)
def test_demo_runs_the_spatial_scene_end_to_end(tmp_path: Path) -> None:
    """``wamqp demo --scene baxter_box``: its own daemon and sim bridge on a free
    loopback port, the lift goal, the plot; every process it started stopped."""
    out = tmp_path / "demo"
    run = subprocess.run([PY, "-m", "wamqp.cli", "demo", "--scene", "baxter_box", "--out",
                          str(out), "--no-progress"], capture_output=True, text=True,
                         timeout=WAIT_S * 10)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    line = next(s for s in run.stdout.splitlines() if s.startswith("lift "))
    assert "succeeded" in line and line.rstrip().endswith("yes"), line
    assert (out / "demo-lift.png").stat().st_size > 10_000
    assert (out / "run-lift.npz").is_file()
    assert "daemon stopped" in (out / "daemon.log").read_text()  # stopped cleanly
    wrong = subprocess.run([PY, "-m", "wamqp.cli", "demo", "--scene", "baxter_box",
                            "--scenario", "squeeze", "--out", str(out)],
                           capture_output=True, text=True, timeout=WAIT_S)
    assert wrong.returncode == 2 and "--scenario" in wrong.stderr


@pytest.mark.timeout(600)
def test_a_blind_spatial_lift_is_served_on_efforts_alone(tmp_path: Path) -> None:
    """The sim bridge publishes q, q̇ and efforts only (``sim.publish_object`` and
    ``publish_forces`` off): the daemon's controller estimates the forces from the
    efforts (less the arms' weight and inertia) and integrates the pose, and the lift
    succeeds. It aborted after 10 ms at a 200–600 N estimate while the plant's efforts
    left out the arms' weight."""
    import tomlkit

    from wamqp.sim.quasistatic import QuasiStaticSim

    doc = tomlkit.parse(SPATIAL_SCENE.read_text())
    sim_table = doc.setdefault("sim", tomlkit.table())
    sim_table["publish_object"] = False
    sim_table["publish_forces"] = False
    scene = tmp_path / "blind.toml"
    scene.write_text(tomlkit.dumps(doc))
    start = pose_to_wire(QuasiStaticSim(load_config(scene)).state.object_pose)
    r = Rig(tmp_path, scene)
    try:
        r.start_daemon("--no-planner")
        r.start_bridge()
        r.connect()
        assert r.wait_ready().object is None  # nothing measured, no goal ticked yet
        ok, rep = r.goal(object=lift(start, 0.01), tolerance_pos_m=0.004)
        assert ok, rep
        end = r.wait_terminal(rep["goal_id"], timeout_s=WAIT_S * 4)
        assert end.state is wire.GoalState.SUCCEEDED, (end.state, end.error_code)
        assert SCFG.grasp.force_min_n <= end.goal_max_normal_force_n \
            <= SCFG.grasp.force_max_n
    finally:
        r.close()
