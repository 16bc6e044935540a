"""The robust profile (``config/robust.toml``, issue 10) and the measures it adds: the
bound on each contact's commanded force rate (``controller.force_rate_max_n_s``),
blind, a loaded contact kept active (``contacts.effort_keep_n``), the field's gain
boost near the goal (``controller.gain_boost_distance_m``), a wider window margin
where the forces are estimates (``controller.force_window_margin_estimated_n``); why
it has no sliding test on the estimate, and the matrix's time limit it needs."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config, with_section_keys
from wamqp.control.controller import Controller
from wamqp.control.qp_rows import friction_facets
from wamqp.control.types import Goal
from wamqp.exceptions import ConfigError
from wamqp.experiments import robustness
from wamqp.experiments.robustness import (
    PROFILES,
    RUNS,
    MatrixCase,
    draw_plant,
    profile_config,
    profile_config_path,
    run_matrix_case,
)
from wamqp.model.robot import load_robot
from wamqp.sim.quasistatic import QuasiStaticSim

CFG = load_config(default_config_path())
ROBOT = load_robot(CFG)
N, K = ROBOT.n_joints, ROBOT.n_capsules
DT = 1.0 / CFG.controller.rate_hz
#: QP rows per planar contact: the window's two, one per friction facet, two rates
PER_CONTACT = 2 + len(friction_facets(2, 0)) + 2


def _window_bounds(ctrl: Controller, fn: float) -> tuple[np.ndarray, np.ndarray]:
    """The lower row's lower bound and the upper row's upper bound of every contact's
    window at normal force ``fn`` [N] (all active, sticking)."""
    f = np.column_stack([np.full(K, fn), np.zeros(K)]).ravel()
    out = ctrl.stages.qp(q=np.asarray(CFG.grasp.q_init_rad), forces=f, active=np.ones(K),
                         sliding=np.zeros(K), F=np.zeros((2 * K, N)), D=np.zeros((2 * K, N)),
                         M=np.zeros((3, N)), W=np.eye(N), u=np.zeros(N), a=np.zeros(N),
                         V=0.0, params=ctrl._params, dq_prev=np.zeros(N))
    lo, up = np.asarray(out["lo"]).ravel(), np.asarray(out["up"]).ravel()
    rows = PER_CONTACT * np.arange(K)
    return lo[rows], up[rows + 1]


def test_the_force_rate_bound_narrows_the_window_rows_and_keeps_zero_feasible() -> None:
    """``force_rate_max_n_s`` = r: the window rows ask ``−r dt ≤ dt F_n q̇ ≤ r dt`` on
    top of their barriers ``−β (f − f_min) ≤ … ≤ β (f_max − f)``; 0 leaves them alone.
    Inside the window ``q̇ = 0`` still satisfies both (the rows stay slacked outside)."""
    rate = 5.0
    off = Controller(CFG, robot=ROBOT)
    on = Controller(with_section_keys(CFG, "controller", force_rate_max_n_s=rate), robot=ROBOT)
    # the QP's window (the configured one less its margins) and barrier gain per tick
    beta, f_min, f_max = (float(off._params[off.stages.params.slices[name]][0])
                          for name in ("beta", "force_min", "force_max"))
    for fn in (f_min + 0.05, 6.0, f_max - 0.1):
        lo0, up0 = _window_bounds(off, fn)
        np.testing.assert_allclose(lo0, -beta * (fn - f_min))
        np.testing.assert_allclose(up0, beta * (f_max - fn))
        lo, up = _window_bounds(on, fn)
        np.testing.assert_allclose(lo, np.maximum(lo0, -rate * DT), atol=1e-15)
        np.testing.assert_allclose(up, np.minimum(up0, rate * DT), atol=1e-15)
        assert np.all(lo <= 0.0) and np.all(up >= 0.0)
    lo, up = _window_bounds(on, 6.0)  # mid-window: the rate binds both ways
    assert np.all(lo > _window_bounds(off, 6.0)[0]) and np.all(up < _window_bounds(off, 6.0)[1])


def test_a_squeeze_under_the_rate_bound_changes_no_predicted_force_faster() -> None:
    """On the quasi-static plant, every tick's solution changes each active contact's
    predicted normal force by at most ``r dt`` (plus that contact's slack), and the
    squeeze's peak force is lower than without the bound."""
    rate = 5.0
    peaks = []
    for keys in ({}, {"force_rate_max_n_s": rate}):
        cfg = with_section_keys(CFG, "controller", **keys)
        ctrl = Controller(cfg, robot=ROBOT)
        plant = QuasiStaticSim(cfg)
        goal = Goal(q_rad=np.asarray(CFG.grasp.q_init_rad) + np.array([0.0, 0.15, 0.0, 0.0,
                                                                         -0.15, 0.0]))
        ctrl.set_goal(goal)
        peak = 0.0
        for i in range(300):
            cmd = ctrl.step(plant.measure(i * DT, seq=i))
            d = cmd.diagnostics
            f, pred = np.asarray(d.forces_n)[:, 0], np.asarray(d.predicted_forces_n)[:, 0]
            if keys:
                change = np.abs(pred - f)[np.asarray(d.active, bool)]
                assert np.all(change <= rate * DT + d.force_slack_max_n + 1e-6), i
            peak = max(peak, float(plant.true_state()[2][:, 0].max()))
            plant.step(cmd.dq_rad_s, DT)
        peaks.append(peak)
    assert peaks[1] < peaks[0]


def test_blind_a_loaded_contact_stays_active_while_the_pose_drifts() -> None:
    """Blind with efforts, the object pose is the model's integration. A drift that puts
    a loaded link 2 mm off the disc (past the 0.5 mm hysteresis) drops it from the
    contact set — its torque then goes to the other links' estimates — unless
    ``effort_keep_n`` keeps a link whose last estimate carried that much."""
    sim = CFG.sim.model_copy(update={"publish_forces": False, "publish_object": False})
    blind = CFG.model_copy(update={"sim": sim})
    found = []
    for keep_n in (0.0, 0.5):
        cfg = with_section_keys(blind, "contacts", effort_keep_n=keep_n)
        ctrl = Controller(cfg, robot=ROBOT)
        plant = QuasiStaticSim(cfg)
        ctrl.set_goal(Goal(q_rad=np.asarray(CFG.grasp.q_init_rad)))
        for i in range(5):
            cmd = ctrl.step(plant.measure(i * DT, seq=i))
        active = np.asarray(cmd.diagnostics.active, bool).copy()
        est = np.asarray(cmd.diagnostics.forces_n)[:, 0].copy()
        link = int(np.flatnonzero(active)[0])
        assert est[link] > 0.5
        # the disc's centre moved 2 mm along that link's normal, away from it
        pose = ctrl.functions.memory.view(ctrl._memory, "pose")
        centre = pose[:2].copy()
        kin = ROBOT.kinematics(np.asarray(CFG.grasp.q_init_rad))
        mid = 0.5 * (kin.seg_a_m[link][:2] + kin.seg_b_m[link][:2])
        away = (centre - mid) / np.linalg.norm(centre - mid)
        pose[:2] = centre + 0.002 * away
        cmd = ctrl.step(plant.measure(5 * DT, seq=5))
        found.append(bool(np.asarray(cmd.diagnostics.active, bool)[link]))
    assert found == [False, True]


@pytest.mark.timeout(120)
def test_blind_the_slip_speed_is_the_integrated_poses_noise() -> None:
    """Why the profile has no sliding test on the efforts' estimate: blind, the pose is
    integrated from the measured joints (``M Δq``), so the slip speed of the sliding
    test's gate differences joint noise: on seed 16's plant (0.26 mrad) its median over
    the touching links is 11 mm/s, above the 2 mm/s gate, where the measured pose gives
    0.04 mm/s. The gate is then open and the test is the estimate's force ratio alone
    (docs/method.md, Robustness: "The robust profile")."""
    robust = profile_config(CFG, "robust")
    slip_min = robust.contacts.slip_speed_min_m_s
    medians = {}
    for mode in ("blind", "sensed"):
        plant = robustness.make_matrix_plant(CFG, draw_plant(16), blind=mode == "blind")
        ctrl = Controller(robust, robot=ROBOT)
        ctrl.set_goal(robustness.make_goal(CFG, "reach:0.02", ROBOT))
        speeds = []
        for i in range(150):
            state = plant.measure(i * DT, seq=i)
            if i == 0:
                ctrl.reset(state)
            cmd = ctrl.step(state)
            touching = plant.true_state()[2][:, 0] > 0.0
            if i >= 50:
                slip = ctrl.functions.memory.view(ctrl._memory, "slip")
                speeds.extend(np.asarray(slip)[touching])
            plant.step(cmd.dq_rad_s, DT)
        medians[mode] = float(np.median(speeds))
    assert medians["blind"] > 3.0 * slip_min, medians
    assert medians["sensed"] < slip_min, medians


def test_the_matrix_time_limit_covers_the_profiles_convergence_bound() -> None:
    """A goal either progresses — the QP's Lyapunov row holds ``V̇ ≤ −decay V`` with
    ``V`` quadratic in the error, so ``d`` [m] falls to the tolerance within
    ``2 ln(d₀/tol)/decay`` — or stalls, which the measured-progress test declares within
    its window. The matrix's limit leaves both, so a run at it is one that neither
    converged nor was seen to stall (``wamqp.experiments.suite.MATRIX_DURATION_S``)."""
    from wamqp.experiments.suite import MATRIX_DURATION_S

    robust = profile_config(CFG, "robust").controller
    for spec in robustness.GOALS:
        goal = robustness.make_goal(CFG, spec, ROBOT)
        if goal.object_pose is None:
            continue  # the squeeze: a joint goal the plant absorbs, it stalls
        ctrl = Controller(profile_config(CFG, "robust"), robot=ROBOT)
        ctrl.set_goal(goal)
        start = ctrl.step(QuasiStaticSim(CFG).measure(0.0, seq=0)).diagnostics
        d0 = start.distance_to_goal
        tolerance = min(goal.tolerance_pos_m, CFG.object.radius_m * goal.tolerance_theta_rad)
        bound_s = 2.0 * np.log(max(d0, tolerance) / tolerance) / robust.decay_per_s
        assert bound_s + robust.stall_progress_window_s <= MATRIX_DURATION_S, (spec, bound_s)


def _naive_u(ctrl: Controller, offset_m: float) -> tuple[np.ndarray, float]:
    """The naive field's ``u`` [rad/s] (``−gain a``: linear in the gain) and the distance
    [m] for an object goal ``offset_m`` along x from the configured pose."""
    pose = np.asarray(CFG.object.pose_init, float)
    out = ctrl.stages.fields["naive"](
        q=np.asarray(CFG.grasp.q_init_rad), pose=pose, q_goal=np.zeros(N),
        pose_goal=pose + np.array([offset_m, 0.0, 0.0]), wq=np.ones(N),
        p=np.array([1.0, 1.0, 0.0]), has_q=0.0, has_o=1.0, tolerances=np.full(3, 1e-4),
        M=np.eye(3, N), squeeze=np.zeros((N, N)), params=ctrl._params)
    return np.asarray(out["u"]).ravel(), float(out["distance"])


def test_within_the_boost_distance_the_gain_grows_as_the_error_falls() -> None:
    """``gain_boost_distance_m`` = d₀: at a goal error d < d₀ the field's gain is
    ``gain · min(d₀/d, gain_boost_max)`` (the approach keeps its speed), beyond d₀ the
    plain gain; off (0), the plain gain everywhere."""
    plain = Controller(CFG, robot=ROBOT)
    boosted = Controller(with_section_keys(CFG, "controller", gain_boost_distance_m=0.01,
                                           gain_boost_max=5.0), robot=ROBOT)
    for offset, factor in ((0.03, 1.0), (0.01, 1.0), (0.005, 2.0), (0.004, 2.5),
                           (0.001, 5.0)):
        u0, dist = _naive_u(plain, offset)
        u1, _ = _naive_u(boosted, offset)
        assert dist == pytest.approx(offset)
        np.testing.assert_allclose(u1, factor * u0, rtol=1e-9, atol=1e-15)
    speeds = [np.linalg.norm(_naive_u(boosted, e)[0]) for e in (0.01, 0.005, 0.0025)]
    np.testing.assert_allclose(speeds, speeds[0], rtol=1e-9)  # constant inside d₀


def _window_rows_of_tick(ctrl: Controller, params: np.ndarray, *,
                         measured: bool) -> tuple[np.ndarray, np.ndarray]:
    """The window rows' lower and upper bounds (lower row, upper row of each contact)
    that the whole tick builds for the controller's last state, with the forces of
    that state marked measured or not, under ``params``."""
    f = ctrl.functions
    state = ctrl._state.copy()
    state[f.state.slices["has_forces"]] = float(measured)
    out = f.tick_given(state, ctrl._goal, ctrl._memory, params, np.zeros(f.stages.nv))
    qp = np.asarray(out[2]).ravel()
    lo, up = qp[f.qp.slices["lo"]], qp[f.qp.slices["up"]]
    rows = PER_CONTACT * np.arange(K)
    return lo[rows], up[rows + 1]


def test_estimated_forces_shrink_the_window_by_the_extra_margin_and_measured_do_not() -> None:
    """``force_window_margin_estimated_n`` = m: on a tick whose forces are estimated
    (blind, from the efforts) the barrier rows ``−β (f − f_min) ≤ dt F_n q̇ ≤ β (f_max
    − f)`` see ``f_min + m`` and ``f_max − m``, so each bound moves by exactly ``β m``
    inward; the same tick with its forces measured is unchanged."""
    sim = CFG.sim.model_copy(update={"publish_forces": False, "publish_object": False})
    blind = CFG.model_copy(update={"sim": sim})
    ctrl = Controller(blind, robot=ROBOT)
    plant = QuasiStaticSim(blind)
    ctrl.set_goal(Goal(q_rad=np.asarray(CFG.grasp.q_init_rad)))
    for i in range(3):
        cmd = ctrl.step(plant.measure(i * DT, seq=i))
        plant.step(cmd.dq_rad_s, DT)
    margin = 0.75
    lay = ctrl.stages.params
    wide = ctrl._params.copy()
    wide[lay.slices["margin_est"]] = margin
    beta = float(ctrl._params[lay.slices["beta"]][0])
    active = np.asarray(cmd.diagnostics.active, bool)
    assert active.sum() >= 3
    lo0, up0 = _window_rows_of_tick(ctrl, ctrl._params, measured=False)
    lo1, up1 = _window_rows_of_tick(ctrl, wide, measured=False)
    np.testing.assert_allclose(lo1[active] - lo0[active], beta * margin, rtol=1e-9)
    np.testing.assert_allclose(up1[active] - up0[active], -beta * margin, rtol=1e-9)
    for bounds0, bounds1 in zip(_window_rows_of_tick(ctrl, ctrl._params, measured=True),
                                _window_rows_of_tick(ctrl, wide, measured=True),
                                strict=True):
        np.testing.assert_array_equal(bounds0, bounds1)
    # the key sets the same number, and a margin that leaves no window is refused
    keyed = Controller(
        with_section_keys(blind, "controller", force_window_margin_estimated_n=margin),
        robot=ROBOT)
    np.testing.assert_array_equal(keyed._params, wide)
    half = (CFG.grasp.force_max_n - CFG.grasp.force_min_n) / 2
    with pytest.raises(ConfigError, match=r"controller\.force_window_margin_estimated_n"):
        with_section_keys(CFG, "controller", force_window_margin_estimated_n=half)


def test_the_robust_profile_is_the_default_scene_with_other_controller_keys() -> None:
    """``config/robust.toml`` changes only what the controller assumes and how it is
    tuned; the robot, object, grasp, simulator and service are the default scene's."""
    robust = load_config(profile_config_path("robust"))
    for section in ("object", "grasp", "sim", "service", "mujoco"):
        assert getattr(robust, section) == getattr(CFG, section), section
    # the same robot (its URDF path comes back resolved through ``extends``)
    here = Path(default_config_path()).parent
    assert (here / robust.robot.urdf).resolve() == (here / CFG.robot.urdf).resolve()
    assert robust.robot.model_dump(exclude={"urdf"}) == CFG.robot.model_dump(exclude={"urdf"})
    assert robust.contacts.sticking == "rigid" and robust.contacts.effort_keep_n > 0
    assert robust.controller.force_rate_max_n_s > 0
    assert robust.controller.gain_per_s < CFG.controller.gain_per_s
    assert robust.controller.gain_boost_distance_m > 0
    assert robust.controller.force_window_margin_estimated_n > 0
    # blind: one pooled identified stiffness, and no sliding test on the estimate
    assert robust.contacts.identify_blind and not robust.controller.effort_sliding
    assert set(PROFILES) == {p for _, _, p in RUNS if p}
    # the matrix applies the profile's own keys over a scene: over the default scene
    # that is the profile file itself
    assert profile_config(CFG, "robust").model_dump(exclude={"robot"}) \
        == robust.model_dump(exclude={"robot"})
    with pytest.raises(ConfigError, match="profile"):
        profile_config_path("fast")


@pytest.mark.parametrize(("section", "key", "value"), [
    ("controller", "force_rate_max_n_s", -1.0), ("controller", "force_rate_max_n_s", "nan"),
    ("controller", "gain_boost_distance_m", -0.01),
    ("controller", "gain_boost_distance_m", "inf"),
    ("controller", "gain_boost_max", 0.5), ("controller", "gain_boost_max", "nan"),
    ("contacts", "effort_keep_n", -0.5), ("contacts", "effort_keep_n", "nan"),
    ("controller", "force_window_margin_estimated_n", -0.1),
    ("controller", "force_window_margin_estimated_n", "nan")])
def test_the_new_keys_reject_bad_values_by_name(section: str, key: str,
                                                value: float | str) -> None:
    """Negative, non-finite and (for the boost's cap) below-1 values are a
    ``ConfigError`` naming the key; the config they were meant for is unchanged."""
    before = getattr(CFG, section).model_dump()
    with pytest.raises(ConfigError, match=re.escape(f"{section}.{key}")):
        with_section_keys(CFG, section, **{key: float(value)})
    assert getattr(CFG, section).model_dump() == before


def test_a_scene_file_with_a_bad_new_key_is_a_config_error_naming_it(tmp_path: Path) -> None:
    here = Path(default_config_path()).parent
    bad = tmp_path / "bad.toml"
    bad.write_text(f'extends = "{here / "robust.toml"}"\n[controller]\n'
                   'gain_boost_max = 0.5\n')
    with pytest.raises(ConfigError, match=r"controller\.gain_boost_max"):
        load_config(bad)


@pytest.mark.parametrize(("text", "match"), [
    ('extends = "default.toml"\n[controlller]\ngain_per_s = 0.3\n', "controlller"),
    ("[controller\ngain_per_s = 0.3\n", "not valid TOML")])
def test_a_bad_profile_file_is_a_config_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             text: str, match: str) -> None:
    """A section the scene lacks, or a file that is not TOML, names what is wrong."""
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    monkeypatch.setattr(robustness, "profile_config_path", lambda profile: bad)
    with pytest.raises(ConfigError, match=match):
        profile_config(CFG, "bad")


@pytest.mark.timeout(120)
def test_a_matrix_run_with_the_profile_keeps_the_scenes_plant() -> None:
    """The profile's run of a seed is on the same plant as the default's (the same true
    forces at t = 0) but another controller (another outcome or peak)."""
    draw = draw_plant(0)
    runs = [run_matrix_case(MatrixCase(draw, "reach:0.02", "qp", "sensed", duration_s=0.5,
                                       profile=p)) for p in ("", "robust")]
    assert runs[0].envelope_max_n[0] == pytest.approx(runs[1].envelope_max_n[0], abs=1e-6)
    assert runs[0].case.key != runs[1].case.key
    assert runs[1].case.key.endswith("/robust")
    assert runs[0].result.max_normal_force_n != runs[1].result.max_normal_force_n
