"""The robustness tests' reach on a quasi-static plant of another stiffness."""

from __future__ import annotations

from wamqp.config import SceneConfig, with_section_keys
from wamqp.control.controller import Controller
from wamqp.model.robot import RobotModel
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import rollout
from wamqp.sim.runlog import RunLog


def scaled_plant_reach(cfg: SceneConfig, robot: RobotModel, *, stiffness_scale: float,
                       duration_s: float, **contacts: object) -> tuple[RunLog, Controller]:
    """The reachable object goal run for ``duration_s`` [s] by the QP controller of
    ``cfg`` with ``contacts`` keys set, on the quasi-static plant whose contacts are
    ``stiffness_scale`` × the configured ones; the log and the controller after it."""
    plant = QuasiStaticSim(with_section_keys(cfg, "sim", stiffness_scale=stiffness_scale),
                           robot=robot)
    tuned = with_section_keys(cfg, "contacts", **contacts)
    ctrl = Controller(tuned, robot=robot)
    ctrl.set_goal(reachable_object_goal(tuned, robot=robot))
    return rollout(ctrl, plant, duration_s, use_qp=True), ctrl
