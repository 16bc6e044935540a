"""The public API (``wamqp.__all__``): names, lazy imports, reachable goals, offline runs."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import wamqp
from wamqp import exceptions
from wamqp.config import SceneConfig
from wamqp.model.robot import RobotModel


def test_every_public_name_exists_and_all_matches_the_lazy_table() -> None:
    assert len(set(wamqp.__all__)) == len(wamqp.__all__)
    eager = {n for n in dir(exceptions) if isinstance(getattr(exceptions, n), type)
             and issubclass(getattr(exceptions, n), exceptions.WamqpError)}
    assert set(wamqp.__all__) == eager | set(wamqp._LAZY)
    for name in wamqp.__all__:
        assert getattr(wamqp, name) is not None, name
    assert set(wamqp.__all__) <= set(dir(wamqp))
    with pytest.raises(AttributeError, match="no_such_name"):
        _ = wamqp.no_such_name


def test_public_errors_are_exceptions() -> None:
    for name in wamqp.__all__:
        if name.endswith("Error"):
            assert issubclass(getattr(wamqp, name), Exception), name


def test_import_wamqp_loads_no_heavy_library() -> None:
    code = textwrap.dedent("""
        import sys, wamqp
        heavy = ("pinocchio", "zenoh", "matplotlib", "casadi", "mujoco", "numpy", "pydantic")
        print(",".join(sorted(m for m in sys.modules if m.split(".")[0] in heavy)))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert out == ""


# -- reachable object goals -------------------------------------------------------


def test_reachable_goal_moves_the_distance_along_the_free_direction(
        cfg: SceneConfig, robot: RobotModel) -> None:
    home = wamqp.reachable_object_goal(cfg, distance_m=0.0, robot=robot).object_pose
    d = wamqp.free_direction(cfg, robot)
    scale = np.array([1.0, 1.0, cfg.object.radius_m])
    assert np.linalg.norm(d * scale) == pytest.approx(1.0)
    for dist in (0.02, -0.015):
        pose = wamqp.reachable_object_goal(cfg, distance_m=dist, robot=robot).object_pose
        np.testing.assert_allclose(pose - home, dist * d, atol=1e-12)
        assert np.linalg.norm((pose - home) * scale) == pytest.approx(abs(dist))


@pytest.mark.parametrize("distance_m", [0.5, -0.5, float("nan"), float("inf")])
def test_reachable_goal_out_of_range_names_the_field(cfg: SceneConfig, robot: RobotModel,
                                                     distance_m: float) -> None:
    with pytest.raises(wamqp.InvalidGoalError) as err:
        wamqp.reachable_object_goal(cfg, distance_m=distance_m, robot=robot)
    assert err.value.field == "distance_m"


def test_reachable_goal_the_controller_accepts(cfg: SceneConfig, robot: RobotModel) -> None:
    """Every distance the function accepts is a goal the controller accepts too."""
    ctrl = wamqp.make_controller(cfg, robot=robot, backend="interpreted")
    for dist in (-0.08, -0.03, 0.03, 0.08):
        try:
            goal = wamqp.reachable_object_goal(cfg, distance_m=dist, robot=robot)
        except wamqp.InvalidGoalError:
            continue
        ctrl.validate_goal(goal)


def test_goal_cli_reachable_sends_that_pose(cfg: SceneConfig, robot: RobotModel) -> None:
    from wamqp.service.client import _goal_request, build_parser

    req = _goal_request(build_parser().parse_args(["goal", "--reachable", "0.02"]))
    want = wamqp.reachable_object_goal(cfg, distance_m=0.02, robot=robot).object_pose
    np.testing.assert_allclose(req.object, want, atol=1e-12)
    with pytest.raises(wamqp.InvalidGoalError) as err:
        _goal_request(build_parser().parse_args(["goal", "--reachable", "0.5"]))
    assert err.value.field == "--reachable" and "distance_m" in str(err.value)
    with pytest.raises(wamqp.InvalidGoalError, match="either"):
        _goal_request(build_parser().parse_args(
            ["goal", "--reachable", "0.02", "--object", "0", "0.3", "0"]))


def test_goal_cli_reachable_exits_2_naming_the_option(capsys) -> None:
    from wamqp.service.client import main

    assert main(["goal", "--reachable", "1.0"]) == 2
    assert "--reachable" in capsys.readouterr().err


# -- offline runs -----------------------------------------------------------------


def test_run_offline_returns_a_full_runlog(cfg: SceneConfig, robot: RobotModel) -> None:
    goal = wamqp.reachable_object_goal(cfg, distance_m=0.02, robot=robot)
    ticks = 25
    run = wamqp.run_offline(cfg, goal, duration_s=ticks * cfg.dt_s)
    assert isinstance(run, wamqp.RunLog)
    assert run.outcome == "timeout" and len(run.t_s) == ticks
    assert len(run.status) == len(run.rho) == len(run.lyapunov) == ticks
    assert run.lyapunov[-1] < run.lyapunov[0]  # the field reduces V from the first tick


def test_run_offline_uses_the_given_controller(cfg: SceneConfig, robot: RobotModel) -> None:
    goal = wamqp.reachable_object_goal(cfg, distance_m=0.02, robot=robot)
    ctrl = wamqp.make_controller(cfg, robot=robot, backend="interpreted")
    run = wamqp.run_offline(cfg, goal, duration_s=5 * cfg.dt_s, controller=ctrl)
    assert ctrl.goal is goal and len(run.t_s) == 5
    with pytest.raises(wamqp.WamqpError) as err:
        wamqp.run_offline(cfg, goal, duration_s=0.1, controller=ctrl, field="naive")
    assert err.value.field == "field"


@pytest.mark.parametrize("duration_s", [0.0, -1.0, float("nan"), float("inf")])
def test_run_offline_rejects_bad_durations(cfg: SceneConfig, duration_s: float) -> None:
    with pytest.raises(wamqp.WamqpError) as err:
        wamqp.run_offline(cfg, wamqp.Goal(object_pose=np.array([0.0, 0.3, 0.0])),
                          duration_s=duration_s)
    assert err.value.field == "duration_s"


def test_run_offline_rejects_a_bad_goal_naming_the_field(cfg: SceneConfig) -> None:
    with pytest.raises(wamqp.InvalidGoalError) as err:
        wamqp.run_offline(cfg, wamqp.Goal(object_pose=np.array([0.5, 0.3, 0.0])),
                          duration_s=0.1)
    assert err.value.field == "object"


def test_run_offline_duration_is_keyword_only(cfg: SceneConfig) -> None:
    goal = wamqp.Goal(object_pose=np.array([0.0, 0.3, 0.0]))
    with pytest.raises(TypeError):
        wamqp.run_offline(cfg, goal, 0.1)  # type: ignore[misc]


# -- daemon client ----------------------------------------------------------------


def test_daemon_client_with_no_daemon_raises_no_answer() -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(wamqp.NoAnswerError, match=str(port)):
        wamqp.DaemonClient(endpoint=f"tcp/127.0.0.1:{port}", robot="wam",
                           connect_timeout_s=0.5)
