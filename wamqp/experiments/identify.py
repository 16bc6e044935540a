"""How well the online stiffness identifier (:mod:`wamqp.model.identification`) finds the
contact stiffness of the robustness matrix's plants, watching a sensed QP run.

``python -m wamqp.experiments.identify [--seeds 10] [--goal reach:0.02] [--duration 3]``

Per seed: the matrix's plant (:func:`wamqp.experiments.robustness.draw_plant`), the QP
controller on the goal with forces and pose published; every measured state also feeds
the identifier (prior: the configured ``k_n``; penetrations from the measured, noisy
``q`` and the measured pose). Reported: the plant's calibrated normal stiffness
``k_n × s``, the identified ``k̂`` of the links touching throughout (median over the
links) and its relative error, on the drawn plant and on the same plant without joint
noise. The identifier is only watching: the controller still uses the configured
stiffness.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from wamqp.config import default_config_path, load_config
from wamqp.control.types import RobotState
from wamqp.experiments.cases import make_goal
from wamqp.experiments.report import _table
from wamqp.experiments.robustness import (
    ForceWatch,
    PlantDraw,
    draw_plant,
    make_matrix_plant,
)
from wamqp.model.identification import StiffnessIdentifier, penetrations_m


@dataclass
class IdentifyRow:
    seed: int
    plant_stiffness_n_per_m: float
    noise_rad: float
    identified_n_per_m: float  #: median over the links touching throughout
    noise_free_n_per_m: float  #: the same on the plant without joint noise
    links: int


def _identified(draw: PlantDraw, goal: str, duration_s: float) -> tuple[float, int]:
    """Median k̂ [N/m] over the links touching throughout, and their number."""
    from wamqp.control.controller import Controller
    from wamqp.model.robot import load_robot
    from wamqp.sim.rollout import rollout

    cfg = load_config(default_config_path())
    robot = load_robot(cfg)
    ident = StiffnessIdentifier(prior_n_per_m=cfg.contacts.normal_stiffness_n_per_m)
    est = ident.initial(robot.n_capsules)
    always = np.ones(robot.n_capsules, bool)

    def observe(s: RobotState) -> None:
        nonlocal est, always
        pen = penetrations_m(robot, s.q_rad, s.object_pose, cfg.object.radius_m)
        fn = s.contact_forces_n[:, 0]
        always &= fn > 0.0
        est = ident.update(est, penetration_m=pen, normal_force_n=fn, active=fn > 0.0)

    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(make_goal(cfg, goal, robot))
    rollout(ForceWatch(ctrl, observe), make_matrix_plant(cfg, draw, blind=False),  # type: ignore[arg-type]
            duration_s)
    k = float(np.median(est.stiffness_n_per_m[always])) if always.any() else float("nan")
    return k, int(always.sum())


def identify_seed(seed: int, *, goal: str = "reach:0.02", duration_s: float = 3.0
                  ) -> IdentifyRow:
    """The identifier on seed ``seed``'s plant, with and without its joint noise."""
    draw = draw_plant(seed)
    k_noisy, links = _identified(draw, goal, duration_s)
    k_clean, _ = _identified(replace(draw, joint_noise_rad=0.0), goal, duration_s)
    k0 = load_config(default_config_path()).contacts.normal_stiffness_n_per_m
    return IdentifyRow(seed, k0 * draw.stiffness_scale, draw.joint_noise_rad, k_noisy,
                       k_clean, links)


def table(rows: Sequence[IdentifyRow]) -> str:
    def err(k: float, true: float) -> str:
        return f"{100 * (k / true - 1):+.0f} %"

    return _table(
        ["seed", "plant k_n [kN/m]", "noise σ [mrad]", "links", "k̂ [kN/m]", "error",
         "k̂ without the noise [kN/m]", "error"],
        [[str(r.seed), f"{r.plant_stiffness_n_per_m / 1e3:.1f}", f"{1e3 * r.noise_rad:.2f}",
          str(r.links), f"{r.identified_n_per_m / 1e3:.1f}",
          err(r.identified_n_per_m, r.plant_stiffness_n_per_m),
          f"{r.noise_free_n_per_m / 1e3:.1f}",
          err(r.noise_free_n_per_m, r.plant_stiffness_n_per_m)] for r in rows])


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wamqp.experiments.identify",
                                description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--goal", default="reach:0.02")
    p.add_argument("--duration", type=float, default=3.0)
    args = p.parse_args(argv)
    rows = [identify_seed(s, goal=args.goal, duration_s=args.duration)
            for s in range(args.seeds)]
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
