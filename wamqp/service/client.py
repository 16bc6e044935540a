"""``wamqp goal | cancel | status``: command-line clients of the daemon.

* ``wamqp goal --object X Y THETA [--q Q1 … Qn] [--obstacles FILE] [--wait]`` sends a
  goal (a spatial scene: ``--object X Y Z QW QX QY QZ``, protocol version 2, chosen by
  the ``--config`` scene's ``dimension``); with ``--wait`` a progress bar shows the
  distance to the goal and the max normal force until the goal ends. Exit status: 0
  accepted (or, with ``--wait``, succeeded), 1 rejected / canceled / aborted, 2 usage,
  3 no daemon reachable.
* ``wamqp cancel [--id ID]`` cancels the running goal (or goal ``ID``).
* ``wamqp status [--id ID] [--json]`` prints the daemon's status (or goal ``ID``'s).

Clients are Zenoh ``client`` sessions connecting to ``service.listen`` unless
``--connect`` / ``--zenoh-config`` say otherwise.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import queue
import sys
import time
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from wamqp.config import default_config_path, load_config
from wamqp.exceptions import (
    DaemonUnreachableError,
    GoalRejectedError,
    InvalidGoalError,
    InvalidMessageError,
    NoAnswerError,
    RequestError,
    WamqpError,
)
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs

MULTI_COMMAND = True
log = logging.getLogger("wamqp.client")

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3


__all__ = ["DaemonUnreachableError", "GoalRejectedError", "NoAnswerError", "RequestError",
           "request", "wait_bridge_alive", "wait_for_goal"]


def request(session: zenoh.Session, key: str, payload: bytes | None,
            timeout_s: float = 5.0, rejected: type[RequestError] = RequestError) -> bytes:
    """One query to the daemon; the first reply's payload.

    An error reply raises ``rejected`` (a :class:`RequestError`) carrying the reply's
    ``code``, ``message`` and ``field``; no reply within ``timeout_s`` [s] raises
    :class:`DaemonUnreachableError`.
    """
    kwargs: dict[str, Any] = {"timeout": timeout_s}
    if payload is not None:
        kwargs.update(payload=payload, encoding=wire.ENCODING)
    for reply in session.get(key, **kwargs):
        if reply.ok is not None:
            return reply.ok.payload.to_bytes()
        rep = wire.decode_error(reply.err.payload.to_bytes())
        raise rejected(rep.error_code, rep.message, rep.field)
    raise DaemonUnreachableError(f"no daemon answered on {key} within {timeout_s:g} s")


def load_obstacles(path: str | Path) -> list[dict[str, Any]]:
    """Obstacles from a JSON or TOML file: a list, or ``{"obstacles": [...]}``."""
    path = Path(path)
    text = path.read_text()
    try:
        data: Any = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as err:
        raise InvalidGoalError(f"cannot parse {path}: {err}", field="--obstacles") from None
    if isinstance(data, dict):
        data = data.get("obstacles")
    if not isinstance(data, list):
        raise InvalidGoalError("must hold a list of obstacles", field="--obstacles")
    return data


def wait_bridge_alive(session: zenoh.Session, keys: wire.Keys, timeout_s: float,
                      poll_s: float = 0.2) -> wire.StatusMsg:
    """Poll the daemon's status until it reports the bridge ``alive``; raise after
    ``timeout_s`` [s] (:class:`NoAnswerError`)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with contextlib.suppress(Exception):
            st = wire.decode_status(request(session, keys.status, None, 2.0))
            if st.bridge is wire.BridgeHealth.ALIVE:
                return st
        time.sleep(poll_s)
    raise NoAnswerError(f"the bridge did not come alive within {timeout_s:g} s")


