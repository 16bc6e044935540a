"""Send goals to a running daemon from Python with ``wamqp.DaemonClient``.

With ``--endpoint`` it talks to the daemon already listening there. Without it, it
first starts its own daemon and a simulated bridge (lockstep: the simulation runs as
fast as the controller answers) on a free 127.0.0.1 port with multicast scouting off,
and stops both by their process handles at the end.

    python examples/daemon_goals.py [--endpoint tcp/127.0.0.1:7447] [--robot wam]
"""

from __future__ import annotations

import argparse
import signal
import socket
import subprocess
import sys
from pathlib import Path

import wamqp


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    """``wamqp ARGS`` as a child process, its output in ``log``."""
    with log.open("wb") as out:
        return subprocess.Popen([sys.executable, "-m", "wamqp.cli", *args],
                                stdout=out, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGINT (a clean shutdown), then SIGKILL if it is still there after 10 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--endpoint", default=None, help="a running daemon (default: start one)")
    p.add_argument("--robot", default=None, help="robot.name of its scene (default: config's)")
    p.add_argument("--goal-wait-s", type=float, default=120.0, help="give up on a goal [s]")
    p.add_argument("--logs", type=Path, default=Path("out/daemon_goals"))
    args = p.parse_args()

    cfg = wamqp.load_config(wamqp.default_config_path())
    children: list[subprocess.Popen[bytes]] = []
    endpoint = args.endpoint
    try:
        if endpoint is None:
            endpoint = free_endpoint()
            args.logs.mkdir(parents=True, exist_ok=True)
            scene = str(wamqp.default_config_path())
            children.append(start(["daemon", "--config", scene, "--listen", endpoint],
                                  args.logs / "daemon.log"))
            children.append(start(["sim", "--config", scene, "--connect", endpoint,
                                   "--lockstep"], args.logs / "sim.log"))
        with wamqp.DaemonClient(endpoint=endpoint, robot=args.robot or cfg.robot.name,
                                connect_timeout_s=60.0) as daemon:
            daemon.wait_bridge_alive(timeout_s=60.0)
            st = daemon.status()
            print(f"daemon at {endpoint}: {st.state.value}, bridge {st.bridge.value}")

            # 1. a reachable object goal, followed to its end
            goal = wamqp.reachable_object_goal(cfg, distance_m=0.02)
            goal_id = daemon.send_goal(goal, timeout_s=60.0)
            final = daemon.wait(goal_id, timeout_s=args.goal_wait_s)
            print(f"goal {goal_id}: {final.state.value} in {final.elapsed_s:.2f} s, "
                  f"distance {final.distance_to_goal:.4f}, max normal force "
                  f"{final.goal_max_normal_force_n:.2f} N")

            # 2. back to the start, canceled right away
            back = daemon.send_goal(object_pose=wamqp.reachable_object_goal(
                cfg, distance_m=0.0).object_pose)
            print(f"goal {back}: cancel -> {daemon.cancel(back).state.value}")

            # 3. a goal the daemon rejects: the error names the field
            try:
                daemon.send_goal(object_pose=[0.5, 0.3, 0.0])
            except wamqp.RequestError as err:
                print(f"rejected: {err.code.value} at {err.field!r}")
        return 0 if final.state.value == "succeeded" else 1
    finally:
        for proc in reversed(children):
            stop(proc)


if __name__ == "__main__":
    raise SystemExit(main())
