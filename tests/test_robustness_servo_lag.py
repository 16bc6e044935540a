"""The servo's command line in the QP's forces (issue 10, ``controller.servo_delay_max_s``):
the dead time identified from the commanded against the measured ``q̇``, the motion still
in the line, the QP's lower window rows seeing it, and a stock-MuJoCo reach whose
initially touching contacts open for fewer ticks with it."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config, with_section_keys
from wamqp.control.controller import Controller
from wamqp.control.stages import SERVO_LINE, servo_lag_function
from wamqp.exceptions import ConfigError
from wamqp.model.robot import load_robot

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)
N = ROBOT.n_joints
#: The lag model as the matrix measured it (docs/method.md, Robustness).
LAG_ON = {"servo_delay_max_s": 0.06, "servo_lag_rows": ["low", "high"]}


def _params(**keys: object) -> np.ndarray:
    return Controller(with_section_keys(CFG, "controller", **keys), robot=ROBOT)._params.copy()


def _run_line(params: np.ndarray, *, delay: int, alpha: float, ticks: int, seed: int = 3):
    """Smooth random commands through a plant of ``delay`` ticks and the ramp ``alpha``
    (the model's own discrete form); per tick the lag function's outputs and the plant's
    true remaining motion (zero commands from now on)."""
    f = servo_lag_function(N, Controller(CFG, robot=ROBOT).functions.stages.params)
    rng = np.random.default_rng(seed)
    u = np.cumsum(rng.normal(0.0, 0.02, (ticks, N)), axis=0)  # [rad/s]
    line = np.zeros((SERVO_LINE, N))
    v_model, err = np.zeros((SERVO_LINE, N)), np.zeros(SERVO_LINE)
    v_true = np.zeros(N)
    dt = 1.0 / CFG.controller.rate_hz
    out = []
    for k in range(ticks):
        # the interval before tick k: the ramp's input is the command of `delay` ticks ago
        entering = line[delay] if k > 0 else np.zeros(N)
        v_true = v_true + alpha * (entering - v_true)
        res = f(line=line, v=v_model, err=err, dq=v_true, has_dq=1.0, params=params)
        v_model, err = np.array(res["v_next"]), np.array(res["err_next"]).ravel()
        # truth: the in-flight commands pass the ramp whole, the ramp decays
        remaining = dt * line[:delay].sum(axis=0) + dt * (1 - alpha) / alpha * v_true
        out.append((int(float(res["delay"])), np.array(res["pending"]).ravel(), remaining))
        line = np.vstack([u[k], line[:-1]])
    return out


def test_the_dead_time_is_identified_and_the_motion_in_the_line_is_exact() -> None:
    p = _params(servo_delay_max_s=0.06)
    alpha = 1.0 - np.exp(-(1.0 / CFG.controller.rate_hz) / CFG.controller.servo_ramp_s)
    for delay in (0, 7, 18):
        out = _run_line(p, delay=delay, alpha=alpha, ticks=300)
        late = out[100:]
        assert all(d == delay for d, _, _ in late), [d for d, _, _ in late][:10]
        gap = max(float(np.abs(pend - truth).max()) for _, pend, truth in late)
        size = max(float(np.abs(truth).max()) for _, _, truth in late)
        assert size > 1e-4 and gap < 1e-9 * max(size, 1.0)  # [rad]


def test_before_any_motion_comes_back_every_command_counts_as_in_the_line() -> None:
    p = _params(servo_delay_max_s=0.06)
    alpha = 1.0 - np.exp(-(1.0 / CFG.controller.rate_hz) / CFG.controller.servo_ramp_s)
    out = _run_line(p, delay=18, alpha=alpha, ticks=12)
    # ties (no response yet from any candidate) go to the longest delay allowed
    assert [d for d, _, _ in out] == [30] * 12


def test_a_fixed_delay_and_off() -> None:
    alpha = 1.0 - np.exp(-(1.0 / CFG.controller.rate_hz) / CFG.controller.servo_ramp_s)
    fixed = _run_line(_params(servo_delay_s=0.01), delay=18, alpha=alpha, ticks=80)
    assert {d for d, _, _ in fixed} == {5}
    off = _run_line(_params(), delay=18, alpha=alpha, ticks=80)
    assert max(float(np.abs(pend).max()) for _, pend, _ in off) == 0.0
    with pytest.raises(ConfigError, match="servo_delay_max_s"):
        _params(servo_delay_max_s=1.0)


@pytest.mark.parametrize("rows", [[], ["low"], ["low", "high", "regulation"],
                                  ["high", "cone"], ["low", "high", "cone", "regulation"]])
def test_the_qp_rows_named_see_the_forces_still_in_the_line(rows: list[str]) -> None:
    """The qp stage with ``lag_forces`` ``Δf``: a named row starts from ``f + Δf``
    (the lower window row's bound ``−β (f_n + Δf_n − f_min)``, the upper's, the cone's,
    the preload regulation's gradient), the others from ``f``."""
    ctrl = Controller(with_section_keys(CFG, "controller", servo_delay_max_s=0.06,
                                        servo_lag_rows=rows), robot=ROBOT)
    stages, p = ctrl.stages, ctrl._params
    n, k = ROBOT.n_joints, ROBOT.n_capsules
    rng = np.random.default_rng(0)
    f = np.column_stack([np.full(k, 3.0), np.full(k, 0.5)]).ravel()
    lag = np.column_stack([np.full(k, -2.0), np.full(k, 0.4)]).ravel()
    args = dict(q=np.zeros(n), forces=f, active=np.ones(k), sliding=np.zeros(k),
                F=rng.normal(size=(2 * k, n)), D=rng.normal(size=(2 * k, n)),
                M=rng.normal(size=(3, n)), W=np.eye(n), u=np.zeros(n), a=np.ones(n), V=1.0,
                params=p)
    base, shifted = stages.qp(**args), stages.qp(**args, lag_forces=lag)
    beta = float(stages.params.view(p, "beta")[0])
    row = np.arange(k) * 6  # rows per contact in the plane: window 2, cone 2, rates 2

    def change(name: str, rows_at: np.ndarray) -> float:
        a, b = np.asarray(base[name]).ravel(), np.asarray(shifted[name]).ravel()
        return float(np.abs(b[rows_at] - a[rows_at]).max())

    low = np.asarray(shifted["lo"]).ravel()[row] - np.asarray(base["lo"]).ravel()[row]
    np.testing.assert_allclose(low, beta * 2.0 if "low" in rows else 0.0, rtol=1e-12)
    moved = {"high": change("up", row + 1), "cone": change("up", np.r_[row + 2, row + 3]),
             "regulation": change("g", np.arange(n))}
    for name, size in moved.items():
        assert (size > 1e-6) if name in rows else (size == 0.0), name


@pytest.mark.parametrize("seed", [0, 4])
def test_on_a_lagging_stock_mujoco_plant_the_contacts_stay_in_the_window_longer(
        seed: int) -> None:
    """The matrix's plants of seeds 0 and 4 (29–32 ms dead time, stiffness ×2.4 and
    ×17), sensed, +2 cm: with the command line in the QP the ticks with every initially
    touching contact in the force window rise from about half (seed 4: 4 %) to three
    quarters or more, and the reach still succeeds."""
    from wamqp.experiments.robustness import MatrixCase, draw_plant, run_matrix_case

    case = MatrixCase(draw_plant(seed), "reach:0.02", "qp", "sensed", duration_s=3.0)
    off = run_matrix_case(case, nominal=CFG).result
    on = run_matrix_case(case, nominal=with_section_keys(CFG, "controller", **LAG_ON)).result
    assert off.outcome == on.outcome == "succeeded"
    assert on.in_window_fraction > off.in_window_fraction + 0.2


def test_the_command_acceleration_bound_keeps_stopping_feasible() -> None:
    """``controller.command_accel_max_rad_s2`` = a: the qp stage's box is the joint box
    within ``q̇_prev ± a dt``, widened to include 0 (so ``q̇ = 0`` stays feasible); 0
    leaves the box alone."""
    n, k = ROBOT.n_joints, ROBOT.n_capsules
    dt = 1.0 / CFG.controller.rate_hz
    prev = np.linspace(-0.3, 0.3, n)  # [rad/s]
    boxes = []
    for a in (0.0, 5.0):
        ctrl = Controller(with_section_keys(CFG, "controller", command_accel_max_rad_s2=a),
                          robot=ROBOT)
        q = np.asarray(CFG.grasp.q_init_rad)
        out = ctrl.stages.qp(q=q, forces=np.zeros(2 * k), active=np.zeros(k),
                             sliding=np.zeros(k), F=np.zeros((2 * k, n)),
                             D=np.zeros((2 * k, n)), M=np.zeros((3, n)), W=np.eye(n),
                             u=np.zeros(n), a=np.zeros(n), V=0.0, params=ctrl._params,
                             dq_prev=prev)
        boxes.append((np.asarray(out["lb"]).ravel()[:n], np.asarray(out["ub"]).ravel()[:n]))
    (lb0, ub0), (lb, ub) = boxes
    step = 5.0 * dt
    np.testing.assert_allclose(lb, np.maximum(lb0, np.minimum(prev - step, 0.0)), atol=1e-15)
    np.testing.assert_allclose(ub, np.minimum(ub0, np.maximum(prev + step, 0.0)), atol=1e-15)
    assert np.all(lb <= 0.0) and np.all(ub >= 0.0)
    assert np.all(ub - lb < ub0 - lb0)  # it binds


def test_the_acceleration_bound_is_lifted_near_the_window_top() -> None:
    """With ``command_accel_release_n`` = 15 N the bound holds while every active
    contact's ``f_n + Δf_n`` is below 15 N and is lifted (the joint box alone) once one
    reaches it — the command may then reverse at once."""
    n, k = ROBOT.n_joints, ROBOT.n_capsules
    ctrl = Controller(with_section_keys(CFG, "controller", command_accel_max_rad_s2=5.0,
                                        command_accel_release_n=15.0), robot=ROBOT)
    q = np.asarray(CFG.grasp.q_init_rad)

    def width(fn: float, lag_n: float) -> np.ndarray:
        f = np.column_stack([np.full(k, fn), np.zeros(k)]).ravel()
        lag = np.column_stack([np.full(k, lag_n), np.zeros(k)]).ravel()
        out = ctrl.stages.qp(q=q, forces=f, active=np.ones(k), sliding=np.zeros(k),
                             F=np.zeros((2 * k, n)), D=np.zeros((2 * k, n)),
                             M=np.zeros((3, n)), W=np.eye(n), u=np.zeros(n), a=np.zeros(n),
                             V=0.0, params=ctrl._params, lag_forces=lag,
                             dq_prev=np.full(n, 0.3))
        return np.asarray(out["ub"]).ravel()[:n] - np.asarray(out["lb"]).ravel()[:n]

    bound, lifted, by_line = width(10.0, 0.0), width(16.0, 0.0), width(10.0, 6.0)
    assert np.all(bound < lifted)
    np.testing.assert_array_equal(by_line, lifted)


def test_the_command_line_is_built_only_when_the_lag_model_is_on() -> None:
    """Off (the default), the tick keeps no command line in its memory (nothing to copy
    or shift each tick); a dead time to identify or a fixed one builds it."""
    memory = Controller(CFG, robot=ROBOT).functions.memory.slices
    assert "cmd_line" not in memory and "lag_v" not in memory
    for keys in ({"servo_delay_max_s": 0.06}, {"servo_delay_s": 0.01}):
        on = Controller(with_section_keys(CFG, "controller", **keys), robot=ROBOT).functions.memory
        assert on.shapes["cmd_line"] == (SERVO_LINE, N)
