"""``wamqp daemon``: the controller daemon's command line.

Opens a Zenoh peer session (listening on ``service.listen``, multicast scouting off),
builds the controller from the scene, serves it until SIGINT/SIGTERM, then holds,
undeclares everything and closes the session.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import multiprocessing
import signal
import sys
import time
from collections.abc import Sequence
from types import FrameType
from typing import Any

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.types import Goal, RobotState
from wamqp.exceptions import ConfigError, PlanningError, WamqpError
from wamqp.service import zenoh_session as zs
from wamqp.service.daemon import Daemon, DaemonOptions
from wamqp.service.planning import Planner

log = logging.getLogger("wamqp.daemon")

#: The interpreter's thread switch interval while the daemon runs [s]: short, so
#: the tick thread's numpy work cannot keep the Zenoh callback threads waiting
#: for the GIL for the default 5 ms.
SWITCH_INTERVAL_S = 0.0005
DEFAULT_CONTROLLER = "wamqp.control.factory:make_controller"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wamqp daemon", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(default_config_path()), help="scene TOML")
    p.add_argument("--max-rate", type=float, default=None, metavar="HZ",
                   help="cap on controller ticks per second [Hz] (default: max(2000, 2×rate))")
    p.add_argument("--state-timeout", type=float, default=None, metavar="S",
                   help="state older than this marks the bridge stale [s] "
                        "(default: service.state_timeout_s)")
    p.add_argument("--status-rate", type=float, default=None, metavar="HZ",
                   help="status publish rate [Hz], at least 10 (default: service.status_rate_hz)")
    p.add_argument("--controller-factory", default=DEFAULT_CONTROLLER, metavar="MODULE:NAME",
                   help="callable(cfg) building the controller (default: %(default)s)")
    p.add_argument("--no-planner", action="store_true",
                   help="do not load the planner: goals with obstacles get planning_unavailable")
    p.add_argument("--planner-in-process", action="store_true",
                   help="run the planner in the daemon process (default: a worker process)")
    p.add_argument("-v", "--verbose", action="store_true")
    zs.add_arguments(p)
    return p


PLANNER_FACTORY = "wamqp.planner:make_daemon_planner"


def _plan_in_worker(config_path: str, factory: str, start: RobotState | None, goal: Goal,
                    obstacles: list[dict[str, Any]]) -> list[Goal]:
    """Runs in the planner worker process: build the planner, plan once."""
    module, _, name = factory.partition(":")
    planner = getattr(importlib.import_module(module), name)(load_config(config_path))
    return list(planner(start, goal, obstacles))


class ProcessPlanner:
    """The planner hook run in a separate worker process.

    Planning is seconds of pure-Python work; in the daemon process it would compete
    with the tick thread for the GIL. Calls block the daemon's planning thread only.
    """

    def __init__(self, config_path: str, factory: str = PLANNER_FACTORY,
                 timeout_s: float = 120.0) -> None:
        self.config_path = config_path
        self.factory = factory
        self.timeout_s = timeout_s
        self._pool = multiprocessing.get_context("spawn").Pool(processes=1)

    def __call__(self, start: RobotState | None, goal: Goal,
                 obstacles: list[dict[str, Any]]) -> list[Goal]:
        job = self._pool.apply_async(
            _plan_in_worker, (self.config_path, self.factory, start, goal, obstacles))
        try:
            return job.get(timeout=self.timeout_s)
        except multiprocessing.TimeoutError:
            # the worker is still busy with the abandoned plan: replace it
            self._pool.terminate()
            self._pool = multiprocessing.get_context("spawn").Pool(processes=1)
            raise PlanningError(f"no plan within {self.timeout_s:g} s") from None

    def close(self) -> None:
        """Stop the worker now (a plan under way is abandoned)."""
        self._pool.terminate()
        self._pool.join()


#: How long the daemon waits for its planner worker beyond ``service.plan_wall_limit_s``
#: (the planner stops itself at the guard; past this the worker is abandoned) [s].
PLANNER_WORKER_GRACE_S = 60.0


def load_planner(config_path: str, in_process: bool = False, *,
                 wall_limit_s: float) -> Planner | ProcessPlanner | None:
    """The planner hook, if :mod:`wamqp.planner` provides one.

    The planner package plugs in by defining ``make_daemon_planner(cfg) -> Planner``
    (see :data:`wamqp.service.planning.Planner`); without it, goals with obstacles are
    answered ``planning_unavailable``. By default the planner runs in a worker
    process (:class:`ProcessPlanner`).
    """
    module, _, name = PLANNER_FACTORY.partition(":")
    try:
        mod = importlib.import_module(module)
    except ImportError as err:
        log.info("no planner (%s)", err)
        return None
    factory = getattr(mod, name, None)
    if factory is None:
        log.info("%s has no %s(): goals with obstacles are refused", module, name)
        return None
    if in_process:
        return factory(load_config(config_path))
    return ProcessPlanner(config_path, timeout_s=wall_limit_s + PLANNER_WORKER_GRACE_S)


def make_controller(cfg: SceneConfig, factory: str = "") -> object:
    """Build the controller with ``factory`` (``"module:callable"``, called with ``cfg``)."""
    module, _, name = (factory or DEFAULT_CONTROLLER).partition(":")
    try:
        build = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"cannot load {factory!r}: {err}", field="--controller-factory") from None
    return build(cfg)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s wamqp-daemon %(levelname)s %(name)s: %(message)s")
    try:
        cfg = load_config(args.config)  # a spatial scene is served on protocol v2
        if args.status_rate is not None and args.status_rate < 10.0:
            raise ConfigError("must be at least 10 Hz", field="--status-rate")
        controller = make_controller(cfg, args.controller_factory)
        planner = None if args.no_planner else load_planner(
            args.config, args.planner_in_process,
            wall_limit_s=cfg.service.plan_wall_limit_s)
    except WamqpError as err:
        print(f"wamqp daemon: {err}", file=sys.stderr)
        return 2
    opts = DaemonOptions.from_config(
        cfg, max_rate_hz=args.max_rate, state_timeout_s=args.state_timeout,
        status_rate_hz=args.status_rate,
    )
    zopts = zs.options_from_args(args, "peer", cfg.service.listen)
    try:
        opts.insecure_listen = zs.insecure_listen_endpoints(
            zs.listen_endpoints(zs.build_config(zopts)))
    except Exception as err:
        print(f"wamqp daemon: bad Zenoh configuration: {err}", file=sys.stderr)
        return 3
    try:
        session = zs.open_session(zopts)
    except Exception as err:
        print(f"wamqp daemon: cannot open the Zenoh session ({zopts.listen}): {err}",
              file=sys.stderr)
        return 3
    # A plain flag polled by the main thread: an Event.set() in a signal handler can
    # deadlock when the signal interrupts the main thread inside that Event's lock.
    stop = {"signal": 0}

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        stop["signal"] = signum

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    daemon = Daemon(cfg, controller, session, opts, planner)  # type: ignore[arg-type]
    try:
        daemon.start()
        while not stop["signal"]:
            time.sleep(0.1)
        log.info("signal %d: shutting down", stop["signal"])
    finally:
        daemon.stop()
        if isinstance(planner, ProcessPlanner):
            planner.close()
        zs.close_session(session)
        sys.setswitchinterval(old_switch)
        for s, h in old.items():
            signal.signal(s, h)
    return 0


if __name__ == "__main__":
    sys.exit(main())
