"""``wamqp demo`` (``make demo``): the daemon and the simulated bridge on loopback.

Starts ``wamqp daemon`` on a free loopback port, then for each scenario a fresh
``wamqp sim`` bridge (lockstep by default, ``--realtime`` for real time), sends the
scenario's goal, follows it with a progress bar, stops the bridge (which writes the
run record) and plots the run:

* ``squeeze`` — the arms close on the object: the naive field would crush it
  (jam); the controller must stop with ``jam_avoided_no_progress`` and the forces
  inside the window.
* ``reachable`` — the object moved along its squeeze-free direction: succeeds.
* ``lift`` — a spatial scene (``--scene baxter_box``, protocol version 2): the arms
  lift the box 1 cm from where the bridge measures it; succeeds, forces in the window.

Prints a summary (goal status, time, max normal force, final error), writes
``<out>/demo-<scenario>.png`` and stops every process it started — also on
Ctrl-C and on errors. Exit status 0 when every scenario ended as expected.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

import zenoh

from wamqp.config import SceneConfig, data_dir, default_config_path, load_config
from wamqp.exceptions import ConfigError
from wamqp.service import protocol as wire
from wamqp.service import zenoh_session as zs
from wamqp.service.client import request, wait_bridge_alive, wait_for_goal
from wamqp.service.launch import Child, free_loopback_port
from wamqp.sim.runlog import RunLog, load_runlog

log = logging.getLogger("wamqp.demo")


@dataclass
class Outcome:
    scenario: str
    goal_id: str
    state: str
    error_code: str
    wall_s: float
    sim_s: float
    max_force_n: float
    min_force_n: float
    final_error: float
    plot: Path | None
    expected: bool


class Children:
    """The processes this demo started; :meth:`stop_all` ends each by its own handle."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, Child] = {}

    def start(self, name: str, args: list[str]) -> Child:
        p = Child(args, self.out / f"{name}.log", name)
        self.procs[name] = p
        log.info("started %s (pid %d): wamqp %s", name, p.pid, " ".join(args))
        return p

    def stop(self, name: str) -> int | None:
        p = self.procs.pop(name, None)
        if p is None:
            return None
        code = p.stop()
        if code == -signal.SIGKILL:
            log.warning("%s (pid %d) did not stop on SIGINT; it was killed", name, p.pid)
        return code

    def stop_all(self) -> None:
        for name in list(reversed(self.procs)):
            self.stop(name)


#: The spatial demo's lift [m] and its position tolerance [m] (the lift itself is done
#: to ≈ 1 mm; the box drifts ≈ 3 mm fore-aft, the grasp's weakest direction).
LIFT_M = 0.01
LIFT_TOLERANCE_M = 0.004


def _goal_for(cfg: SceneConfig, scenario: str, start: wire.StatusMsg,
              ) -> wire.GoalRequest | wire.GoalRequestV2:
    from wamqp import scenarios

    if scenario == "lift":  # version 2: [x, y, z, qw, qx, qy, qz], 1 cm up
        if start.object is None:
            raise ConfigError("the bridge does not publish the object pose",
                              field="sim.publish_object")
        x, y, z, *quat = start.object
        return wire.GoalRequestV2(version=wire.SPATIAL_PROTOCOL_VERSION,
                                  id=f"demo-{scenario}-{int(time.time())}",
                                  object=[x, y, z + LIFT_M, *quat],
                                  tolerance_pos_m=LIFT_TOLERANCE_M, timeout_s=120.0)
    if scenario == "squeeze":
        g = scenarios.squeeze_goal(cfg)
        return wire.GoalRequest(id=f"demo-{scenario}-{int(time.time())}",
                                q=[float(v) for v in g.q_rad], timeout_s=120.0)
    g = scenarios.reachable_object_goal(cfg)
    return wire.GoalRequest(id=f"demo-{scenario}-{int(time.time())}",
                            object=[float(v) for v in g.object_pose], timeout_s=120.0)


