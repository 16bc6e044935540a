"""The sticking contacts' tangential stiffness identified in the tick's graph (issue 10,
``contacts.identify_tangential``): on the quasi-static plant, whose sticking contacts
*are* the configured tangential spring, the identification stays at the spring and the
reach is the one without it; on a stiffer spring it finds the plant's; on stock MuJoCo
(tangentially rigid while sticking) it goes to the rigid limit. With
``controller.pending_when_rigid`` the pending motion follows the identified rigidity."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from config_helpers import scaled_plant_reach

from wamqp.config import data_dir, default_config_path, load_config, with_section_keys
from wamqp.control.controller import Controller
from wamqp.control.factory import make_controller
from wamqp.control.stages import rigidity_expression
from wamqp.experiments.cases import make_goal
from wamqp.experiments.robustness import draw_plant, make_matrix_plant
from wamqp.model.contact_maps import RIGID_TANGENTIAL_FACTOR
from wamqp.model.robot import load_robot
from wamqp.parameters import parameter_layout
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import rollout

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)
KT0 = CFG.contacts.tangential_stiffness_n_per_m
#: the rigid limit as a factor of the configured spring (200 at the default scene)
RIGID = RIGID_TANGENTIAL_FACTOR * CFG.contacts.normal_stiffness_n_per_m / KT0
SETTLE_S = 0.1  # as tests/test_robustness_identification.py


def _tangential(ctrl: Controller) -> tuple[np.ndarray, np.ndarray]:
    """``(k̂_t / k_t0, samples)`` per contact from the tick's memory."""
    state = ctrl.functions.memory.view(ctrl._memory, "tangential")
    return np.exp(state[:, 0]), state[:, 5]


def _reach(scale: float, *, identify: bool, duration_s: float = 2.0):
    log, ctrl = scaled_plant_reach(CFG, ROBOT, stiffness_scale=scale, duration_s=duration_s,
                                   identify_tangential=identify)
    return log, *_tangential(ctrl)


def test_on_the_configured_spring_it_stays_at_the_spring_and_the_reach_is_unchanged(
        ) -> None:
    off, _, _ = _reach(1.0, identify=False)
    on, ratio, samples = _reach(1.0, identify=True)
    touching = np.asarray(on.forces_n)[0, :, 0] > 0.0
    assert touching.sum() >= 4 and np.all(samples[touching] > 100)  # it watched them
    assert np.all(ratio[touching] <= 1.05)  # the spring (the lower bound is k_t0)
    np.testing.assert_allclose(ratio[~touching], 1.0)
    assert not samples[~touching].any()
    assert on.outcome == off.outcome == "succeeded"
    assert len(on.t_s) == len(off.t_s)
    np.testing.assert_allclose(np.asarray(on.forces_n), np.asarray(off.forces_n), atol=1e-3)


def test_on_a_stiffer_spring_it_finds_the_plants_and_keeps_the_window() -> None:
    """×5 (normal and tangential spring): per contact 4.3–5.3 × k_t0 measured."""
    log, ratio, _ = _reach(5.0, identify=True)
    fn = np.asarray(log.forces_n)[:, :, 0]
    touching = fn[0] > 0.0
    np.testing.assert_allclose(ratio[touching], 5.0, rtol=0.2)
    later = np.asarray(log.t_s) >= SETTLE_S
    assert fn[:, touching].max() <= CFG.grasp.force_max_n
    assert fn[later][:, touching].min() >= CFG.grasp.force_min_n
    assert log.outcome == "succeeded"


@pytest.mark.parametrize("seed", [1, 2])
def test_on_stock_mujoco_it_goes_to_the_rigid_limit(seed: int) -> None:
    """The matrix's plants (no skins: a sticking contact creeps, it has no tangential
    spring): during the squeeze every touching contact's ``k̂_t`` is at the rigid limit
    (measured: all at it after 3 s on seeds 1 and 2)."""
    cfg = with_section_keys(CFG, "contacts", identify_tangential=True)
    plant = make_matrix_plant(cfg, draw_plant(seed), blind=False)
    ctrl = Controller(cfg, robot=ROBOT)
    ctrl.set_goal(make_goal(cfg, "squeeze", ROBOT))
    log = rollout(ctrl, plant, 3.0, use_qp=True)
    ratio, samples = _tangential(ctrl)
    touching = np.asarray(log.forces_n)[-1, :, 0] > 0.0
    assert touching.sum() >= 4 and np.all(samples[touching] > 500)
    np.testing.assert_allclose(ratio[touching], RIGID, rtol=0.01)


