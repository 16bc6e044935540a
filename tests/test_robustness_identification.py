"""The contact stiffness identified in the tick's graph (issue 10): on the quasi-static
plant whose contacts are ×5 or ×0.2 the configured ``k_n``, the controller's memory
converges to the plant's stiffness during a reach, the forces stay in the window, and
the graph's update is the function the numpy identifier evaluates."""

from __future__ import annotations

import numpy as np
import pytest
from config_helpers import scaled_plant_reach

from wamqp.config import default_config_path, load_config, with_section_keys
from wamqp.control.controller import Controller
from wamqp.model.identification import StiffnessIdentifier
from wamqp.model.robot import load_robot
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import rollout

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)
K0 = CFG.contacts.normal_stiffness_n_per_m
#: the plant's forces may start outside the window (a soft plant at the configured
#: grasp); from this time on [s] they must be inside
SETTLE_S = 0.1


def _reach(scale: float, *, identify: bool, duration_s: float = 2.0):
    log, ctrl = scaled_plant_reach(CFG, ROBOT, stiffness_scale=scale, duration_s=duration_s,
                                   identify_stiffness=identify)
    state = ctrl.functions.memory.view(ctrl._memory, "stiffness")
    return log, K0 * np.exp(state[:, 0]), state[:, 5]


@pytest.mark.parametrize("scale", [5.0, 0.2])
def test_identification_converges_in_the_tick_and_the_forces_stay_in_the_window(
        scale: float) -> None:
    log, k_hat, samples = _reach(scale, identify=True)
    fn = np.asarray(log.forces_n)[:, :, 0]
    touching = fn[0] > 0.0
    assert touching.sum() >= 4
    assert np.all(samples[touching] > 100)  # it watched them
    np.testing.assert_allclose(k_hat[touching], scale * K0, rtol=0.05)
    np.testing.assert_allclose(k_hat[~touching], K0)  # never touched: the prior
    later = np.asarray(log.t_s) >= SETTLE_S
    f_lo, f_hi = CFG.grasp.force_min_n, CFG.grasp.force_max_n
    assert fn[:, touching].max() <= f_hi
    assert fn[later][:, touching].min() >= f_lo


def test_on_the_stiff_plant_the_identified_model_reaches_where_the_nominal_one_stalls(
        ) -> None:
    """×5: with the configured ``k_n`` the reach ends ``jam_avoided_no_progress``; with
    the identified one it succeeds (docs/method.md, Robustness)."""
    nominal, _, _ = _reach(5.0, identify=False, duration_s=3.0)
    identified, _, _ = _reach(5.0, identify=True, duration_s=3.0)
    assert nominal.outcome == "jam_avoided_no_progress"
    assert identified.outcome == "succeeded"


def test_off_the_memory_stays_at_the_prior_and_the_numpy_identifier_is_the_graph_update(
        ) -> None:
    _, k_hat, samples = _reach(5.0, identify=False, duration_s=0.2)
    np.testing.assert_allclose(k_hat, K0)
    assert not samples.any()
    # the numpy API evaluates the same ca.Function the graph embeds
    ident = StiffnessIdentifier(prior_n_per_m=K0,
                                bounds=tuple(CFG.contacts.stiffness_bounds),
                                forgetting=CFG.contacts.stiffness_forgetting,
                                prior_weight_n2=CFG.contacts.stiffness_prior_weight_n2)
    est = ident.initial(2)
    for d in 5e-4 + 2e-4 * np.sin(np.arange(400) / 7.0):
        est = ident.update(est, penetration_m=np.full(2, d),
                           normal_force_n=np.array([5 * K0 * d, 0.2 * K0 * d]),
                           active=np.ones(2, bool))
    np.testing.assert_allclose(est.stiffness_n_per_m, [5 * K0, 0.2 * K0], rtol=0.05)


def _blind_reach(scale: float, *, identify_blind: bool):
    """The reach on the quasi-static plant at ``scale`` × the configured ``k_n``, blind
    (q, q̇ and efforts only)."""
    sim = CFG.sim.model_validate({**CFG.sim.model_dump(), "stiffness_scale": scale,
                                  "publish_object": False, "publish_forces": False})
    plant = QuasiStaticSim(CFG.model_copy(update={"sim": sim}), robot=ROBOT)
    cfg = with_section_keys(CFG, "contacts", identify_blind=identify_blind)
    ctrl = Controller(cfg, robot=ROBOT)
    ctrl.set_goal(reachable_object_goal(cfg, robot=ROBOT))
    log = rollout(ctrl, plant, 2.0, use_qp=True)
    state = ctrl.functions.memory.view(ctrl._memory, "stiffness")
    return log, K0 * np.exp(state[:, 0]), state[:, 5]


@pytest.mark.parametrize("scale", [5.0, 0.2])
def test_blind_identification_converges_to_the_pooled_stiffness(scale: float) -> None:
    """Blind (``contacts.identify_blind``): the efforts' estimate against the model's
    penetration gives one pooled ``k̂`` within 10 % of the plant's (measured 5.35 and
    0.192 × k₀); off, the memory stays at the prior."""
    log, k_hat, samples = _blind_reach(scale, identify_blind=True)
    touching = np.asarray(log.forces_n)[0, :, 0] > 0.0
    assert touching.sum() >= 4 and np.all(samples[touching] > 100)
    np.testing.assert_allclose(k_hat, scale * K0, rtol=0.10)
    _, k_off, samples_off = _blind_reach(scale, identify_blind=False)
    np.testing.assert_allclose(k_off, K0)
    assert not samples_off.any()


def test_blind_identification_keeps_the_stiff_plants_reach_in_the_window() -> None:
    """At ×5, blind: with the configured ``k_n`` a contact dips to 0.42 N (below f_min =
    1 N) in the reach's first 0.1 s and the peak comes to 24.8 N (f_max 25 N); with the
    blind identification the forces stay within 1.41–13.4 N throughout and the reach
    succeeds sooner (1.18 against 1.36 s)."""
    f_lo, f_hi = CFG.grasp.force_min_n, CFG.grasp.force_max_n
    peaks = {}
    for on in (False, True):
        log, _, _ = _blind_reach(5.0, identify_blind=on)
        fn = np.asarray(log.forces_n)[:, :, 0]
        touching = fn[0] > 0.0
        assert log.outcome == "succeeded"
        low, peaks[on] = fn[:, touching].min(), fn.max()
        assert (low >= f_lo) if on else (low < f_lo)
    assert peaks[True] < 0.6 * f_hi < peaks[False] <= f_hi
