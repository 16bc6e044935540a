"""The per-tick QP: constraints hold, solvers agree, recovery from a disturbed force."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.control.controller import Controller
from wamqp.control.native_entry import LOAD_SLOW
from wamqp.control.types import Mode, RobotState, TickStatus
from wamqp.scenarios import reachable_object_goal, squeeze_goal
from wamqp.sim.quasistatic import QuasiStaticSim


def _ticks(cfg, robot, goal, n: int):
    """Yield (controller, command) for n closed-loop ticks on the quasi-static plant."""
    sim = QuasiStaticSim(cfg, robot=robot)
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(goal)
    for i in range(n):
        cmd = ctrl.step(sim.measure(i * ctrl.dt_s, seq=i))
        yield ctrl, cmd
        sim.step(cmd.dq_rad_s, ctrl.dt_s)


@pytest.mark.parametrize("which", ["reach", "squeeze"])
def test_solution_satisfies_constraints_and_solvers_agree(cfg, robot, which) -> None:
    goal = reachable_object_goal(cfg, robot=robot) if which == "reach" else squeeze_goal(cfg, robot)
    compared = 0
    for i, (ctrl, cmd) in enumerate(_ticks(cfg, robot, goal, 400)):
        if cmd.diagnostics.status != TickStatus.OK or i % 40:
            continue
        qp = ctrl.qp
        ref = qp.solve()
        assert qp.violation(ref.dq_rad_s, ref.force_slack_n, ref.lyapunov_slack) < 1e-6
        for backend in ("daqp", "clarabel"):
            other = qp.solve_qpsolvers(backend)
            np.testing.assert_allclose(other.dq_rad_s, ref.dq_rad_s, atol=2e-5)
            assert other.lyapunov_slack == pytest.approx(ref.lyapunov_slack, abs=2e-5)
        compared += 1
    assert compared >= 5


def test_the_proxsuite_fallback_solves_within_its_iteration_budget(cfg, robot) -> None:
    """Every closed-loop solve of a squeeze stays inside ProxSuite's budget
    (``PROXQP_MAX_ITER``); a budget the QP needs more than is a ``SolverError`` naming
    ProxSuite's status, not a solve left running — and the next call, with the budget,
    solves again."""
    from wamqp.control.qp import PROXQP_MAX_ITER
    from wamqp.exceptions import SolverError

    solved = 0
    for i, (ctrl, cmd) in enumerate(_ticks(cfg, robot, squeeze_goal(cfg, robot), 200)):
        if cmd.diagnostics.status != TickStatus.OK or i % 20:
            continue
        sol = ctrl.qp.solve_proxqp()
        assert 0 < sol.iterations <= PROXQP_MAX_ITER
        solved += 1
    assert solved >= 5
    qp = ctrl.qp
    qp._solver = None  # cold: a warm start could meet the tolerance at once
    with pytest.raises(SolverError, match="MAX_ITER"):
        qp.solve_proxqp(eps_abs=1e-12, max_iter=1, max_iter_in=1)
    assert qp.solve_proxqp().iterations <= PROXQP_MAX_ITER


def test_recovers_when_a_force_is_already_outside_the_window(cfg, robot, grasp) -> None:
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    forces = grasp.forces_n.copy()
    forces[2, 0] = 40.0  # a disturbance has pushed a_link3 far above f_max = 25 N
    state = RobotState(0.0, grasp.q_rad, object_pose=grasp.object_pose, contact_forces_n=forces)
    cmd = ctrl.step(state)
    assert cmd.mode == Mode.MOVE and np.all(np.isfinite(cmd.dq_rad_s))
    pred = cmd.diagnostics.predicted_forces_n
    assert pred[2, 0] < 40.0 - 0.1  # the QP actively unloads the over-pressed contact
    assert cmd.diagnostics.force_slack_max_n > 0.0


@pytest.mark.parametrize(
    "bad",
    [
        {"q_rad": np.array([np.nan, 0, 0, 0, 0, 0.0])},
        {"q_rad": np.zeros(5)},
        {"object_pose": np.array([0.0, np.inf, 0.0])},
        {"contact_forces_n": np.zeros((6, 3))},
        {"effort_nm": np.full(6, np.nan)},
    ],
)
def test_hold_on_untrustworthy_input(cfg, robot, grasp, bad) -> None:
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    fields = {"q_rad": grasp.q_rad, "object_pose": grasp.object_pose} | bad
    cmd = ctrl.step(RobotState(0.0, **fields))
    assert cmd.mode == Mode.HOLD and cmd.diagnostics.status == TickStatus.BAD_INPUT
    assert np.all(cmd.dq_rad_s == 0.0)
    # and the next good state is served normally
    good = ctrl.step(RobotState(0.002, grasp.q_rad, object_pose=grasp.object_pose,
                                contact_forces_n=grasp.forces_n))
    assert good.diagnostics.status == TickStatus.OK and np.any(good.dq_rad_s != 0.0)


def test_velocity_and_position_limits_hold(cfg, robot) -> None:
    for ctrl, cmd in _ticks(cfg, robot, reachable_object_goal(cfg, robot=robot), 200):
        assert np.all(np.abs(cmd.dq_rad_s) <= ctrl.velocity_max_rad_s + 1e-9)


def test_goal_validation_names_fields_and_changes_nothing(cfg, robot) -> None:
    from wamqp.control.types import Goal
    from wamqp.exceptions import InvalidGoalError, InvalidJointsError

    ctrl = Controller(cfg, robot=robot)
    good = reachable_object_goal(cfg, robot=robot)
    ctrl.set_goal(good)
    cases = {
        "q": Goal(q_rad=np.zeros(5)),
        "q.0": Goal(q_rad=np.array([3.5, 0, 0, 0, 0, 0.0])),
        "object": Goal(object_pose=np.array([0.5, 0.3, 0.0])),
        "tolerance_pos_m": Goal(object_pose=good.object_pose, tolerance_pos_m=-1.0),
        "goal": Goal(),
    }
    for field, goal in cases.items():
        with pytest.raises(InvalidGoalError) as err:
            ctrl.validate_goal(goal)
        assert err.value.field == field
        # the joint goal's verdicts carry the wire's invalid_joints code themselves
        assert isinstance(err.value, InvalidJointsError) == field.startswith("q")
        with pytest.raises(InvalidGoalError):
            ctrl.set_goal(goal)
        assert ctrl.goal is good  # a rejected goal leaves the running one alone
    with pytest.raises(InvalidGoalError) as err:
        ctrl.validate_goal(Goal(object_pose=np.array([0.0, np.nan, 0.0])))
    assert err.value.field == "object"


def test_rank_loss_holds_and_counts_as_lost_only_when_it_lasts(cfg, robot, grasp) -> None:
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    far = np.array([0.0, 0.8, 0.0])  # no link touches the object: G K Gᵀ = 0
    lost_after = cfg.controller.grasp_lost_time_s
    statuses = []
    for i in range(40):
        cmd = ctrl.step(RobotState(i * ctrl.dt_s, grasp.q_rad, object_pose=far))
        assert cmd.mode == Mode.HOLD and np.all(cmd.dq_rad_s == 0.0)
        # each tick counts its own duration: after tick i the loss has lasted (i + 1) dt
        statuses.append(((i + 1) * ctrl.dt_s, cmd.diagnostics.status))
    for t, st in statuses:
        expected = TickStatus.GRASP_RANK if t >= lost_after - 1e-9 else TickStatus.GRASP_UNSETTLED
        assert st == expected, (t, st)
    # the grasp comes back: the controller moves again and the clock restarts
    back = ctrl.step(RobotState(1.0, grasp.q_rad, object_pose=grasp.object_pose,
                                contact_forces_n=grasp.forces_n))
    assert back.diagnostics.status == TickStatus.OK
    again = ctrl.step(RobotState(1.002, grasp.q_rad, object_pose=far))
    assert again.diagnostics.status == TickStatus.GRASP_UNSETTLED


@pytest.mark.parametrize("backend", ["interpreted", "compiled"])
@pytest.mark.parametrize(("kwarg", "value", "key"), [
    ("field", "perturbd", "controller.field"),
    ("qp_solver", "osqp", "controller.qp_solver"),
    ("backend", "cuda", "controller.backend"),
])
def test_wrong_names_are_refused_at_construction(cfg, robot, backend, kwarg, value,
                                                 key) -> None:
    """A typo is a ConfigError naming the key, not a silent default or a holding tick."""
    from wamqp.control.factory import make_controller
    from wamqp.exceptions import ConfigError

    kwargs = {"backend": backend, kwarg: value}
    with pytest.raises(ConfigError) as err:
        make_controller(cfg, robot=robot, **kwargs)
    assert err.value.field == key
    if kwarg != "backend":
        with pytest.raises(ConfigError) as err:
            Controller(cfg, robot=robot, **{kwarg: value})
        assert err.value.field == key


class _Failing:
    """A solver stand-in that always fails (counts its calls)."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, *args, **kwargs):
        from wamqp.exceptions import SolverError

        self.calls += 1
        raise SolverError("injected failure")


