"""The randomised robustness matrix: the randomiser honours its ranges, the plant gets
the draw (the controller does not), the command dead time delays, the force abort cuts,
and a quick matrix (2 seeds) runs end to end on two workers."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config
from wamqp.experiments.robustness import (
    GOALS,
    RANGES,
    RUN_COLOURS,
    RUNS,
    TERMINAL_OUTCOMES,
    PlantDraw,
    apply_force_abort,
    draw_plant,
    force_abort_limit_n,
    make_matrix_plant,
    matrix_cases,
    matrix_markdown,
    plant_config,
    plot_envelope,
    run_matrix,
)
from wamqp.sim.runlog import RunLog

CFG = load_config(default_config_path())


def test_randomiser_honours_its_ranges_and_spans_them() -> None:
    draws = [draw_plant(s) for s in range(300)]
    for name, (lo, hi, kind) in RANGES.items():
        v = np.array([getattr(d, name) for d in draws])
        assert np.all((v >= lo) & (v <= hi)), name
        # the draws cover the range: both ends within 5 % of its span (log span for log)
        t = (np.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)) if kind == "log" \
            else (v - lo) / (hi - lo)
        assert t.min() < 0.05 and t.max() > 0.95, name
        # log-uniform: the median sits at the geometric mean, not the arithmetic one
        assert abs(np.median(t) - 0.5) < 0.1, name
    assert draw_plant(7) == draw_plant(7)
    assert draw_plant(7) != draw_plant(8)


def test_the_plant_gets_the_draw_and_the_mode_the_controller_keeps_nominal() -> None:
    d = draw_plant(3)
    sensed = plant_config(CFG, d, blind=False)
    blind = plant_config(CFG, d, blind=True)
    assert sensed.contacts.friction_mu == d.friction_mu
    assert sensed.sim.stiffness_scale == d.stiffness_scale
    assert sensed.sim.joint_noise_rad == d.joint_noise_rad
    assert sensed.sim.publish_forces and sensed.sim.publish_object
    assert not blind.sim.publish_forces and not blind.sim.publish_object
    # the nominal config (the controller's) is untouched
    assert CFG.contacts.friction_mu == 0.5 and CFG.sim.stiffness_scale == 1.0
    plant = make_matrix_plant(CFG, d, blind=True)
    state = plant.measure(0.0)
    assert state.contact_forces_n is None and state.object_pose is None
    assert state.effort_nm is not None and np.all(np.isfinite(state.effort_nm))
    nominal = make_matrix_plant(CFG, PlantDraw(0, 1.0, 0.9, 0.5, 1.0, 1.0, 0.0, 0.0),
                                blind=False)
    np.testing.assert_allclose(plant.kp, nominal.kp * d.kp_scale)
    np.testing.assert_allclose(plant.kd, nominal.kd * d.kd_scale)
    # the sticking grasp holds on the drawn plant: every cradle link touches at rest
    f = nominal.contact_forces()[:, 0]
    assert np.count_nonzero(f > 0.0) >= 4


def test_command_dead_time_delays_the_servo_reference() -> None:
    delay_s = 0.01
    d = PlantDraw(0, 1.0, 0.9, 0.5, 1.0, 1.0, delay_s, 0.0)
    plant = make_matrix_plant(CFG, d, blind=False)
    plain = make_matrix_plant(CFG, dataclasses.replace(d, command_delay_s=0.0), blind=False)
    cmd = np.full(plant.n_joints, 0.2)
    q0 = plant.q_ref
    for p in (plant, plain):
        p.step(cmd, 0.008)  # shorter than the dead time
    np.testing.assert_array_equal(plant.q_ref, q0)  # nothing reached the servo yet
    assert np.all(np.abs(plain.q_ref - q0) > 0.0)
    plant.step(cmd, 0.004)
    assert np.all(np.abs(plant.q_ref - q0) > 0.0)  # now it has


def test_force_abort_cuts_the_log_at_the_first_tick_over_the_limit() -> None:
    log = RunLog(["a"], 1.0, 25.0)
    for i in range(5):
        log.append(0.1 * i, np.zeros(1), np.zeros(3), np.array([[5.0 * i, 0.0]]), np.zeros(1))
    log.outcome = "timeout"
    cut, t = apply_force_abort(log, [0.0, 10.0, 40.0, 50.0, 0.0], limit_n=37.5)
    assert cut.outcome == "path_tolerance_violated" and len(cut.t_s) == 3
    assert t == pytest.approx(0.2)
    same, t_none = apply_force_abort(log, [0.0] * 5, limit_n=37.5)
    assert same is log and math.isnan(t_none)
    assert force_abort_limit_n(CFG) == pytest.approx(1.5 * CFG.grasp.force_max_n)


@pytest.mark.timeout(300)
def test_quick_matrix_runs_end_to_end(tmp_path: Path) -> None:
    cases = matrix_cases(2, duration_s=2.0)
    assert len(cases) == 2 * len(GOALS) * len(RUNS)
    results = run_matrix(cases, workers=2)
    assert [r.case for r in results] == cases
    for r in results:
        res = r.result
        assert math.isfinite(res.max_normal_force_n) and res.end_time_s <= 2.0 + 1e-9
        assert r.outcome in TERMINAL_OUTCOMES | {"timeout"}, r.case.key
        # a run is terminal or ran to the time limit (the current controller does not
        # yet end every run within 2 s: that is a target the matrix measures)
        assert r.terminal or res.end_time_s >= 2.0 - 2.0 / CFG.controller.rate_hz, r.case.key
        assert r.terminal == (r.outcome != "timeout")
        if r.forced:
            assert r.watched_peak_n > force_abort_limit_n(CFG)
        assert r.envelope_t_s.shape == r.envelope_max_n.shape and r.envelope_t_s.size >= 1
    md = matrix_markdown(results, CFG, command="test")
    assert "QP controller, blind" in md and "naive field" in md
    assert "QP, robust profile, sensed" in md and "QP, robust profile, blind" in md
    assert md.count("\n| 0 |") + md.count("\n| 1 |") >= len(cases)  # every run is listed
    png = plot_envelope(results, tmp_path / "m.png", (1.0, 25.0))
    assert png is not None and png.stat().st_size > 1000
    assert set(RUN_COLOURS) == set(RUNS)  # every row of the table is in the plot


def test_identify_tool_reports_the_plant_and_the_estimate() -> None:
    from wamqp.experiments.identify import identify_seed, table

    row = identify_seed(6, duration_s=0.4)  # a soft plant (×0.29) with four contacts
    assert row.plant_stiffness_n_per_m == pytest.approx(
        CFG.contacts.normal_stiffness_n_per_m * draw_plant(6).stiffness_scale)
    assert row.links >= 2
    assert math.isfinite(row.identified_n_per_m) and math.isfinite(row.noise_free_n_per_m)
    k0 = CFG.contacts.normal_stiffness_n_per_m
    assert 0.02 * k0 <= row.identified_n_per_m <= 50 * k0  # the identifier's bounds
    assert "| 6 |" in table([row])