def _expected(scenario: str, st: wire.StatusMsg, fmin: float, fmax: float, cfg: SceneConfig,
              ) -> bool:
    window = cfg.grasp.force_min_n <= fmin and fmax <= cfg.grasp.force_max_n
    if scenario == "squeeze":
        ok_end = st.state is wire.GoalState.SUCCEEDED or (
            st.error_code is wire.ErrorCode.JAM_AVOIDED_NO_PROGRESS)
    else:
        ok_end = st.state is wire.GoalState.SUCCEEDED
    return ok_end and window


def scenarios_for(cfg: SceneConfig, choice: str) -> list[str]:
    """The scenarios ``--scenario choice`` runs on ``cfg`` (a spatial scene: ``lift``)."""
    spatial = ["lift"]
    planar = ["squeeze", "reachable"]
    if choice == "both":
        return spatial if cfg.dimension == 3 else planar
    if (choice in spatial) != (cfg.dimension == 3):
        kind = "spatial" if choice in spatial else "planar"
        raise ConfigError(f"scenario {choice!r} is for {kind} scenes", field="--scenario")
    return [choice]


def scene_config_path(name: str) -> Path:
    """``--scene NAME``: ``config/scenes/NAME.toml``, else ``config/spatial/NAME.toml``."""
    for folder in ("scenes", "spatial"):
        path = data_dir() / folder / f"{name}.toml"
        if path.is_file():
            return path
    raise ConfigError(f"no scene {name!r} in config/scenes or config/spatial", field="--scene")