def wait_for_goal(session: zenoh.Session, keys: wire.Keys, goal_id: str,
                  progress: bool = True, timeout_s: float | None = None) -> wire.StatusMsg:
    """Follow ``…/status`` until goal ``goal_id`` ends; return its final status.

    The progress bar (tqdm, on stderr) shows the distance to the goal as progress
    and the max normal force [N] alongside.
    """
    samples: queue.Queue[bytes | None] = queue.Queue()
    sub = session.declare_subscriber(keys.status, lambda s: samples.put(s.payload.to_bytes()))

    def _on_daemon_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            samples.put(None)  # the daemon went away

    alive = session.liveliness().declare_subscriber(keys.alive_daemon, _on_daemon_token)
    bar = None
    if progress:
        from tqdm import tqdm

        # A terminal gets a live bar; a log file or pipe a line every few seconds.
        redraw_s = 0.1 if sys.stderr.isatty() else 3.0
        bar = tqdm(total=1.0, desc=f"goal {goal_id}", unit="", file=sys.stderr,
                   bar_format="{l_bar}{bar}| {elapsed}{postfix}")
        last_draw = -1e9
    start = time.monotonic()
    d0: float | None = None
    last_seen = time.monotonic()
    try:
        while True:
            if timeout_s is not None and time.monotonic() - start > timeout_s:
                raise NoAnswerError(f"goal {goal_id} did not end within {timeout_s:g} s")
            try:
                raw = samples.get(timeout=0.5)
                if raw is None:
                    raise DaemonUnreachableError(
                        f"the daemon went away while goal {goal_id} ran")
                st = wire.decode_status(raw)
            except queue.Empty:
                st = None
            except InvalidMessageError as err:
                log.warning("bad status message: %s", err)
                continue
            if st is None or st.goal_id != goal_id:
                # preempted, or status samples not arriving: ask for our goal directly
                if st is None and time.monotonic() - last_seen < 2.0:
                    continue
                st = wire.decode_status(request(
                    session, keys.status, wire.encode(wire.StatusRequest(id=goal_id))))
            last_seen = time.monotonic()
            if bar is not None:
                if d0 is None and st.distance_to_goal > 0:
                    d0 = st.distance_to_goal
                frac = 0.0 if not d0 else max(0.0, min(1.0, 1.0 - st.distance_to_goal / d0))
                bar.n = frac if st.state is not wire.GoalState.SUCCEEDED else 1.0
                bar.set_postfix_str(
                    f"{st.state.value}, distance {st.distance_to_goal:.4f}, "
                    f"max f_n {st.max_normal_force_n:.1f} N, bridge {st.bridge.value}",
                    refresh=False)
                now = time.monotonic()
                if now - last_draw >= redraw_s or st.state.terminal:
                    bar.refresh()
                    last_draw = now
            if st.state.terminal:
                return st
    finally:
        if bar is not None:
            bar.close()
        sub.undeclare()
        alive.undeclare()


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=str(default_config_path()), help="scene TOML")
    p.add_argument("--query-timeout", type=float, default=5.0, metavar="S",
                   help="how long to wait for the daemon's reply [s]")
    p.add_argument("--json", action="store_true", help="print replies as JSON")
    zs.add_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wamqp", description="wamqp daemon clients")
    sub = p.add_subparsers(dest="command", required=True)
    g = sub.add_parser("goal", help="send a goal")
    g.add_argument("--object", nargs="+", type=float, metavar="V",
                   help="object goal pose: X Y THETA [m, m, rad] on a planar scene, "
                        "X Y Z QW QX QY QZ [m, m, m, unit quaternion] on a spatial one")
    g.add_argument("--q", nargs="+", type=float, metavar="Q", help="joint goal [rad]")
    g.add_argument("--reachable", type=float, metavar="M",
                   help="object goal M [m] along the grasp's squeeze-free direction "
                        "(sign: direction), instead of --object")
    g.add_argument("--obstacles", metavar="FILE", help="obstacles (JSON or TOML)")
    g.add_argument("--id", help="goal id (default: chosen by the daemon)")
    g.add_argument("--tolerance-q", type=float, metavar="RAD")
    g.add_argument("--tolerance-pos", type=float, metavar="M")
    g.add_argument("--tolerance-theta", "--tolerance-angle", type=float, metavar="RAD",
                   dest="tolerance_theta",
                   help="object angle tolerance [rad] (spatial: of the rotation between "
                        "the object's orientation and the goal's)")
    g.add_argument("--timeout", type=float, metavar="S", help="goal timeout [s]")
    g.add_argument("--wait", action="store_true", help="follow the goal until it ends")
    g.add_argument("--no-progress", action="store_true", help="no progress bar with --wait")
    _common(g)
    c = sub.add_parser("cancel", help="cancel the running goal")
    c.add_argument("--id", help="goal to cancel (default: the running one)")
    _common(c)
    s = sub.add_parser("status", help="print the daemon status")
    s.add_argument("--id", help="status of this goal (default: the current one)")
    _common(s)
    return p