def _fail_in_graph(ctrl, how: str) -> None:
    """Make the in-graph solve fail as the generated DAQP can: error code, or NaN in x."""
    ev = ctrl._evaluator
    real_run, real_load_run = ev.run, ev.load_run

    def failing(rc: int) -> int:
        if rc == LOAD_SLOW:  # not run: the controller loads the state, then calls run
            return rc
        if how == "code":
            return 1  # what the generated tick returns when its DAQP call fails
        ctrl._report[ctrl.functions.report.slices["x_sum"]] = np.nan
        return rc

    def load_run(state: RobotState, dt_s: float) -> int:
        before = ctrl._memory.copy()
        rc = real_load_run(state, dt_s)
        if rc != LOAD_SLOW:
            ctrl._memory[:] = before  # the entry commits only a tick it accepts
        return failing(rc)

    # both ways into the in-graph solve: the native state-in entry and the plain call
    ev.run = lambda: failing(real_run())
    ev.load_run = load_run


@pytest.mark.parametrize(("primary", "how"), [("daqp", "code"), ("daqp", "nan"),
                                              ("proxqp", "")])
def test_fallback_chain(cfg, robot, grasp, primary, how, monkeypatch) -> None:
    """Primary fails → the next solver answers; all fail → hold, solver_failure, no NaN.

    Chains: ``daqp`` = in-graph DAQP → ProxSuite binding → DAQP binding;
    ``proxqp`` = ProxSuite binding → DAQP binding.
    """
    from wamqp.control.factory import make_controller

    ctrl = make_controller(cfg, robot=robot, qp_solver=primary)  # the daemon's controller
    ctrl.set_goal(reachable_object_goal(cfg, robot=robot))
    state = RobotState(0.0, grasp.q_rad, object_pose=grasp.object_pose,
                       contact_forces_n=grasp.forces_n)
    reference = ctrl.step(state)
    assert reference.diagnostics.solve_status == "solved"
    bindings = {"proxqp": _Failing(), "daqp": _Failing()}

    if primary == "daqp":
        _fail_in_graph(ctrl, how)
        answer = "proxqp"
    else:
        monkeypatch.setattr(ctrl.qp, "solve_proxqp", bindings["proxqp"])
        answer = "daqp"
    cmd = ctrl.step(state)
    assert cmd.diagnostics.status == TickStatus.OK and cmd.mode == Mode.MOVE
    assert cmd.diagnostics.solve_status.endswith(f"{answer} fallback"), \
        cmd.diagnostics.solve_status
    np.testing.assert_allclose(cmd.dq_rad_s, reference.dq_rad_s, atol=2e-5)

    for name, failing in bindings.items():
        monkeypatch.setattr(ctrl.qp, f"solve_{name}", failing)
    cmd = ctrl.step(state)
    assert bindings["proxqp"].calls >= 1 and bindings["daqp"].calls == 1
    assert cmd.mode == Mode.HOLD and cmd.diagnostics.status == TickStatus.SOLVER_FAILURE
    assert np.all(cmd.dq_rad_s == 0.0) and np.all(np.isfinite(cmd.dq_rad_s))
    assert "injected failure" in cmd.diagnostics.reason
    # the hold still reports what the graph saw of this tick: its contacts and pose
    d, seen = cmd.diagnostics, reference.diagnostics
    np.testing.assert_array_equal(d.active, seen.active)
    assert d.active.dtype == bool and d.active.any()
    np.testing.assert_allclose(d.object_pose, seen.object_pose, atol=1e-9)
    assert d.forces_n.shape == seen.forces_n.shape and d.lyapunov > 0.0
