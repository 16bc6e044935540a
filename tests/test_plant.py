"""One plant protocol: every plant the loops drive offers what both loops call."""

from __future__ import annotations

import inspect

from wamqp.benchmarks.latency import KinematicPlant
from wamqp.config import SceneConfig
from wamqp.service import bridge
from wamqp.sim import rollout
from wamqp.sim.plant import Plant, TruthPlant
from wamqp.sim.quasistatic import QuasiStaticSim


def test_bridge_and_rollout_share_the_sim_layer_protocol() -> None:
    assert bridge.Plant is Plant
    assert inspect.signature(rollout.rollout).parameters["plant"].annotation in (
        "TruthPlant", TruthPlant)


def test_plants_satisfy_the_protocol(cfg: SceneConfig) -> None:
    sim = QuasiStaticSim(cfg)
    assert isinstance(sim, TruthPlant)
    kin = KinematicPlant(cfg)
    assert isinstance(kin, Plant)
    assert not isinstance(kin, TruthPlant)  # no ground truth to tell: bridge use only
    for plant in (sim, kin):
        st = plant.measure(0.5, seq=7)
        assert st.seq == 7 and st.q_rad.shape == (plant.n_joints,)
