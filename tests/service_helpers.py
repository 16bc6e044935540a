"""Shared helpers of the service tests: child processes and a daemon/bridge rig.

Every process is started by a test on a fresh TCP port on 127.0.0.1 (multicast
scouting off) and stopped by its own handle; every wait is bounded.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from wamqp import scenarios
from wamqp.config import default_config_path, load_config
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs

CFG = load_config(default_config_path())
KEYS = wire.Keys(CFG.robot.name)
PY = sys.executable
#: Generous freshness limit so a loaded CI machine does not see spurious bridge losses.
STATE_TIMEOUT_S = 0.5


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """A child process started (and stopped) by the test, output to a log file."""

    def __init__(self, name: str, args: list[str], log_dir: Path) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}-{time.monotonic_ns()}.log"
        self._log = self.log_path.open("wb")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.popen = subprocess.Popen([PY, "-m", "wamqp.cli", *args], stdout=self._log,
                                      stderr=subprocess.STDOUT, env=env)

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL: a crash, no shutdown path."""
        if self.alive():
            self.popen.kill()
        self.popen.wait(timeout=10)

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT and wait for a clean exit (SIGKILL after ``timeout_s``)."""
        if self.alive():
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=10)
        self._log.close()
        return int(self.popen.returncode)


class Rig:
    """Daemon + bridge + a client session of one test."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.procs: list[Proc] = []
        self.session: zenoh.Session | None = None
        self.daemon: Proc | None = None
        self.bridge: Proc | None = None

    # processes
    def start_daemon(self, *extra: str) -> Proc:
        self.daemon = self._start("daemon", [
            "daemon", "--listen", self.endpoint, "--state-timeout", str(STATE_TIMEOUT_S),
            *extra])
        return self.daemon

    def start_bridge(self, *extra: str, lockstep: bool = True) -> Proc:
        args = ["sim", "--connect", self.endpoint, *extra]
        if lockstep:
            args.append("--lockstep")
        self.bridge = self._start("bridge", args)
        return self.bridge

    def _start(self, name: str, args: list[str]) -> Proc:
        p = Proc(name, args, self.log_dir)
        self.procs.append(p)
        return p

    def connect(self) -> zenoh.Session:
        self.session = zs.open_session(zs.SessionOptions(
            mode="client", connect=[self.endpoint], connect_timeout_s=30.0))
        return self.session

    def close(self) -> None:
        zs.close_session(self.session)
        for p in reversed(self.procs):
            p.stop()

    # queries
    def query(self, key: str, payload: bytes | None, timeout_s: float = 10.0) -> tuple[bool, dict]:
        assert self.session is not None
        kw: dict = {"timeout": timeout_s}
        if payload is not None:
            kw.update(payload=payload, encoding=wire.ENCODING)
        for reply in self.session.get(key, **kw):
            if reply.ok is not None:
                return True, json.loads(reply.ok.payload.to_bytes())
            return False, json.loads(reply.err.payload.to_bytes())
        raise AssertionError(f"no reply on {key}")

    def goal(self, **fields: object) -> tuple[bool, dict]:
        return self.query(KEYS.goal, json.dumps(fields).encode())

    def status(self, goal_id: str | None = None) -> wire.StatusMsg:
        payload = json.dumps({"id": goal_id}).encode() if goal_id else None
        ok, data = self.query(KEYS.status, payload)
        assert ok, data
        return wire.StatusMsg.model_validate(data)

    def wait_status(self, pred: Callable[[wire.StatusMsg], bool], timeout_s: float,
                    goal_id: str | None = None, what: str = "") -> wire.StatusMsg:
        deadline = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < deadline:
            with contextlib.suppress(AssertionError):
                last = self.status(goal_id)
                if pred(last):
                    return last
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}: last status {last}")

    def wait_ready(self, timeout_s: float = 60.0) -> wire.StatusMsg:
        return self.wait_status(lambda s: s.bridge is wire.BridgeHealth.ALIVE, timeout_s,
                                what="daemon up and bridge alive")

    def wait_terminal(self, goal_id: str, timeout_s: float) -> wire.StatusMsg:
        return self.wait_status(lambda s: s.state.terminal, timeout_s, goal_id,
                                what=f"goal {goal_id} to end")


def reachable() -> list[float]:
    return [float(v) for v in scenarios.reachable_object_goal(CFG).object_pose]


def squeeze() -> list[float]:
    return [float(v) for v in scenarios.squeeze_goal(CFG).q_rad]