def _print_status(st: wire.StatusMsg, as_json: bool) -> None:
    if as_json:
        print(wire.encode(st).decode())
        return
    err = f" ({st.error_code.value}: {st.error_message})" if st.error_code.value else ""
    print(f"goal {st.goal_id or '-'}: {st.state.value}{err}; elapsed {st.elapsed_s:.2f} s; "
          f"distance {st.distance_to_goal:.4f}; max normal force {st.max_normal_force_n:.2f} N; "
          f"rho {st.rho:.2f} chi {st.chi:.2f}; bridge {st.bridge.value}; "
          f"ticks {st.tick.count} (mean {st.tick.mean_s * 1e3:.2f} ms, "
          f"p99 {st.tick.p99_s * 1e3:.2f} ms, overruns {st.tick.overruns})")
    for line in _pose_and_forces(st):
        print(line)


def _pose_and_forces(st: wire.StatusMsg) -> list[str]:
    """The measured object pose and the per-link forces, labelled by the version's
    components (spatial: position | quaternion, forces ``f_n f_t1 f_t2``)."""
    spatial = st.version == wire.SPATIAL_PROTOCOL_VERSION
    lines = []
    if st.object is not None:
        o = st.object
        lines.append(f"  object [x y z | qw qx qy qz]: {o[0]:.4f} {o[1]:.4f} {o[2]:.4f} | "
                     + " ".join(f"{v:.4f}" for v in o[3:]) if spatial else
                     f"  object [x y theta]: {o[0]:.4f} {o[1]:.4f} {o[2]:.4f}")
    head = "f_n f_t1 f_t2" if spatial else "f_n f_t"
    for name, f in zip(st.links, st.forces, strict=False):
        lines.append(f"  {name}: [{head}] = " + " ".join(f"{v:.2f}" for v in f) + " N")
    return lines


def _goal_request(args: argparse.Namespace, dimension: int = 2,
                  ) -> wire.GoalRequest | wire.GoalRequestV2:
    """The goal message of the ``wamqp goal`` arguments, in the protocol version of a
    scene of ``dimension`` (``--tolerance-theta`` is ``tolerance_angle_rad`` in v2)."""
    msgs = wire.messages(dimension)
    data: dict[str, Any] = {"version": msgs.version}
    if args.object is not None:
        data["object"] = args.object
    if args.reachable is not None:
        data["object"] = _reachable_pose(args)
    if args.q is not None:
        data["q"] = args.q
    if args.obstacles:
        data["obstacles"] = load_obstacles(args.obstacles)
    for arg, key in (("id", "id"), ("tolerance_q", "tolerance_q_rad"),
                     ("tolerance_pos", "tolerance_pos_m"),
                     ("tolerance_theta", msgs.angle_tolerance), ("timeout", "timeout_s")):
        if getattr(args, arg) is not None:
            data[key] = getattr(args, arg)
    try:
        return msgs.goal.model_validate(data)
    except Exception as err:
        from pydantic import ValidationError

        if isinstance(err, ValidationError):
            raise wire.validation_error(err, msgs.goal) from None
        raise