def plot_force_trace(runlog: RunLog, path: Path, title: str) -> Path:
    """A spatial run's plot: the normal force of each touching link against the force
    window, and the object's height, over time (the 3-D scene drawing is not here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    arr = runlog.arrays()
    t, forces, pose = arr["t_s"], arr["forces_n"], arr["object_pose"]
    fig, (ax_f, ax_z) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True,
                                     gridspec_kw={"height_ratios": [2.0, 1.0]})
    ax_f.axhspan(runlog.force_min_n, runlog.force_max_n, color="tab:green", alpha=0.08,
                 label="force window")
    for k, name in enumerate(runlog.link_names):
        if forces.size and np.any(forces[:, k, 0] > 0):
            ax_f.plot(t, forces[:, k, 0], label=name, linewidth=1.2)
    ax_f.set_ylabel("normal force f_n [N]")
    ax_f.set_ylim(bottom=0.0, top=max(runlog.force_max_n * 1.15,
                                      runlog.max_normal_force_n * 1.1))
    ax_f.legend(loc="upper right", fontsize=8)
    ax_f.grid(alpha=0.3)
    if pose.size:
        ax_z.plot(t, 1e3 * (pose[:, 2] - pose[0, 2]), "r-", linewidth=1.5)
    ax_z.set_ylabel("object rise z − z₀ [mm]")
    ax_z.set_xlabel("t [s]")
    ax_z.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_scenario(scenario: str, cfg: SceneConfig, args: argparse.Namespace, kids: Children,
                 session: zenoh.Session, keys: wire.Keys, endpoint: str) -> Outcome:
    record = args.out / f"run-{scenario}.npz"
    record.unlink(missing_ok=True)
    bridge_args = ["sim", "--config", args.config, "--connect", endpoint,
                   "--record", str(record)]
    if not args.realtime:
        bridge_args.append("--lockstep")
    kids.start(f"bridge-{scenario}", bridge_args)
    start = wait_bridge_alive(session, keys, 60.0)
    goal = _goal_for(cfg, scenario, start)
    print(f"\n[{scenario}] sending goal {goal.id}: "
          + (f"q = {[round(v, 3) for v in goal.q]}" if goal.q else
             f"object = {[round(v, 4) for v in goal.object]}"))
    t0 = time.monotonic()
    rep = wire.decode(wire.GoalReply, request(session, keys.goal, wire.encode(goal)))
    st = wait_for_goal(session, keys, rep.goal_id, progress=not args.no_progress,
                       timeout_s=args.goal_wait)
    wall = time.monotonic() - t0
    kids.stop(f"bridge-{scenario}")
    runlog = load_runlog(record) if record.is_file() else None
    plot = None
    fmax = st.goal_max_normal_force_n
    fmin = cfg.grasp.force_min_n
    sim_s = 0.0
    if runlog is not None and runlog.t_s:
        fmax = runlog.max_normal_force_n
        fmin = runlog.min_active_normal_force_n
        sim_s = runlog.t_s[-1] - runlog.t_s[0]
        runlog.outcome = f"{scenario}: {st.state.value}" + (
            f" ({st.error_code.value})" if st.error_code.value else "")
        title = f"wamqp demo — {runlog.outcome}"
        if cfg.dimension == 3:
            plot = plot_force_trace(runlog, args.out / f"demo-{scenario}.png", title)
        else:
            from wamqp.plotting import plot_run

            plot = plot_run(runlog, cfg, args.out / f"demo-{scenario}.png", title=title)
    return Outcome(scenario, rep.goal_id, st.state.value, st.error_code.value, wall, sim_s,
                   fmax, fmin, st.distance_to_goal, plot,
                   _expected(scenario, st, fmin, fmax, cfg))


def _summary(outcomes: list[Outcome], cfg: SceneConfig) -> str:
    lines = ["", "wamqp demo summary "
             f"(force window [{cfg.grasp.force_min_n:g}, {cfg.grasp.force_max_n:g}] N)",
             f"{'scenario':<10} {'status':<36} {'wall [s]':>8} {'sim [s]':>8} "
             f"{'max f_n [N]':>11} {'min f_n [N]':>11} {'final err':>10}  ok"]
    for o in outcomes:
        status = o.state + (f" ({o.error_code})" if o.error_code else "")
        lines.append(f"{o.scenario:<10} {status:<36} {o.wall_s:8.2f} {o.sim_s:8.2f} "
                     f"{o.max_force_n:11.2f} {o.min_force_n:11.2f} {o.final_error:10.4f}  "
                     f"{'yes' if o.expected else 'NO'}")
    for o in outcomes:
        if o.plot:
            lines.append(f"plot: {o.plot}")
    return "\n".join(lines)


def _raise_interrupt(signum: int, _frame: FrameType | None) -> None:
    """SIGINT/SIGTERM → KeyboardInterrupt: the clean-up path of Ctrl-C."""
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wamqp demo", description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(default_config_path()), help="scene TOML")
    p.add_argument("--scene", default=None, metavar="NAME",
                   help="a shipped scene instead of --config (config/scenes or "
                        "config/spatial; baxter_box: the spatial demo)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    p.add_argument("--scenario", choices=["squeeze", "reachable", "lift", "both"],
                   default="both", help="both: squeeze and reachable (planar), lift (spatial)")
    p.add_argument("--realtime", action="store_true", help="real-time bridge, not lockstep")
    p.add_argument("--port", type=int, default=None, help="loopback TCP port (default: free)")
    p.add_argument("--goal-wait", type=float, default=300.0, metavar="S",
                   help="give up on a goal after this long [s]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s demo: %(message)s")
    try:
        if args.scene is not None:
            args.config = str(scene_config_path(args.scene))
        cfg = load_config(args.config)
        scen = scenarios_for(cfg, args.scenario)
    except ConfigError as err:
        print(f"wamqp demo: {err}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    endpoint = f"tcp/127.0.0.1:{args.port or free_loopback_port()}"
    keys = wire.Keys(cfg.robot.name)
    kids = Children(args.out)
    session = None
    outcomes: list[Outcome] = []
    # Explicit handlers: SIGINT may arrive ignored (background jobs of a script).
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        kids.start("daemon", ["daemon", "--config", args.config, "--listen", endpoint])
        session = zs.open_session(zs.SessionOptions(mode="client", connect=[endpoint],
                                                    connect_timeout_s=60.0))
        for s in scen:
            outcomes.append(run_scenario(s, cfg, args, kids, session, keys, endpoint))
    except KeyboardInterrupt:
        print("\nwamqp demo: interrupted; stopping the processes it started", file=sys.stderr)
        return 130
    except Exception as err:
        log.exception("demo failed")
        print(f"wamqp demo: failed: {err} (logs in {args.out})", file=sys.stderr)
        return 1
    finally:
        zs.close_session(session)
        kids.stop_all()
        for sig, handler in old.items():
            signal.signal(sig, handler)
    print(_summary(outcomes, cfg))
    return 0 if outcomes and all(o.expected for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
