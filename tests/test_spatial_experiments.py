"""The spatial experiments (issue 11) on the quasi-static plant, with budgets in ticks.

- the plant's line contacts: a link tilting through flat on a box face moves its contact
  point continuously (the deepest point jumps between the link's ends);
- a short lift rises with every force in the window, the statics converging every step;
- lift 5 cm, sideways 5 cm and the 0.2 rad turn reach their goals within 1500 ticks,
  every force in the window, the box held;
- the QP's squeeze keeps every force in the window and ends ``jam_avoided_no_progress``
  within 1500 ticks; the naive field's passes 2·f_max within 300 ticks
  (docs/results.md, "Spatial: Baxter hugs a box");
- the section and figures are written from the results.
"""

from __future__ import annotations

import numpy as np
import pytest

from wamqp.config import load_config
from wamqp.control.controller import Controller
from wamqp.experiments.spatial import (
    SpatialCase,
    make_goal,
    run_spatial_case,
    scene_path,
    spatial_cases,
    spatial_figures,
    spatial_markdown,
)
from wamqp.model.primitives import ObjectGeometry, primitive_from_config
from wamqp.model.robot import load_robot
from wamqp.model.spatial_statics import LineContactGeometry
from wamqp.sim.quasistatic import QuasiStaticSim
from wamqp.sim.rollout import rollout

#: The controller's tick of the scene [s] (500 Hz).
DT_S = 0.002


@pytest.fixture(scope="module")
def cfg():
    return load_config(scene_path())


@pytest.fixture(scope="module")
def robot(cfg):
    return load_robot(cfg, spatial=True)


def test_line_contact_point_is_continuous_through_flat(cfg) -> None:
    """A 0.3 m capsule pressed 2 mm into the box's +y face, tilted from −2° to +2°
    through flat: the deepest point jumps by about half the link's length at flat, the
    plant's centre of pressure moves by less than 2 cm between 0.1° steps and is the
    middle of the overlap when flat; the penetration never lapses."""
    prim = primitive_from_config(cfg.object)
    half_y = 0.5 * cfg.object.size_m[1]
    r = 0.06
    base = ObjectGeometry(prim, np.array([r]), np.array([0.3]))
    line = LineContactGeometry(base)
    p, R = np.zeros(3), np.eye(3)
    points: dict[str, list[np.ndarray]] = {"deepest": [], "pressure": []}
    for tilt in np.radians(np.linspace(-2.0, 2.0, 41)):
        centre = np.array([0.0, half_y + r - 0.002, 0.0])
        half = 0.15 * np.array([np.cos(tilt), np.sin(tilt), 0.0])
        a, b = (centre - half)[None], (centre + half)[None]
        points["deepest"].append(base(a, b, p, R).link_point_m[0])
        g = line(a, b, p, R)
        assert g.penetration_m[0] > 0.0
        np.testing.assert_allclose(g.normal[0], [0.0, -1.0, 0.0], atol=1e-9)  # link → box
        points["pressure"].append(g.link_point_m[0])
    jump = {k: np.linalg.norm(np.diff(np.array(v), axis=0), axis=1).max()
            for k, v in points.items()}
    assert jump["deepest"] > 0.1  # what the one-point model does at flat
    assert jump["pressure"] < 0.02
    assert abs(points["pressure"][20][0]) < 1e-6


def test_short_lift_rises_in_window(cfg, robot) -> None:
    """150 ticks of the 5 cm lift: the box rises ≥ 5 mm, every touching link stays in the
    window, no equilibrium left unconverged."""
    goal = make_goal(cfg, "lift:0.05", robot)
    plant = QuasiStaticSim(cfg, robot=robot)
    ctrl = Controller(cfg, robot=robot)
    ctrl.set_goal(goal)
    log = rollout(ctrl, plant, 150 * DT_S)
    a = log.arrays()
    assert log.dimension == 3 and a["forces_n"].shape[2] == 3
    rise = a["object_pose"][-1, 2] - a["object_pose"][0, 2]
    assert rise > 0.005
    fn = a["forces_n"][:, :, 0]
    touching = fn[0] > 0.0
    assert touching.sum() >= 4
    assert np.all((fn[:, touching] >= cfg.grasp.force_min_n)
                  & (fn[:, touching] <= cfg.grasp.force_max_n))
    assert plant.unconverged_steps == 0


@pytest.fixture(scope="module")
def squeezes():
    """The QP squeeze to its end (at most 1500 ticks), the naive field's over 300."""
    return {"qp": run_spatial_case(SpatialCase("squeeze", "qp", "sensed",
                                               duration_s=1500 * DT_S)),
            "naive": run_spatial_case(SpatialCase("squeeze", "naive", "sensed",
                                                  duration_s=300 * DT_S))}


def test_qp_squeeze_stays_in_window_and_ends_jam_avoided(cfg, squeezes) -> None:
    qp = squeezes["qp"]
    assert qp.outcome == "jam_avoided_no_progress"
    assert qp.max_normal_force_n <= cfg.grasp.force_max_n
    assert qp.min_normal_force_n >= cfg.grasp.force_min_n
    assert qp.in_window_fraction == 1.0
    assert not qp.dropped


def test_naive_squeeze_crushes_past_twice_the_window(cfg, squeezes) -> None:
    naive = squeezes["naive"]
    assert naive.max_normal_force_n > 2.0 * cfg.grasp.force_max_n
    assert naive.in_window_fraction < 1.0 and not naive.dropped


@pytest.mark.parametrize("goal", ["lift:0.05", "side:0.05", "yaw:0.2"])
def test_object_goals_succeed_in_window(cfg, goal: str) -> None:
    r = run_spatial_case(SpatialCase(goal, "qp", "sensed", duration_s=1500 * DT_S))
    assert r.outcome == "succeeded"
    assert r.position_error_m < 0.004 and r.angle_error_rad < 0.015  # truth, not estimate
    assert r.max_normal_force_n <= cfg.grasp.force_max_n
    assert r.in_window_fraction == 1.0 and not r.dropped


def test_section_and_figures(cfg, squeezes, tmp_path) -> None:
    results = list(squeezes.values())
    names = spatial_figures(results, cfg, tmp_path)
    assert names and all((tmp_path / n).stat().st_size > 0 for n in names)
    md = spatial_markdown(results, cfg, command="make experiments", figures=names)
    assert md.startswith("## Spatial: Baxter hugs a box")
    assert md.count("| quasistatic | squeeze |") == 2


def test_cases_cover_goals_modes_and_plants() -> None:
    cases = spatial_cases(("quasistatic", "mujoco"))
    for plant in ("quasistatic", "mujoco"):
        mine = [c for c in cases if c.plant == plant]
        assert {(c.goal, c.mode) for c in mine if c.method == "qp"} == {
            (g, m) for g in ("squeeze", "lift:0.05", "side:0.05", "yaw:0.2")
            for m in ("sensed", "blind")}
        assert [c.goal for c in mine if c.method == "naive"] == ["squeeze"]