def _reachable_pose(args: argparse.Namespace) -> list[float]:
    """``--reachable``: :func:`wamqp.scenarios.reachable_object_goal` on ``--config``."""
    from wamqp.exceptions import InvalidGoalError
    from wamqp.scenarios import reachable_object_goal

    if args.object is not None:
        raise InvalidGoalError("give either --object or --reachable", field="--reachable")
    cfg = load_config(args.config)
    if cfg.dimension == 3:
        raise InvalidGoalError("the squeeze-free direction is a planar scene's; on a spatial "
                               "scene give --object X Y Z QW QX QY QZ", field="--reachable")
    try:
        goal = reachable_object_goal(cfg, args.reachable)
    except InvalidGoalError as err:
        raise InvalidGoalError(str(err), field="--reachable") from None
    return [float(v) for v in goal.object_pose]


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = load_config(args.config)
        goal = _goal_request(args, cfg.dimension) if args.command == "goal" else None
    except (WamqpError, OSError) as err:
        print(f"wamqp {args.command}: {err}", file=sys.stderr)
        return EXIT_USAGE
    keys = wire.Keys(cfg.robot.name)
    zopts = zs.options_from_args(args, "client", cfg.service.listen, connect_timeout_s=2.0)
    try:
        session = zs.open_session(zopts)
    except Exception as err:
        print(f"wamqp {args.command}: no daemon at {zopts.connect}: {err}", file=sys.stderr)
        return EXIT_UNREACHABLE
    try:
        return _run(args, session, keys, goal)
    except RequestError as err:
        if args.json:
            print(wire.error_reply(err.code, err.message, err.field).decode())
        print(f"wamqp {args.command}: rejected: {err}", file=sys.stderr)
        return EXIT_FAILED
    except NoAnswerError as err:
        print(f"wamqp {args.command}: {err}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except KeyboardInterrupt:
        print(f"wamqp {args.command}: interrupted", file=sys.stderr)
        return EXIT_FAILED
    finally:
        zs.close_session(session)


def _run(args: argparse.Namespace, session: zenoh.Session, keys: wire.Keys,
         goal: wire.GoalRequest | None) -> int:
    t = args.query_timeout
    if args.command == "status":
        payload = wire.encode(wire.StatusRequest(id=args.id)) if args.id else None
        _print_status(wire.decode_status(request(session, keys.status, payload, t)), args.json)
        return EXIT_OK
    if args.command == "cancel":
        rep = wire.decode(wire.CancelReply, request(
            session, keys.cancel, wire.encode(wire.CancelRequest(id=args.id)), t))
        print(wire.encode(rep).decode() if args.json else f"goal {rep.goal_id}: {rep.state.value}")
        return EXIT_OK
    assert goal is not None
    rep = wire.decode(wire.GoalReply, request(session, keys.goal, wire.encode(goal), t,
                                              rejected=GoalRejectedError))
    print(wire.encode(rep).decode() if args.json else f"goal {rep.goal_id}: {rep.state.value}")
    if not args.wait:
        return EXIT_OK
    t0 = time.monotonic()
    st = wait_for_goal(session, keys, rep.goal_id, progress=not args.no_progress)
    if args.json:
        _print_status(st, True)
    else:
        err = f" ({st.error_code.value}: {st.error_message})" if st.error_code.value else ""
        print(f"goal {st.goal_id}: {st.state.value}{err} after {time.monotonic() - t0:.2f} s; "
              f"distance {st.distance_to_goal:.4f}; max normal force during the goal "
              f"{st.goal_max_normal_force_n:.2f} N")
    return EXIT_OK if st.state is wire.GoalState.SUCCEEDED else EXIT_FAILED
