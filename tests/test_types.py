"""The controller's records (wamqp.control.types): Diagnostics built by hand."""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.control.types import Diagnostics, ReportLayout, TickStatus


def test_defaults_are_an_idle_tick() -> None:
    d = Diagnostics()
    assert d.status is TickStatus.NO_GOAL and d.reason == ""
    assert d.active.shape == (0,) and d.active.dtype == np.bool_
    assert d.forces_n.shape == (0, 2) and d.predicted_forces_n.shape == (0, 2)
    np.testing.assert_array_equal(d.object_pose, np.zeros(3))
    assert d.max_normal_force_n == 0.0 and d.tick_time_s == 0.0


def test_fields_are_keyword_only_and_settable() -> None:
    with pytest.raises(TypeError):
        Diagnostics(TickStatus.OK)  # type: ignore[misc]
    forces = np.array([[3.0, 0.5], [7.5, -1.0]])
    d = Diagnostics(status=TickStatus.OK, forces_n=forces, distance_to_goal=0.25)
    assert d.max_normal_force_n == 7.5 and d.distance_to_goal == 0.25
    d.forces_n = forces[:1]
    d.active = np.array([True])
    assert d.max_normal_force_n == 3.0 and d.active.tolist() == [True]
    with pytest.raises(AttributeError):
        d.typo_field = 1.0  # type: ignore[attr-defined]
    text = repr(d)
    assert text.startswith("Diagnostics(status=") and "distance_to_goal=0.25" in text


def test_of_report_reads_its_arrays_where_the_layout_says() -> None:
    report = np.arange(12.0)
    report[0:2] = (1.0, 0.0)  # the graph's 0/1 active mask
    layout = ReportLayout(active=slice(0, 2), forces=slice(2, 6), predicted=slice(6, 10),
                          pose=slice(9, 12), force_shape=(2, 2))
    d = Diagnostics.of_report(report, layout, status=TickStatus.OK, rho=0.5, chi=1.0,
                              lyapunov=2.0, lyapunov_rate=-1.0, lyapunov_slack=0.0,
                              force_slack_max_n=0.0, stalled_for_s=0.0,
                              distance_to_goal=0.1, solve_status="solved",
                              solve_iterations=3)
    assert d.active.tolist() == [True, False]
    np.testing.assert_array_equal(d.forces_n, [[2.0, 3.0], [4.0, 5.0]])
    np.testing.assert_array_equal(d.predicted_forces_n, [[6.0, 7.0], [8.0, 9.0]])
    np.testing.assert_array_equal(d.object_pose, [9.0, 10.0, 11.0])
    assert np.shares_memory(d.forces_n, report)  # a view, not a copy
    assert d.max_normal_force_n == 4.0 and d.solve_iterations == 3 and d.reason == ""