def _rigidity(tangential_log: np.ndarray, active: np.ndarray, idt_hi: float) -> float:
    n = ROBOT.n_joints
    lay = parameter_layout(n)
    P = ca.MX.sym("params", lay.size)
    rho, act = ca.MX.sym("rho", ROBOT.n_capsules), ca.MX.sym("act", ROBOT.n_capsules)
    fn = ca.Function("r", [rho, act, P], [rigidity_expression(
        tangential_log=rho, active=act, params=P, layout=lay)])
    p = np.zeros(lay.size)
    p[lay.slices["idt_hi"]] = idt_hi
    return float(fn(tangential_log, active, p))


def test_rigidity_is_the_share_of_the_log_range_over_the_active_contacts() -> None:
    k = ROBOT.n_capsules
    active = np.zeros(k)
    active[[1, 2]] = 1.0
    rho = np.zeros(k)
    rho[1], rho[2], rho[0] = np.log(RIGID), 0.5 * np.log(RIGID), np.log(RIGID)  # 0 inactive
    assert _rigidity(rho, active, RIGID) == pytest.approx(0.75)
    assert _rigidity(np.zeros(k), active, RIGID) == 0.0
    assert _rigidity(rho, np.zeros(k), RIGID) == 0.0  # no contact
    assert _rigidity(np.zeros(k), active, 1.0) == 1.0  # the model already rigid


def _pending(*, sticking: str, gated: bool, ticks_s: float = 0.5) -> float:
    """Largest pending motion [rad] over a lagging (100 ms) reach's first ticks."""
    plant = QuasiStaticSim(with_section_keys(CFG, "sim", actuator_lag_s=0.1), robot=ROBOT)
    cfg = with_section_keys(
        with_section_keys(CFG, "controller", pending_leak_s=2.0, pending_when_rigid=gated),
        "contacts", sticking=sticking, identify_tangential=True)
    ctrl = Controller(cfg, robot=ROBOT)
    ctrl.set_goal(reachable_object_goal(cfg, robot=ROBOT))
    worst = [0.0]

    class Watch:
        def __getattr__(self, name: str):
            return getattr(ctrl, name)

        def step(self, state):
            cmd = ctrl.step(state)
            worst[0] = max(worst[0], float(np.abs(ctrl.functions.memory.view(
                ctrl._memory, "pending")).max()))
            return cmd

    rollout(Watch(), plant, ticks_s, use_qp=True)  # type: ignore[arg-type]
    return worst[0]


def test_pending_when_rigid_follows_the_identified_rigidity() -> None:
    """The spring plant identified at (or a hair above) the spring: the gated pending
    motion stays ≈ 0 (measured 1.8e−7 rad against ≥ 1e−3 rad ungated); the rigid
    sticking model (rigidity 1) carries the same pending motion gated or not."""
    ungated = _pending(sticking="spring", gated=False)
    assert ungated > 1e-3  # it saw the lag
    assert _pending(sticking="spring", gated=True) < 1e-3 * ungated
    rigid = _pending(sticking="rigid", gated=True)
    assert rigid > 1e-3
    assert rigid == pytest.approx(_pending(sticking="rigid", gated=False), rel=1e-9)


def test_the_tangential_identification_is_planar_only() -> None:
    """Switched on, it acts in the plane; a spatial scene's ``params`` keep it off (3-D:
    not validated, docs/method.md). Off by default."""
    assert not CFG.contacts.identify_tangential
    on = with_section_keys(CFG, "contacts", identify_tangential=True)
    planar = Controller(on, robot=ROBOT)
    assert planar.functions.stages.params.view(planar._params, "idt_on")[0] == 1.0
    default = Controller(CFG, robot=ROBOT)
    assert default.functions.stages.params.view(default._params, "idt_on")[0] == 0.0
    base = load_config(data_dir() / "spatial" / "baxter_box.toml")
    spatial_cfg = with_section_keys(base, "contacts", identify_tangential=True)
    assert spatial_cfg.contacts.identify_tangential
    spatial = make_controller(spatial_cfg)
    assert spatial.functions.stages.params.view(spatial._params, "idt_on")[0] == 0.0
