"""``wamqp run``: one goal in closed loop on the quasi-static model, offline, no network.

:func:`run_offline` is the same run from Python (``wamqp.run_offline``).

Examples::

    wamqp run --scenario squeeze                 # QP controller: stops, forces kept
    wamqp run --scenario squeeze --field naive --no-qp   # the baseline: crushes
    wamqp run --scenario reach --distance-m 0.03 --plot out/reach.png
    wamqp run --object 0.02 0.30 -0.14 --json

Exit status 0 when the run ended as the scenario expects (reach: succeeded;
squeeze with the QP: jam_avoided_no_progress), 1 otherwise, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence

import numpy as np

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.control.controller import Controller
from wamqp.control.types import Goal
from wamqp.exceptions import WamqpError
from wamqp.model.robot import load_robot
from wamqp.scenarios import reachable_object_goal, squeeze_goal
from wamqp.sim.plant import Plant
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import rollout, run_goal
from wamqp.sim.runlog import RunLog

log = logging.getLogger("wamqp.run")


def _check_duration(duration_s: float, name: str) -> None:
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise WamqpError("must be a positive number of seconds", field=name)


def run_offline(cfg: SceneConfig, goal: Goal, *, duration_s: float = 10.0,
                controller: Controller | None = None, plant: Plant | None = None,
                field: str | None = None, use_qp: bool = True) -> RunLog:
    """Run ``goal`` in closed loop offline (no network) and return the :class:`RunLog`.

    The plant is ``plant`` or a fresh :class:`~wamqp.sim.quasistatic.QuasiStaticSim` on
    ``cfg``; the controller is ``controller`` or :func:`~wamqp.control.factory.make_controller`
    on ``cfg`` (with ``field`` overriding ``controller.field``). It ticks at
    ``controller.rate_hz`` for at most ``duration_s`` [s] of simulated time and stops
    early at a terminal tick (``RunLog.outcome``: ``succeeded``,
    ``jam_avoided_no_progress``, ``grasp_lost``, else ``timeout``). ``use_qp=False``
    sends the field's velocity, scaled into the limits, instead of the QP's: the
    baseline that jams.

    Raises :class:`~wamqp.exceptions.InvalidGoalError` for a goal the controller rejects
    and :class:`~wamqp.exceptions.WamqpError` naming ``duration_s`` unless it is a
    positive finite number.
    """
    _check_duration(duration_s, "duration_s")
    if controller is None:
        return run_goal(cfg, goal, duration_s, field=field, use_qp=use_qp, plant=plant)
    if field is not None:
        raise WamqpError("give field or controller, not both (the controller has one)",
                         field="field")
    controller.set_goal(goal)
    plant = plant if plant is not None else QuasiStaticSim(cfg, robot=controller.robot)
    return rollout(controller, plant, duration_s, use_qp=use_qp)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="wamqp run", description=__doc__.split("\n")[0])
    p.add_argument("--config", default=str(default_config_path()), help="scene TOML")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--scenario", choices=["reach", "squeeze"], default="reach")
    g.add_argument("--object", nargs=3, type=float, metavar=("X_M", "Y_M", "THETA_RAD"))
    p.add_argument("--distance-m", type=float, default=0.025,
                   help="reach: distance along the free direction [m]")
    p.add_argument("--field", choices=["naive", "perturbed"], default=None)
    p.add_argument("--no-qp", action="store_true", help="send the field's velocity, no QP")
    p.add_argument("--duration-s", type=float, default=10.0)
    p.add_argument("--plot", default=None, help="write a PNG of the run here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        cfg = load_config(args.config)
        robot = load_robot(cfg)
        if args.object is not None:
            goal = Goal(object_pose=np.asarray(args.object, dtype=float))
            expected = "succeeded"
        elif args.scenario == "squeeze":
            goal = squeeze_goal(cfg, robot)
            expected = "timeout" if args.no_qp else "jam_avoided_no_progress"
        else:
            goal = reachable_object_goal(cfg, args.distance_m, robot)
            expected = "succeeded"
        _check_duration(args.duration_s, "--duration-s")
        t0 = time.perf_counter()
        run = run_offline(cfg, goal, duration_s=args.duration_s, field=args.field,
                          use_qp=not args.no_qp, plant=QuasiStaticSim(cfg, robot=robot))
    except WamqpError as err:
        print(f"wamqp run: {err}", file=sys.stderr)
        return 2
    arrays = run.arrays()
    fn = arrays["forces_n"][:, :, 0]
    touching = fn[0] > 0
    final_pose = arrays["object_pose"][-1]
    summary = {
        "outcome": run.outcome,
        "expected": expected,
        "sim_time_s": float(arrays["t_s"][-1]),
        "cpu_time_s": time.perf_counter() - t0,
        "max_normal_force_n": float(fn.max()),
        "min_normal_force_n": float(fn[:, touching].min()) if touching.any() else 0.0,
        "force_window_n": [cfg.grasp.force_min_n, cfg.grasp.force_max_n],
        "final_object_pose": final_pose.tolist(),
        "object_displacement_m": float(
            np.linalg.norm(final_pose[:2] - arrays["object_pose"][0][:2])),
    }
    if goal.q_rad is not None:
        summary["final_joint_error_rad"] = float(np.abs(arrays["q_rad"][-1] - goal.q_rad).max())
    if goal.object_pose is not None:
        summary["final_object_error_m"] = float(
            np.linalg.norm(final_pose[:2] - goal.object_pose[:2]))
    if args.plot:
        from wamqp.plotting import plot_run

        name = args.scenario if args.object is None else "object goal"
        plot_run(run, cfg, args.plot, title=f"{name} — {run.outcome}")
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k:>24}: {v}")
    return 0 if run.outcome == expected else 1


if __name__ == "__main__":
    sys.exit(main())
