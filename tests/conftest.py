"""Shared fixtures: the default scene, its robot model and the settled initial grasp."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.model.equilibrium import Equilibrium, StaticSolver, contact_law, initial_equilibrium
from wamqp.model.robot import RobotModel, load_robot

if TYPE_CHECKING:
    from service_helpers import Rig


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    """A daemon/bridge rig on a fresh loopback port; every process it started is stopped."""
    from service_helpers import Rig

    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()


@pytest.fixture(params=["planar", "spatial"])
def scene_rig(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Rig]:
    """:func:`rig` on the planar default scene (protocol version 1) and on the spatial
    Baxter scene (version 2): one test, both protocols."""
    from service_helpers import SPATIAL_SCENE, Rig

    r = Rig(tmp_path, SPATIAL_SCENE if request.param == "spatial" else None)
    try:
        yield r
    finally:
        r.close()


@pytest.fixture(scope="session")
def cfg() -> SceneConfig:
    return load_config(default_config_path())


@pytest.fixture(scope="session")
def robot(cfg: SceneConfig) -> RobotModel:
    return load_robot(cfg)


@pytest.fixture(scope="session")
def grasp(cfg: SceneConfig, robot: RobotModel) -> Equilibrium:
    """The default grasp settled in static equilibrium (preload ≈ 2.5–3.1 N per contact)."""
    return initial_equilibrium(StaticSolver(robot, contact_law(cfg)),
                               np.asarray(cfg.grasp.q_init_rad),
                               np.asarray(cfg.object.pose_init))
