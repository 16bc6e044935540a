"""The state-in entry (``entry.c``): the state it loads is the one Python loads, and
whatever is not the plain case is left to Python with the tick not run.

The entry and :meth:`Controller._load_state` write the same buffer; these tests fill it
both ways from the same states and compare every entry, then check that the states the
entry declines (lists, other dtypes, wrong shapes, strided arrays, a bad stamp, no
``q``) come back as :data:`LOAD_SLOW` before the tick runs and still give the command
(or the named error) the plain state gives.
"""

from __future__ import annotations

import copy
import sysconfig
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from wamqp.config import SceneConfig
from wamqp.control.controller import Controller
from wamqp.control.native_entry import LOAD_SLOW, load_entry
from wamqp.control.types import Mode, RobotState, TickStatus
from wamqp.model.equilibrium import Equilibrium
from wamqp.model.robot import RobotModel
from wamqp.scenarios import reachable_object_goal

pytestmark = pytest.mark.skipif(
    not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists(),
    reason="no Python.h: the controller loads its state in Python (tested everywhere else)")


@pytest.fixture(scope="module")
def native(cfg: SceneConfig, robot: RobotModel) -> Controller:
    ctrl = Controller(cfg, robot, backend="compiled")
    assert load_entry(None, None) is not None, "the entry did not build"
    return ctrl


def _fresh(native: Controller, cfg: SceneConfig, robot: RobotModel) -> Controller:
    ctrl = copy.deepcopy(native)
    ctrl.reset()
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    return ctrl


def _states(grasp: Equilibrium) -> dict[str, RobotState]:
    q = np.asarray(grasp.q_rad, dtype=float)
    n = q.size
    rng = np.random.default_rng(3)
    full = RobotState(0.25, q.copy(), dq_rad_s=rng.normal(size=n) * 1e-3,
                      effort_nm=rng.normal(size=n), object_pose=np.array(grasp.object_pose),
                      contact_forces_n=np.array(grasp.forces_n), seq=4)
    return {
        "full": full,
        "q only": RobotState(0.25, q.copy(), seq=4),
        "no forces": replace(full, contact_forces_n=None),
        "no pose, efforts": replace(full, object_pose=None, contact_forces_n=None),
    }


@pytest.mark.parametrize("name", ["full", "q only", "no forces", "no pose, efforts"])
def test_the_entry_loads_what_python_loads(native: Controller, cfg: SceneConfig,
                                           robot: RobotModel, grasp: Equilibrium,
                                           name: str) -> None:
    state = _states(grasp)[name]
    ctrl = _fresh(native, cfg, robot)
    ctrl._state.fill(7.0)  # every entry the entry owns must be written, flags included
    assert ctrl._evaluator.load_run(state, 0.002) == 0
    by_entry = ctrl._state.copy()
    ctrl._state.fill(-3.0)
    assert ctrl._load_state(state) == ""
    ctrl._state[ctrl._i_dt] = 0.002
    # the state buffer holds only what the two write (its layout: fields, flags, dt)
    np.testing.assert_array_equal(by_entry, ctrl._state)


def _declined(grasp: Equilibrium, n_joints: int) -> dict[str, RobotState]:
    full = _states(grasp)["full"]
    q = np.asarray(full.q_rad)
    forces = np.asarray(full.contact_forces_n)
    return {
        "q a list": replace(full, q_rad=q.tolist()),
        "q float32": replace(full, q_rad=q.astype(np.float32)),
        "q strided": replace(full, q_rad=np.repeat(q, 2)[::2]),
        "forces Fortran order": replace(full, contact_forces_n=np.asfortranarray(forces)),
        "forces big-endian": replace(full, contact_forces_n=forces.astype(">f8")),
        "dq an int array": replace(full, dq_rad_s=np.zeros(n_joints, dtype=int)),
        "stamp an int": replace(full, stamp_s=1),
    }


@pytest.mark.parametrize("name", ["q a list", "q float32", "q strided",
                                  "forces Fortran order", "forces big-endian",
                                  "dq an int array", "stamp an int"])
def test_other_states_are_left_to_python_and_give_the_same_command(
        native: Controller, cfg: SceneConfig, robot: RobotModel, grasp: Equilibrium,
        name: str) -> None:
    state = _declined(grasp, robot.n_joints)[name]
    plain = _states(grasp)["full"]
    if name == "stamp an int":
        plain = replace(plain, stamp_s=1.0)
    ctrl, ref = _fresh(native, cfg, robot), _fresh(native, cfg, robot)
    ctrl._report.fill(5.0)
    assert ctrl._evaluator.load_run(state, 0.001) == LOAD_SLOW
    assert np.all(ctrl._report == 5.0), "the tick ran on a state the entry declined"
    cmd, expected = ctrl.step(state), ref.step(plain)
    assert expected.mode == Mode.MOVE
    assert cmd.diagnostics.status == expected.diagnostics.status
    # float32 rounds q: the same tick to within that rounding, the others exactly
    tol = 1e-6 if name == "q float32" else 0.0
    np.testing.assert_allclose(cmd.dq_rad_s, expected.dq_rad_s, atol=tol, rtol=0)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("q_rad", np.zeros(2), "q: expected shape"),
    ("contact_forces_n", np.zeros((2, 2)), "forces: expected shape"),
    ("object_pose", np.zeros((1, 3)), "object: expected shape"),
    ("q_rad", None, "q: missing"),
    ("stamp_s", float("nan"), "stamp_s: non-finite"),
    ("stamp_s", None, "stamp_s: not a number (NoneType)"),
    ("stamp_s", "0.25", "stamp_s: not a number (str)"),
])
def test_a_wrong_state_still_names_its_field(native: Controller, cfg: SceneConfig,
                                             robot: RobotModel, grasp: Equilibrium,
                                             field: str, value: object,
                                             message: str) -> None:
    good = _states(grasp)["full"]
    state = replace(good, **{field: value})
    ctrl = _fresh(native, cfg, robot)
    assert ctrl._evaluator.load_run(state, 0.001) == LOAD_SLOW
    for _ in range(2):  # first as the first state, then after a good one (a last stamp)
        cmd = ctrl.step(state)
        assert cmd.diagnostics.status == TickStatus.BAD_INPUT
        assert message in cmd.diagnostics.reason
        assert cmd.mode == Mode.HOLD and not np.any(cmd.dq_rad_s)
        assert ctrl.step(replace(good, stamp_s=good.stamp_s - 0.1)).mode == Mode.MOVE


