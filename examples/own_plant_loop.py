"""Your own loop: measure, call ``controller.step(state)``, apply the command, repeat.

This is what a hardware bridge does each tick. Here the plant is wamqp's quasi-static
simulator; on a robot, ``measure`` reads the encoders (and, if available, the object
pose and contact forces) and the command goes to the joint velocity servos.

    python examples/own_plant_loop.py [--ticks 3000] [--distance-m 0.02]
"""

from __future__ import annotations

import argparse

import numpy as np

import wamqp


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=3000, help="most ticks to run")
    p.add_argument("--distance-m", type=float, default=0.02, help="along the free direction [m]")
    args = p.parse_args()

    cfg = wamqp.load_config(wamqp.default_config_path())
    plant = wamqp.QuasiStaticSim(cfg)
    controller = wamqp.make_controller(cfg, robot=plant.robot)
    controller.set_goal(wamqp.reachable_object_goal(cfg, distance_m=args.distance_m,
                                                    robot=plant.robot))
    dt_s = cfg.dt_s
    status = wamqp.TickStatus.NO_GOAL
    for tick in range(args.ticks):
        state: wamqp.RobotState = plant.measure(tick * dt_s, seq=tick)
        command: wamqp.Command = controller.step(state)
        d = command.diagnostics
        status = d.status
        if tick % 250 == 0 or status is not wamqp.TickStatus.OK:
            print(f"tick {tick:5d}: {status.value:<22} distance {d.distance_to_goal:.4f}  "
                  f"max f_n {d.max_normal_force_n:5.2f} N  |dq| "
                  f"{np.abs(command.dq_rad_s).max():.3f} rad/s")
        if status in (wamqp.TickStatus.AT_GOAL, wamqp.TickStatus.STALLED,
                      wamqp.TickStatus.GRASP_RANK):
            break
        plant.step(command.dq_rad_s, dt_s)
    _, pose, forces = plant.true_state()
    print(f"final: {status.value} after {tick + 1} ticks; object {np.round(pose, 4).tolist()}; "
          f"max true f_n {forces[:, 0].max():.2f} N")
    return 0 if status is wamqp.TickStatus.AT_GOAL else 1


if __name__ == "__main__":
    raise SystemExit(main())
