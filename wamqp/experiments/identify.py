"""How well the online stiffness identifier (:mod:`wamqp.model.identification`) finds the
contact stiffness of the robustness matrix's plants, watching a sensed QP run.

``python -m wamqp.experiments.identify [--seeds 10] [--goal reach:0.02] [--duration 3]
[--efforts]``

Per seed: the matrix's plant (:func:`wamqp.experiments.robustness.draw_plant`), the QP
controller on the goal with forces and pose published; every measured state also feeds
the identifier (prior: the configured ``k_n``; penetrations from the measured, noisy
``q`` and the measured pose). Reported: the plant's calibrated normal stiffness
``k_n × s``, the identified ``k̂`` of the links touching throughout (median over the
links) and its relative error, on the drawn plant and on the same plant without joint
noise. This identifier only watches (the numpy evaluation of the update the tick's
graph embeds); the controller runs with its config's ``contacts.identify_stiffness``.

``--efforts``: on the same sensed runs, the torque the effort-based force estimate
would have to explain wrongly, ``‖τ − Jᵀ f‖_∞`` [N·m] with ``f`` the true forces and
``J`` the true contact Jacobian, per tick (median and 95th percentile), for the raw
efforts and for the efforts less the arms' inertial torque
(:meth:`wamqp.model.effort.ArmDynamics.contact_torque_nm`, ``q̈`` from two measured ``q̇``).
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


@dataclass
class EffortRow:
    seed: int
    raw_median_nm: float
    raw_p95_nm: float
    corrected_median_nm: float
    corrected_p95_nm: float


def effort_residuals(seed: int, *, goal: str = "reach:0.02", duration_s: float = 3.0
                     ) -> EffortRow:
    """``‖τ − Jᵀ f‖_∞`` per tick on a sensed run of seed ``seed``'s plant (module
    docstring), raw and less the inertial torque."""
    from wamqp.control.controller import Controller
    from wamqp.model.effort import ArmDynamics
    from wamqp.model.grasp import sticking_maps_at
    from wamqp.model.robot import load_robot
    from wamqp.sim.rollout import rollout

    cfg = load_config(default_config_path())
    robot = load_robot(cfg)
    arm = ArmDynamics(robot)
    plant = make_matrix_plant(cfg, draw_plant(seed), blind=False)
    dt = 1.0 / cfg.controller.rate_hz
    prev: list[np.ndarray] = []
    raw: list[float] = []
    fixed: list[float] = []

    def observe(s: RobotState) -> None:
        q, pose, f = plant.true_state()
        touching = f[:, 0] > 0.0
        if prev and touching.any():
            maps = sticking_maps_at(robot, q, pose, cfg.object.radius_m,
                                    cfg.contacts.normal_stiffness_n_per_m,
                                    cfg.contacts.tangential_stiffness_n_per_m,
                                    cfg.robot.joint_stiffness_nm_per_rad)
            if maps.J.shape[0] == 2 * int(touching.sum()):  # same contact set
                jtf = maps.J.T @ f[touching].reshape(-1)
                tau_c = arm.contact_torque_nm(q_rad=s.q_rad, dq_rad_s=s.dq_rad_s,
                                              dq_prev_rad_s=prev[-1], dt_s=dt,
                                              effort_nm=s.effort_nm)
                raw.append(float(np.max(np.abs(s.effort_nm - jtf))))
                fixed.append(float(np.max(np.abs(tau_c - jtf))))
        prev[:] = [np.asarray(s.dq_rad_s, float)]

    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(make_goal(cfg, goal, robot))
    rollout(ForceWatch(ctrl, observe), plant, duration_s)  # type: ignore[arg-type]
    r, c = np.asarray(raw), np.asarray(fixed)
    return EffortRow(seed, *(float(np.percentile(x, p)) if x.size else float("nan")
                             for x in (r, c) for p in (50, 95)))  # type: ignore[arg-type]


def effort_table(rows: Sequence[EffortRow]) -> str:
    return _table(["seed", "raw median [N·m]", "raw p95 [N·m]", "less M q̈ + c: median",
                   "p95"],
                  [[str(r.seed), f"{r.raw_median_nm:.3f}", f"{r.raw_p95_nm:.3f}",
                    f"{r.corrected_median_nm:.3f}", f"{r.corrected_p95_nm:.3f}"]
                   for r in rows])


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
    p.add_argument("--efforts", action="store_true",
                   help="the effort residuals instead of the stiffness identification")
    args = p.parse_args(argv)
    if args.efforts:
        print(effort_table([effort_residuals(s, goal=args.goal, duration_s=args.duration)
                            for s in range(args.seeds)]))
        return 0
    rows = [identify_seed(s, goal=args.goal, duration_s=args.duration)
            for s in range(args.seeds)]
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
