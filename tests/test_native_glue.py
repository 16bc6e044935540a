"""The Python around the native tick: what a command hands out is its own.

``Controller.step`` returns views of one copy of the report buffer per tick (one copy
instead of one per array); these tests pin down that a caller keeping a command, or
writing into it, never sees or changes another tick's numbers or the controller's.
"""

from __future__ import annotations

import numpy as np

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.types import Goal, Mode, TickStatus
from wamqp.model.robot import RobotModel
from wamqp.scenarios import free_direction
from wamqp.sim.quasistatic import QuasiStaticSim


def _moving(cfg: SceneConfig, robot: RobotModel) -> tuple[Controller, QuasiStaticSim]:
    plant = QuasiStaticSim(cfg)
    ctrl = Controller(cfg, robot, backend="auto")
    pose = np.asarray(plant.measure(0.0).object_pose, dtype=float)
    ctrl.set_goal(Goal(object_pose=pose + 0.02 * free_direction(cfg, robot)))
    return ctrl, plant


def test_commands_own_their_arrays(cfg: SceneConfig, robot: RobotModel) -> None:
    ctrl, plant = _moving(cfg, robot)
    kept = []
    for i in range(6):
        cmd = ctrl.step(plant.measure(i * ctrl.dt_s, seq=i))
        assert cmd.mode == Mode.MOVE and cmd.diagnostics.status == TickStatus.OK
        kept.append((cmd, cmd.dq_rad_s.copy(), cmd.diagnostics.forces_n.copy(),
                     cmd.diagnostics.predicted_forces_n.copy()))
        plant.step(cmd.dq_rad_s, ctrl.dt_s)
    buffers = (ctrl._report, ctrl._memory, ctrl._memory_next, ctrl._state, ctrl._qp_buf)
    for cmd, dq, forces, predicted in kept:
        d = cmd.diagnostics
        # later ticks did not overwrite what an earlier command handed out
        np.testing.assert_array_equal(cmd.dq_rad_s, dq)
        np.testing.assert_array_equal(d.forces_n, forces)
        np.testing.assert_array_equal(d.predicted_forces_n, predicted)
        for arr in (cmd.dq_rad_s, d.forces_n, d.predicted_forces_n, d.object_pose,
                    d.active, ctrl.last_field_u):
            assert not any(np.shares_memory(arr, b) for b in buffers)
    # distinct ticks, distinct storage
    assert not np.shares_memory(kept[0][0].dq_rad_s, kept[1][0].dq_rad_s)
    assert d.forces_n.shape == (ctrl.k, 2) and d.predicted_forces_n.shape == (ctrl.k, 2)
    assert d.active.dtype == bool and d.object_pose.shape == (3,)


def test_writing_into_a_command_changes_nothing_else(cfg: SceneConfig,
                                                     robot: RobotModel) -> None:
    ctrl, plant = _moving(cfg, robot)
    state = plant.measure(0.0, seq=0)
    twin = ctrl.__deepcopy__({})  # same memory, its own buffers
    cmd = ctrl.step(state)
    ref = twin.step(state)
    np.testing.assert_array_equal(cmd.dq_rad_s, ref.dq_rad_s)
    d = cmd.diagnostics
    pose = d.object_pose.copy()
    cmd.dq_rad_s[:] = 1e9  # a caller scaling the command in place
    np.testing.assert_array_equal(d.object_pose, pose)
    assert np.all(np.isfinite(d.forces_n)) and np.all(d.forces_n < 1e9)
    # the next tick is the twin's next tick: nothing the caller wrote reached the memory
    nxt = plant.measure(ctrl.dt_s, seq=1)
    np.testing.assert_array_equal(ctrl.step(nxt).dq_rad_s, twin.step(nxt).dq_rad_s)


def test_diagnostics_read_late_are_still_their_ticks(cfg: SceneConfig,
                                                      robot: RobotModel) -> None:
    """A tick's diagnostic arrays are views taken from its own report copy when first
    read: read only after later ticks, they are what a twin read at once."""
    ctrl, plant = _moving(cfg, robot)
    twin = ctrl.__deepcopy__({})
    unread, at_once = [], []
    for i in range(6):
        state = plant.measure(i * ctrl.dt_s, seq=i)
        cmd, ref = ctrl.step(state), twin.step(state)
        d = ref.diagnostics
        at_once.append((d.active.copy(), d.forces_n.copy(), d.predicted_forces_n.copy(),
                        d.object_pose.copy()))
        unread.append(cmd.diagnostics)
        plant.step(cmd.dq_rad_s, ctrl.dt_s)
    for d, (active, forces, predicted, pose) in zip(unread, at_once, strict=True):
        assert d.status == TickStatus.OK and d.active.dtype == np.bool_
        np.testing.assert_array_equal(d.active, active)
        np.testing.assert_array_equal(d.forces_n, forces)
        np.testing.assert_array_equal(d.predicted_forces_n, predicted)
        np.testing.assert_array_equal(d.object_pose, pose)
        assert d.forces_n.shape == (ctrl.k, 2) and d.active.any()