def test_non_finite_values_go_through_the_entry_and_are_caught(
        native: Controller, cfg: SceneConfig, robot: RobotModel,
        grasp: Equilibrium) -> None:
    """Plain-shaped NaN is loaded (finiteness is the tick's own test, its state_sum):
    the hold and its message are the same as on the Python path."""
    full = _states(grasp)["full"]
    q = np.array(full.q_rad)
    q[1] = np.nan
    state = replace(full, q_rad=q)
    ctrl = _fresh(native, cfg, robot)
    assert ctrl._evaluator.load_run(state, 0.001) != LOAD_SLOW
    cmd = ctrl.step(state)
    assert cmd.diagnostics.status == TickStatus.BAD_INPUT
    assert cmd.diagnostics.reason == "q: non-finite values"
    assert np.all(np.isfinite(cmd.dq_rad_s)) and not np.any(cmd.dq_rad_s)


def test_a_copied_controller_enters_its_own_buffers(native: Controller, cfg: SceneConfig,
                                                    robot: RobotModel,
                                                    grasp: Equilibrium) -> None:
    """The entry holds raw addresses: a deep copy is bound to the copy's buffers."""
    a = _fresh(native, cfg, robot)
    b = copy.deepcopy(a)
    states = _states(grasp)
    b._state.fill(9.0)
    assert a._evaluator.load_run(states["full"], 0.001) == 0
    assert np.all(b._state == 9.0)
    assert b._evaluator.load_run(states["q only"], 0.001) == 0
    assert not np.array_equal(a._state, b._state)


def test_without_the_entry_the_tick_is_the_same(cfg: SceneConfig, robot: RobotModel,
                                                grasp: Equilibrium,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """No Python.h (or a failed build): the generated tick through ctypes, the state
    loaded in Python — the same commands."""
    import wamqp.control.controller as controller_module

    with_entry = _fresh(Controller(cfg, robot, backend="compiled"), cfg, robot)
    monkeypatch.setattr(controller_module, "load_entry", lambda *_: None)
    without = _fresh(Controller(cfg, robot, backend="compiled"), cfg, robot)
    state = _states(grasp)["full"]
    assert without._evaluator.load_run(state, 0.001) == LOAD_SLOW
    assert with_entry.state_entry and not without.state_entry
    for i in range(3):
        s = replace(state, stamp_s=state.stamp_s + i * 1e-3, seq=i)
        a, b = with_entry.step(s), without.step(s)
        assert a.diagnostics.status == b.diagnostics.status == TickStatus.OK
        np.testing.assert_array_equal(a.dq_rad_s, b.dq_rad_s)


def test_the_entry_commits_the_memory_of_an_accepted_tick_only(
        native: Controller, cfg: SceneConfig, robot: RobotModel,
        grasp: Equilibrium) -> None:
    """Accepted (report sum finite, violation within tolerance): memory ← memory_next,
    as ``step`` does on the Python path; not accepted: the memory is left as it was."""
    from wamqp.control.native_entry import bind

    state = _states(grasp)["full"]
    ctrl = _fresh(native, cfg, robot)
    before = ctrl._memory.copy()
    assert ctrl._evaluator.load_run(state, 0.001) == 0
    np.testing.assert_array_equal(ctrl._memory, ctrl._memory_next)
    assert not np.array_equal(ctrl._memory, before)  # the tick moved the memory

    strict = _fresh(native, cfg, robot)
    ev = strict._evaluator
    rep = strict.functions.report.slices
    total, violation = rep["report_sum"].start, rep["qp_violation"].start
    st = strict._state
    refusing = bind(load_entry(None, None), ev._tick, dt=st[strict._i_dt : strict._i_dt + 1],
                    fields=tuple((a, v, None if f is None else st[f : f + 1])
                                 for a, v, _, f in strict._state_fields),
                    total=strict._report[total : total + 1],
                    violation=strict._report[violation : violation + 1], tol=-1.0,
                    memory=strict._memory, memory_next=strict._memory_next)
    before = strict._memory.copy()
    assert refusing(state, 0.001) == 0  # ran, but a violation ≥ 0 is never ≤ −1
    np.testing.assert_array_equal(strict._memory, before)
    np.testing.assert_array_equal(strict._memory_next, ctrl._memory_next)
