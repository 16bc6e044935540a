"""A rig that is not the default, from scratch: three arms (3-R, 3-R, 2-R, 8 joints)
at 120° around a 0.10 m disc, URDF and scene written into a temporary directory.

End to end, the way a user brings up their own rig: the scene with a placeholder
``q_init_rad`` fails to load naming it; ``wamqp grasp`` finds a tripod grasp (the
distal link of each arm, 6 N each); the written scene loads; the reach and the squeeze
run offline on the quasi-static plant; the daemon and the simulated bridge run one
goal to success over loopback.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from wamqp.config import load_config
from wamqp.exceptions import ConfigError
from wamqp.grasp_cli import main as grasp_main
from wamqp.model.grasp import grasp_matrix
from wamqp.model.grasp_search import find_grasp, grasp_report
from wamqp.model.robot import load_robot
from wamqp.scenarios import reachable_object_goal, squeeze_direction, squeeze_goal
from wamqp.service import protocol as wire
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import run_goal

#: (prefix, link lengths [m]) per arm; bases at 0.32 m from the disc centre, 120° apart.
ARMS = (("a", (0.20, 0.15, 0.12)), ("b", (0.20, 0.15, 0.12)), ("c", (0.22, 0.15)))
BASE_DISTANCE_M = 0.32
LINK_RADIUS_M = 0.02
TRIPOD = ["a_link3", "b_link3", "c_link2"]
PRELOAD_N = 6.0


def rig_urdf() -> str:
    """Planar revolute-z arms; each base yawed so that its x axis points at the disc.

    Every link has one collision cylinder along its x axis (the contact capsule).
    """
    out = ['<?xml version="1.0"?>\n<robot name="tri">\n  <link name="world"/>\n']
    for k, (p, lengths) in enumerate(ARMS):
        ang = math.radians(-90.0 + 120.0 * k)
        x, y = BASE_DISTANCE_M * math.cos(ang), BASE_DISTANCE_M * math.sin(ang)
        parent = "world"
        origin = f'xyz="{x:.6f} {y:.6f} 0" rpy="0 0 {ang + math.pi:.6f}"'
        for j, length in enumerate(lengths, start=1):
            out.append(
                f'  <joint name="{p}_joint{j}" type="revolute">\n'
                f'    <parent link="{parent}"/><child link="{p}_link{j}"/>\n'
                f'    <origin {origin}/><axis xyz="0 0 1"/>\n'
                f'    <limit lower="-3.0" upper="3.0" effort="40.0" velocity="1.0"/>\n'
                f'  </joint>\n'
                f'  <link name="{p}_link{j}">\n'
                f'    <inertial><origin xyz="{length / 2} 0 0"/><mass value="0.5"/>'
                f'<inertia ixx="1e-4" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/>'
                f'</inertial>\n'
                f'    <collision><origin xyz="{length / 2} 0 0" rpy="0 {math.pi / 2} 0"/>'
                f'<geometry><cylinder radius="{LINK_RADIUS_M}" length="{length}"/></geometry>'
                f'</collision>\n'
                f'  </link>\n')
            parent, origin = f"{p}_link{j}", f'xyz="{length} 0 0" rpy="0 0 0"'
    out.append("</robot>\n")
    return "".join(out)


def write_rig(directory: Path) -> Path:
    """URDF + a scene whose ``q_init_rad`` is a placeholder (all zeros)."""
    (directory / "rig.urdf").write_text(rig_urdf())
    links = [f"{p}_link{j}" for p, ls in ARMS for j in range(1, len(ls) + 1)]
    n = sum(len(ls) for _, ls in ARMS)
    scene = directory / "rig.toml"
    scene.write_text(f"""# three arms at 120 degrees around a 0.10 m disc
[robot]
urdf = "rig.urdf"

[object]
radius_m = 0.10
pose_init = [0.0, 0.0, 0.0]

[contacts]
links = {links!r}

[grasp]
q_init_rad = {[0.0] * n!r}   # placeholder: `wamqp grasp` finds it

