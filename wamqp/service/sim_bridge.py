"""``wamqp sim``: the quasi-static simulated hardware bridge (a Zenoh client).

Planar or spatial scenes (protocol version 1 or 2, by the scene's ``dimension``). Real
time at ``sim.rate_hz`` (``--rate``, up to 1 kHz) or ``--lockstep``; options for
actuator lag and measurement noise override the scene's ``[sim]`` table.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from wamqp.config import SceneConfig, default_config_path, load_config, with_section_keys
from wamqp.exceptions import ConfigError, WamqpError
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.bridge import MAX_RATE_HZ, BridgeOptions, BridgeRunner
from wamqp.sim.plant import Plant
from wamqp.sim.runlog import save_runlog

log = logging.getLogger("wamqp.sim")

#: Thread switch interval while the bridge runs [s] (default 5 ms would let the plant
#: step keep the command callback waiting for the GIL).
SWITCH_INTERVAL_S = 0.0005


def build_parser(prog: str, description: str) -> argparse.ArgumentParser:
    """Arguments shared by every simulated bridge (quasi-static, MuJoCo)."""
    p = argparse.ArgumentParser(prog=prog, description=description)
    p.add_argument("--config", default=str(default_config_path()), help="scene TOML")
    p.add_argument("--lockstep", action="store_true",
                   help="publish a state, wait for its command, then step (deterministic)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help=f"step rate [Hz] (default: sim.rate_hz; at most {MAX_RATE_HZ:g})")
    p.add_argument("--actuator-lag", type=float, default=None, metavar="S",
                   help="first-order actuator lag [s] (default: sim.actuator_lag_s)")
    p.add_argument("--noise", type=float, default=None, metavar="RAD",
                   help="joint measurement noise std [rad] (default: sim.joint_noise_rad)")
    p.add_argument("--watchdog", type=float, default=None, metavar="S",
                   help="no command for this long [s] stops the joints (default: sim.watchdog_s)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after this long (wall time; simulated time in lockstep)")
    p.add_argument("--record", default=None, metavar="FILE.npz",
                   help="write the run (q, object, true forces) to this file on exit")
    p.add_argument("--stats-json", default=None, metavar="FILE",
                   help="write latency / lost / late command statistics as JSON on exit")
    p.add_argument("--stats-window", type=float, default=None, metavar="S",
                   help="add per-window latency figures to --stats-json (window length [s])")
    p.add_argument("--connect-timeout", type=float, default=10.0, metavar="S",
                   help="how long to keep trying to reach the daemon [s]")
    p.add_argument("--plant-factory", default=None, metavar="MODULE:NAME",
                   help="callable(cfg) building the plant instead of this bridge's default")
    p.add_argument("-v", "--verbose", action="store_true")
    zs.add_arguments(p)
    return p


def load_factory(spec: str) -> Callable[[SceneConfig], Plant]:
    """``"module:callable"`` → the callable."""
    module, _, name = spec.partition(":")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError, ValueError) as err:
        raise WamqpError(f"cannot load {spec!r}: {err}", field="--plant-factory") from None


def apply_sim_overrides(cfg: SceneConfig, args: argparse.Namespace) -> SceneConfig:
    """The scene with ``--actuator-lag`` / ``--noise`` / ``--rate`` / ``--watchdog`` applied."""
    update: dict[str, Any] = {}
    flags: dict[str, str] = {}
    for arg, key in (("actuator_lag", "actuator_lag_s"), ("noise", "joint_noise_rad"),
                     ("rate", "rate_hz"), ("watchdog", "watchdog_s")):
        v = getattr(args, arg)
        if v is not None:
            update[key] = v
            flags[f"sim.{key}"] = "--" + arg.replace("_", "-")
    if not update:
        return cfg
    try:
        return with_section_keys(cfg, "sim", **update)
    except ConfigError as err:  # name the flag the user typed, not the key behind it
        raise ConfigError(f"{err.message} ({err.field})",
                          field=flags.get(err.field or "", err.field)) from None


def run_bridge(argv: Sequence[str] | None, prog: str, description: str,
               make_plant: Callable[[SceneConfig], Plant]) -> int:
    """Parse ``argv``, build the plant, run it until SIGINT/SIGTERM or ``--duration``."""
    args = build_parser(prog, description).parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format=f"%(asctime)s {prog} %(levelname)s %(name)s: %(message)s")
    try:
        cfg = apply_sim_overrides(load_config(args.config), args)
        if cfg.sim.rate_hz > MAX_RATE_HZ:
            raise WamqpError(f"must be at most {MAX_RATE_HZ:g} Hz", field="--rate")
        plant = (load_factory(args.plant_factory) if args.plant_factory else make_plant)(cfg)
    except (WamqpError, ValueError) as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 2
    opts = BridgeOptions(
        rate_hz=cfg.sim.rate_hz, lockstep=args.lockstep, watchdog_s=cfg.sim.watchdog_s,
        duration_s=args.duration, record=args.record is not None,
        stats_window_s=args.stats_window,
        force_min_n=cfg.grasp.force_min_n, force_max_n=cfg.grasp.force_max_n,
        dimension=cfg.dimension,
    )
    zopts = zs.options_from_args(args, "client", cfg.service.listen, args.connect_timeout)
    try:
        session = zs.open_session(zopts)
    except Exception as err:
        print(f"{prog}: cannot reach the daemon at {zopts.connect}: {err}", file=sys.stderr)
        return 3
    runner = BridgeRunner(plant, session, wire.Keys(cfg.robot.name), opts)

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        runner.request_stop()  # only sets a flag: no lock, no I/O in a signal handler

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # let the command callback in promptly
    try:
        stats = runner.run()
        if runner.stop_requested:
            log.info("stopped on request (signal)")
    finally:
        sys.setswitchinterval(old_switch)
        zs.close_session(session)
        for s, h in old.items():
            signal.signal(s, h)
    if args.record and runner.runlog is not None:
        log.info("run recorded to %s", save_runlog(runner.runlog, args.record))
    if args.stats_json:
        Path(args.stats_json).parent.mkdir(parents=True, exist_ok=True)
        summary: dict[str, Any] = dict(stats.summary())
        if opts.stats_window_s:
            summary["windows"] = stats.windows(opts.stats_window_s)
        Path(args.stats_json).write_text(json.dumps(summary, indent=2))
    return 0


def _quasistatic(cfg: SceneConfig) -> Plant:
    from wamqp.sim.quasistatic import QuasiStaticSim

    return QuasiStaticSim(cfg)  # planar or spatial: the bridge speaks the scene's version


def main(argv: Sequence[str] | None = None) -> int:
    """``wamqp sim``: the quasi-static bridge."""
    return run_bridge(argv, "wamqp sim", __doc__.splitlines()[0], _quasistatic)


if __name__ == "__main__":
    sys.exit(main())
