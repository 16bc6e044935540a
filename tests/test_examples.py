"""Each script in examples/ runs as a user would run it, and produces what it promises.

They run as subprocesses from a scratch directory, importing this checkout (``PYTHONPATH``),
with arguments that keep them short. Verdicts are exit codes and printed results, never
timings; the timeouts are only there so a hang fails instead of blocking the suite.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def _run(script: str, *args: str, cwd: Path, timeout_s: float = 300.0) -> str:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout_s)
    assert proc.returncode == 0, f"{script} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def test_every_example_is_tested() -> None:
    tested = {"own_urdf_scene.py", "offline_reach.py", "own_plant_loop.py", "daemon_goals.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_own_urdf_scene(tmp_path: Path) -> None:
    out = _run("own_urdf_scene.py", "--dir", str(tmp_path / "scene"), cwd=tmp_path)
    assert (tmp_path / "scene" / "my_arms.urdf").is_file()
    assert "loaded my_arms.urdf" in out and "squeeze-free direction" in out
    for field in ("contacts.links.1", "robot.velocity_max_rad_s", "grasp.q_init_rad"):
        assert f"ConfigError at '{field}'" in out
    assert "NOT rejected" not in out


def test_offline_reach_writes_a_plot(tmp_path: Path) -> None:
    png = tmp_path / "reach.png"
    out = _run("offline_reach.py", "--distance-m", "0.015", "--duration-s", "5",
               "--out", str(png), cwd=tmp_path)
    assert "outcome: succeeded" in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_own_plant_loop_reaches_the_goal(tmp_path: Path) -> None:
    out = _run("own_plant_loop.py", "--ticks", "2500", "--distance-m", "0.015", cwd=tmp_path)
    assert "final: at_goal" in out


def test_daemon_goals_starts_and_stops_its_own_daemon(tmp_path: Path) -> None:
    out = _run("daemon_goals.py", "--logs", str(tmp_path / "logs"), "--goal-wait-s", "120",
               cwd=tmp_path)
    assert "bridge alive" in out
    assert "succeeded in" in out and "cancel ->" in out
    assert "rejected: invalid_goal at 'object'" in out
    # both children were stopped by their handles, cleanly (SIGINT, not a kill)
    assert "daemon stopped" in (tmp_path / "logs" / "daemon.log").read_text()
    assert "bridge stopped" in (tmp_path / "logs" / "sim.log").read_text()
