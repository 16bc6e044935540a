"""DAQP's allocations from the static arena (``daqp_arena.c``): every block handed out
during a tick is back by its end (a failed DAQP setup included), nothing spills to the
real ``malloc``, and the ticks are the ones a build without the arena computes."""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import pytest

import wamqp.control.native as native_module
from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.types import Command, TickStatus
from wamqp.model.robot import RobotModel
from wamqp.scenarios import reachable_object_goal
from wamqp.sim.quasistatic import QuasiStaticSim


def _arena_stats(ctrl: Controller) -> tuple[int, int, int]:
    stats = ctrl._built.library.wamqp_arena_stats
    live, top, spilled = ctypes.c_longlong(), ctypes.c_longlong(), ctypes.c_longlong()
    stats(ctypes.byref(live), ctypes.byref(top), ctypes.byref(spilled))
    return live.value, top.value, spilled.value


def _closed_loop(ctrl: Controller, cfg: SceneConfig, robot: RobotModel,
                 ticks: int) -> list[Command]:
    plant = QuasiStaticSim(cfg, robot=robot)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    out = []
    for i in range(ticks):
        cmd = ctrl.step(plant.measure(i * ctrl.dt_s, seq=i))
        plant.step(cmd.dq_rad_s, ctrl.dt_s)
        out.append(cmd)
    return out


def test_every_block_is_back_after_each_tick(cfg: SceneConfig, robot: RobotModel) -> None:
    ctrl = Controller(cfg, robot, backend="compiled")
    assert hasattr(ctrl._built.library, "wamqp_arena_stats"), "built without the arena"
    commands = _closed_loop(ctrl, cfg, robot, 25)
    assert sum(c.diagnostics.status == TickStatus.OK for c in commands) >= 20
    assert all(c.diagnostics.solve_status == "solved" for c in commands
               if c.diagnostics.status == TickStatus.OK)  # the in-graph DAQP answered
    live, top, spilled = _arena_stats(ctrl)
    assert (live, top, spilled) == (0, 0, 0)


def test_the_arena_changes_no_tick(cfg: SceneConfig, robot: RobotModel, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    with_arena = Controller(cfg, robot, backend="compiled")
    monkeypatch.setattr(native_module, "ARENA_SOURCE", tmp_path / "missing.c")
    without = Controller(cfg, robot, backend="compiled", cache_dir=tmp_path)
    assert not hasattr(without._built.library, "wamqp_arena_stats")
    a = _closed_loop(with_arena, cfg, robot, 25)
    b = _closed_loop(without, cfg, robot, 25)
    for x, y in zip(a, b, strict=True):
        assert x.diagnostics.status == y.diagnostics.status
        np.testing.assert_array_equal(x.dq_rad_s, y.dq_rad_s)


def test_a_failed_setup_gives_everything_back(cfg: SceneConfig, robot: RobotModel) -> None:
    """A warm start with every row active (more than there are variables) makes DAQP's
    setup fail: the tick reports it and falls back to the bindings, and the LDP's
    arrays are freed (``native.free_failed_daqp_setup``). CasADi's generated call
    leaked them and read an unset ``success``: without the patch this tick counted as
    ``solved``, with whatever ``x`` its output buffer held."""
    ctrl = Controller(cfg, robot, backend="compiled")
    plant = QuasiStaticSim(cfg, robot=robot)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    assert ctrl.step(plant.measure(0.0, seq=0)).diagnostics.solve_status == "solved"
    ctrl.functions.memory.view(ctrl._memory, "lam")[:] = -1.0
    cmd = ctrl.step(plant.measure(ctrl.dt_s, seq=1))
    assert cmd.diagnostics.status == TickStatus.OK
    assert cmd.diagnostics.solve_status.startswith("daqp (generated): failed")
    assert _arena_stats(ctrl) == (0, 0, 0)
