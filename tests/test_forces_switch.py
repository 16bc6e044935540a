"""The tick's forces switch (issue 9): each case is the branch-free ``forces`` stage.

build_tick calls :func:`wamqp.control.stages.forces_switch_function` so that a tick
runs only the estimate it uses; the switch must return exactly what the stage does for
every combination of the flags (``has_measured``, ``has_effort``), the efforts' case
on the efforts less the arms' inertial torque (the ``contact_torque`` stage).
"""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config
from wamqp.control.stages import build_stages, forces_switch_function
from wamqp.model.robot import load_robot


@pytest.fixture(scope="module")
def stages():
    cfg = load_config(default_config_path())
    return build_stages(load_robot(cfg), "perturbed")


@pytest.mark.parametrize(("has_measured", "has_effort"), [(0, 0), (0, 1), (1, 0), (1, 1)])
def test_switch_is_the_stage(stages, has_measured: int, has_effort: int) -> None:
    switch = forces_switch_function(stages)
    rng = np.random.default_rng(3)
    which = 0 if has_measured else (1 if has_effort else 2)
    for _ in range(20):
        args = [rng.normal(size=x.shape) for x in stages.forces.sx_in()]
        args[1], args[2] = float(has_measured), float(has_effort)
        args[4] = (rng.random(stages.k) > 0.3).astype(float)  # active contacts
        args[7] = 1.0  # full rank
        args[8] = np.abs(args[8]) + 0.1  # positive parameters
        # q, dq, has_dq, dq_prev, has_dq_prev, dt: the efforts less the inertial torque
        extra = [rng.normal(size=stages.n), rng.normal(size=stages.n), 1.0,
                 rng.normal(size=stages.n), 1.0, 0.002]
        args[8][-1] = 1.0  # params.effort_inertia
        effort = np.asarray(stages.contact_torque(*extra, args[3], args[8])).ravel()
        assert np.abs(effort - args[3]).max() > 1e-3  # the correction is not nothing
        expected = np.asarray(stages.forces(*args[:3], effort, *args[4:])).ravel()
        if not (has_effort and not has_measured):  # only the efforts' case corrects
            expected = np.asarray(stages.forces(*args)).ravel()
        got = np.asarray(switch(which, *args, *extra)).ravel()
        assert np.all(np.isfinite(expected))
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
