"""Offline closed loop: a controller driving a plant, tick by tick, into a :class:`RunLog`."""

from __future__ import annotations

import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.factory import make_controller
from wamqp.control.types import Goal, TickStatus
from wamqp.field.fields import scale_into_limits
from wamqp.sim.plant import TruthPlant
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.runlog import RunLog

#: Tick outcomes that end a run, and the goal outcome they mean.
TERMINAL = {TickStatus.AT_GOAL: "succeeded", TickStatus.STALLED: "jam_avoided_no_progress",
            TickStatus.GRASP_RANK: "grasp_lost"}


def rollout(controller: Controller, plant: TruthPlant, duration_s: float,
            use_qp: bool = True) -> RunLog:
    """Run ``controller`` (goal already set) on ``plant`` for at most ``duration_s``.

    With ``use_qp=False`` the plant gets the field's nominal velocity scaled into the
    velocity limits (the baselines: naive field, perturbed field without the QP); such
    a run ends only at the goal or at the time limit — nothing stops it from jamming.
    The log holds the plant's *true* state, not the controller's estimates.
    """
    cfg = controller.cfg
    dt_s = controller.dt_s
    log = RunLog(list(plant.link_names), cfg.grasp.force_min_n, cfg.grasp.force_max_n)
    vmax = controller.velocity_max_rad_s
    t = 0.0
    for i in range(round(duration_s / dt_s)):
        state = plant.measure(t, seq=i)
        if i == 0:  # as the service does when a bridge's stream starts
            controller.reset(state)
        cmd = controller.step(state)
        d = cmd.diagnostics
        if use_qp:
            dq = cmd.dq_rad_s
        elif d.status == TickStatus.AT_GOAL:
            dq = np.zeros(controller.n_joints)
        else:
            dq = scale_into_limits(controller.last_field_u, vmax)
        q, pose, forces = plant.true_state()
        log.append(t, q, pose, forces, dq, d.rho, d.chi, d.lyapunov, d.lyapunov_slack,
                   d.status.value)
        if d.status in TERMINAL and (use_qp or d.status == TickStatus.AT_GOAL):
            log.outcome = TERMINAL[d.status]
            return log
        plant.step(dq, dt_s)
        t += dt_s
    log.outcome = "timeout"
    return log


def run_goal(cfg: SceneConfig, goal: Goal, duration_s: float = 20.0, field: str | None = None,
             use_qp: bool = True, plant: TruthPlant | None = None) -> RunLog:
    """Closed loop of one goal on the quasi-static plant (or the given ``plant``)."""
    plant = plant if plant is not None else QuasiStaticSim(cfg)
    ctrl = make_controller(cfg, robot=getattr(plant, "robot", None), field=field)
    ctrl.set_goal(goal)
    return rollout(ctrl, plant, duration_s, use_qp=use_qp)
