"""The servo's pending motion in the QP's forces (issue 10, ``controller.pending_leak_s``):
on the quasi-static plant with 100 ms of actuator lag the reach's forces leave the
window without it and stay in with it; without lag the pending motion stays ≈ 0."""

from __future__ import annotations

import numpy as np

from wamqp.config import default_config_path, load_config, with_section_keys
from wamqp.control.controller import Controller
from wamqp.model.robot import load_robot
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import rollout

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)


def _reach(*, lag_s: float, leak_s: float, duration_s: float = 6.0):
    plant = QuasiStaticSim(with_section_keys(CFG, "sim", actuator_lag_s=lag_s), robot=ROBOT)
    # the pending motion itself, not gated by the tangential identification's rigidity
    cfg = with_section_keys(CFG, "controller", pending_leak_s=leak_s, pending_when_rigid=False)
    ctrl = Controller(cfg, robot=ROBOT)
    ctrl.set_goal(reachable_object_goal(cfg, robot=ROBOT))
    pending: list[float] = []

    class Watch:
        def __getattr__(self, name: str):
            return getattr(ctrl, name)

        def step(self, state):
            cmd = ctrl.step(state)
            pending.append(float(np.abs(ctrl.functions.memory.view(
                ctrl._memory, "pending")).max()))
            return cmd

    log = rollout(Watch(), plant, duration_s, use_qp=True)  # type: ignore[arg-type]
    fn = np.asarray(log.forces_n)[:, :, 0]
    return log, fn[:, fn[0] > 0.0], np.array(pending)


def test_with_the_pending_motion_a_lagging_servo_keeps_the_forces_in_the_window() -> None:
    f_lo, f_hi = CFG.grasp.force_min_n, CFG.grasp.force_max_n
    _, off, _ = _reach(lag_s=0.1, leak_s=0.0)
    log, on, pending = _reach(lag_s=0.1, leak_s=2.0)
    assert off.min() < f_lo  # the lag takes a contact out of the window
    assert f_lo <= on.min() and on.max() <= f_hi
    assert log.outcome == "succeeded"
    assert pending.max() > 1e-3  # [rad]: it saw the lag


def test_without_lag_the_pending_motion_stays_negligible() -> None:
    _, _, pending = _reach(lag_s=0.0, leak_s=2.0, duration_s=0.5)
    assert pending.max() < 1e-6
