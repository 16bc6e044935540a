"""Child ``wamqp`` processes on loopback: one place for the demo, the benchmarks and the
service tests to pick a port, start ``python -m wamqp.cli …`` with its log, and stop it.

- :func:`free_loopback_port`: a TCP port of 127.0.0.1 that was free a moment ago (the OS
  picks it; another process may take it before the child binds it, so callers that bind
  themselves retry);
- :class:`Child`: a child started with its stdout and stderr in one log file, stopped by
  its **own handle** (never by name): SIGINT, then SIGKILL if it has not exited within
  ``timeout_s``.

The exit status tells a clean stop from a forced one: a child that handled SIGINT and
exited returns ``0``; one that had to be killed returns ``-9`` (``-SIGKILL``).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

#: Grace period for a child to exit on SIGINT before it is killed [s]. Generous: a
#: loaded machine may need seconds to run a clean shutdown, and a clean exit is what
#: the callers check.
STOP_TIMEOUT_S = 30.0


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that the OS reported free."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_endpoint(scheme: str = "tcp") -> str:
    """A Zenoh endpoint ``<scheme>/127.0.0.1:<free port>``."""
    return f"{scheme}/127.0.0.1:{free_loopback_port()}"


class Child:
    """``python -m wamqp.cli *args`` started now, output (stdout + stderr) to ``log_path``."""

    def __init__(self, args: list[str], log_path: Path, name: str = "") -> None:
        self.args = list(args)
        self.name = name or (args[0] if args else "wamqp")
        self.log_path = Path(log_path)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        # The child holds its own copy of the file descriptor; ours can close at once.
        with self.log_path.open("wb") as log_file:
            self.popen: subprocess.Popen[bytes] = subprocess.Popen(
                [sys.executable, "-m", "wamqp.cli", *self.args], stdout=log_file,
                stderr=subprocess.STDOUT, env=env)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        return self.popen.returncode

    def poll(self) -> int | None:
        return self.popen.poll()

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait(self, timeout_s: float) -> int:
        """Wait for the child to exit by itself (``subprocess.TimeoutExpired`` if not)."""
        return self.popen.wait(timeout=timeout_s)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill(self) -> int:
        """SIGKILL now (a crash: no shutdown path runs); returns the exit status."""
        if self.alive():
            self.popen.kill()
        return self.popen.wait(timeout=STOP_TIMEOUT_S)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGINT, wait up to ``timeout_s`` for a clean exit, else SIGKILL.

        Returns the exit status (``0``: a clean stop; ``-9``: it had to be killed).
        """
        if self.alive():
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=STOP_TIMEOUT_S)
        return int(self.popen.returncode)


#: How long a client waits for a daemon it started to listen [s]: a daemon's first run
#: of a scene compiles its tick before it opens its session (the Baxter tick: ≈ 40 s on
#: a 2-vCPU VM, minutes on a slow machine). A guard only: a daemon that died is seen at
#: once.
DAEMON_LISTEN_WAIT_S = 900.0


def connect_when_listening(endpoint: str, daemon: Child,
                           timeout_s: float = DAEMON_LISTEN_WAIT_S) -> Any:
    """A Zenoh client session to ``endpoint`` once ``daemon`` listens there.

    Retries short connects while the daemon is alive; raises :class:`RuntimeError`
    with the end of its log if it exits first, and the last ``zenoh.ZError`` after
    ``timeout_s``.
    """
    import time

    import zenoh

    from wamqp.service import zenoh_session as zs

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zs.open_session(zs.SessionOptions(mode="client", connect=[endpoint],
                                                     connect_timeout_s=5.0))
        except zenoh.ZError:
            if not daemon.alive():
                raise RuntimeError(f"the daemon exited ({daemon.returncode}) before it "
                                   f"listened on {endpoint}:\n{daemon.log()[-3000:]}"
                                   ) from None
            if time.monotonic() > deadline:
                raise
