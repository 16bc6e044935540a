"""The quick experiment set runs end to end and its results have the expected shape.

Preloads: the settled default grasp (≈ 2–3.4 N per contact); the naive squeeze climbs
to ≈ 80 N. One run of the quick set (``run_suite(quick=True)``, two worker processes)
is shared by every test of the module.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.experiments.cases import (
    METHODS,
    OBSTACLE_METHODS,
    VARIATIONS,
    Case,
    full_set,
    make_goal,
    quick_set,
    scene_for,
)
from wamqp.experiments.runner import Result
from wamqp.experiments.suite import run_suite

pytestmark = pytest.mark.timeout(180)

CFG: SceneConfig = load_config(default_config_path())
F_MIN, F_MAX = CFG.grasp.force_min_n, CFG.grasp.force_max_n


@pytest.fixture(scope="module")
def suite(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Result]]:
    root = tmp_path_factory.mktemp("experiments")
    results, _ = run_suite(root / "figures", root / "results.md", quick=True, progress=False,
                           matrix_seeds=0)  # the matrix: tests/test_robustness_matrix.py
    return root, {r.case.key: r for r in results}


def _get(results: dict[str, Result], group: str, plant: str, goal: str, method: str,
         variation: str = "nominal") -> Result:
    return results[Case(group, plant, goal, method, variation).key]


def test_every_case_has_a_result(suite: tuple[Path, dict[str, Result]]) -> None:
    _, results = suite
    assert set(results) == {c.key for c in quick_set()}
    for r in results.values():
        assert r.outcome in ("succeeded", "jam_avoided_no_progress", "grasp_lost", "timeout")
        assert math.isfinite(r.max_normal_force_n) and r.end_time_s <= r.case.duration_s


@pytest.mark.parametrize("plant", ["quasistatic", "mujoco_skin"])
def test_squeeze_naive_crushes_qp_keeps_the_window(
        suite: tuple[Path, dict[str, Result]], plant: str) -> None:
    _, results = suite
    naive = _get(results, "squeeze", plant, "squeeze", "naive")
    qp = _get(results, "squeeze", plant, "squeeze", "qp")
    # the naive field squeezes: forces far above the window, the object barely moves
    assert naive.max_normal_force_n > 2.5 * F_MAX, naive
    assert naive.object_max_displacement_m < 0.005, naive
    # the QP controller keeps every touching link's force inside the window
    assert qp.max_normal_force_n <= F_MAX, qp
    assert qp.min_normal_force_n >= F_MIN, qp
    assert qp.in_window_fraction == 1.0
    assert qp.outcome != "succeeded" or qp.in_window_fraction == 1.0


def test_squeeze_qp_on_quasistatic_stops_with_no_progress(
        suite: tuple[Path, dict[str, Result]]) -> None:
    _, results = suite
    qp = _get(results, "squeeze", "quasistatic", "squeeze", "qp")
    assert qp.outcome == "jam_avoided_no_progress", qp
    assert qp.joint_error_rad > 0.05  # it stopped well short of the squeeze goal


def test_squeeze_qp_on_stock_mujoco_never_exceeds_f_max(
        suite: tuple[Path, dict[str, Result]]) -> None:
    """Stock MuJoCo friction is tangentially rigid: the first tick saturates every
    contact's friction, the controller's grasp model loses rank and it holds
    (``grasp_lost``, reported in docs/results.md). It never pushes past f_max."""
    _, results = suite
    qp = _get(results, "squeeze", "mujoco", "squeeze", "qp")
    assert qp.max_normal_force_n <= F_MAX, qp


@pytest.mark.parametrize("plant", ["quasistatic", "mujoco_skin"])
def test_reach_succeeds_inside_the_window(suite: tuple[Path, dict[str, Result]],
                                          plant: str) -> None:
    _, results = suite
    r = _get(results, "reach", plant, "reach:0.02", "qp")
    goal = make_goal(CFG, "reach:0.02")
    assert r.outcome == "succeeded", r
    assert r.object_position_error_m <= goal.tolerance_pos_m * 1.2  # true pose, not estimate
    assert r.object_angle_error_rad <= goal.tolerance_theta_rad * 1.2
    assert r.object_displacement_m > 0.01  # it did move the object (≈ 15 mm)
    assert r.min_normal_force_n >= F_MIN and r.max_normal_force_n <= F_MAX, r


def test_reach_without_measured_forces(suite: tuple[Path, dict[str, Result]]) -> None:
    _, results = suite
    r = _get(results, "robustness", "quasistatic", "reach:0.02", "qp", "no_forces")
    assert r.outcome == "succeeded" and r.max_normal_force_n <= F_MAX, r


def test_markdown_and_figures(suite: tuple[Path, dict[str, Result]]) -> None:
    root, _ = suite
    md = (root / "results.md").read_text()
    for heading in ("## Headline: the squeeze goal", "## Squeeze goal", "## Object goals"):
        assert heading in md
    assert "naive field max f_n" in md and "| plant | method | outcome |" in md
    pngs = sorted((root / "figures").glob("*.png"))
    assert 3 <= len(pngs) <= 8, pngs
    for p in pngs:
        assert p.stat().st_size <= 150_000, p
        assert f"figures/{p.name}" in md
    assert (root / "figures" / "headline_squeeze.png").exists()


def test_case_sets_are_well_formed() -> None:
    full = full_set()
    assert len({c.key for c in full}) == len(full)  # no duplicates
    for c in full + quick_set():
        assert c.method in (*METHODS, *OBSTACLE_METHODS) and c.variation in VARIATIONS
        make_goal(CFG, c.goal)  # every goal spec parses
    cfg = scene_for(CFG, "stiffness_x5")
    assert cfg.sim.stiffness_scale == 5.0 and CFG.sim.stiffness_scale == 1.0
    with pytest.raises(ValueError):
        make_goal(CFG, "reach")