[controller]
backend = "interpreted"   # no compile step for a rig used once
""")
    return scene


@pytest.fixture(scope="module")
def raw_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_rig(tmp_path_factory.mktemp("rig"))


@pytest.fixture(scope="module")
def scene(raw_scene: Path) -> Path:
    out = raw_scene.parent / "rig.grasped.toml"
    assert grasp_main(["--config", str(raw_scene), "--links", *TRIPOD,
                       "--preload-n", str(PRELOAD_N), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def rig_cfg(scene: Path):
    return load_config(scene)


@pytest.fixture(scope="module")
def rig_robot(rig_cfg):
    return load_robot(rig_cfg)


def test_placeholder_grasp_fails_to_load_naming_q_init(raw_scene: Path) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(raw_scene)
    assert err.value.field == "grasp.q_init_rad"
    assert f"wamqp grasp --config {raw_scene}" in str(err.value)


def test_rig_has_eight_joints_on_three_chains(rig_cfg, rig_robot) -> None:
    assert rig_robot.n_joints == 8 and len(rig_cfg.grasp.q_init_rad) == 8
    parents = list(rig_robot.model.parents)
    assert sum(1 for j in range(1, len(parents)) if parents[j] == 0) == 3


def test_grasp_tool_found_a_balanced_tripod(scene: Path, raw_scene: Path, rig_cfg,
                                            rig_robot) -> None:
    rep = grasp_report(rig_cfg, rig_robot, np.asarray(rig_cfg.grasp.q_init_rad))
    assert rep.ok and sorted(rep.touching) == sorted(TRIPOD)
    eq = rep.equilibrium
    touching = eq.forces_n[:, 0] > 0
    np.testing.assert_allclose(eq.forces_n[touching, 0], PRELOAD_N, rtol=0.05)
    geo = eq.geometry
    G = grasp_matrix(geo.normal[touching], geo.tangent[touching], geo.lever_m[touching])
    assert np.abs(G @ eq.forces_n[touching].reshape(-1)).max() < 1e-6
    np.testing.assert_allclose(eq.object_pose[:2], rig_cfg.object.pose_init[:2], atol=1e-6)
    # the rest of the scene is as written
    before, after = tomllib.loads(raw_scene.read_text()), tomllib.loads(scene.read_text())
    before["grasp"].pop("q_init_rad")
    after["grasp"].pop("q_init_rad")
    assert before == after
    assert "# placeholder: `wamqp grasp` finds it" in scene.read_text()


def test_grasp_tool_default_links_skip_those_that_cannot_reach(raw_scene: Path) -> None:
    cfg = load_config(raw_scene, check_grasp=False)
    robot = load_robot(cfg)
    found = find_grasp(cfg, robot, preload_n=PRELOAD_N)
    # the first links (0.20 m + 0.02 m radius from 0.32 m) stop short of the disc
    assert "a_link1" not in found.links and "b_link1" not in found.links
    assert set(TRIPOD) <= set(found.links)
    assert found.report.ok and found.report.balance_n < 1e-6
    assert found.preload_error_n <= 0.05 * PRELOAD_N


def test_offline_reach_on_the_rig(rig_cfg, rig_robot) -> None:
    goal = reachable_object_goal(rig_cfg, distance_m=0.02, robot=rig_robot)
    log = run_goal(rig_cfg, goal, duration_s=8.0, plant=QuasiStaticSim(rig_cfg, robot=rig_robot))
    assert log.outcome == "succeeded"
    fn = np.asarray(log.forces_n)[:, :, 0]
    touching = fn[0] > 0
    assert fn.max() <= rig_cfg.grasp.force_max_n
    assert fn[:, touching].min() >= rig_cfg.grasp.force_min_n
    err = np.asarray(log.object_pose[-1]) - goal.object_pose
    assert np.linalg.norm(err[:2]) <= goal.tolerance_pos_m


def test_offline_squeeze_on_the_rig(rig_cfg, rig_robot) -> None:
    _, rates = squeeze_direction(rig_cfg, rig_robot)
    assert rates.shape == (3,) and rates.min() > 0.0
    goal = squeeze_goal(rig_cfg, rig_robot)
    qp = run_goal(rig_cfg, goal, duration_s=6.0, plant=QuasiStaticSim(rig_cfg, robot=rig_robot))
    fn = np.asarray(qp.forces_n)[:, :, 0]
    touching = fn[0] > 0
    assert qp.outcome == "jam_avoided_no_progress"
    assert fn.max() <= rig_cfg.grasp.force_max_n
    assert fn[:, touching].min() >= rig_cfg.grasp.force_min_n
    naive = run_goal(rig_cfg, goal, duration_s=3.0, field="naive", use_qp=False,
                     plant=QuasiStaticSim(rig_cfg, robot=rig_robot))
    assert np.asarray(naive.forces_n)[:, :, 0].max() > 2.0 * rig_cfg.grasp.force_max_n


@pytest.mark.timeout(180)
def test_daemon_and_sim_reach_on_the_rig(rig, scene: Path, rig_cfg, rig_robot) -> None:
    rig.start_daemon("--config", str(scene), "--no-planner")
    rig.start_bridge("--config", str(scene))
    rig.connect()
    rig.wait_ready(timeout_s=90)
    target = reachable_object_goal(rig_cfg, distance_m=0.02, robot=rig_robot).object_pose
    ok, rep = rig.goal(id="rig-reach", object=[float(v) for v in target], timeout_s=60)
    assert ok, rep
    st = rig.wait_terminal("rig-reach", 120)
    assert st.state is wire.GoalState.SUCCEEDED, st
    assert rig_cfg.grasp.force_min_n <= st.goal_max_normal_force_n <= rig_cfg.grasp.force_max_n
