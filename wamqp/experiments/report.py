"""Markdown tables of experiment results (the generated part of ``docs/results.md``).

Pure formatting: results in, text out. Forces [N], errors in mm / mrad, times [s].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from wamqp.config import SceneConfig
from wamqp.experiments.cases import VARIATIONS, goal_label
from wamqp.experiments.runner import Result

PLANT_LABEL = {"quasistatic": "quasi-static", "mujoco": "MuJoCo (stock friction)",
               "mujoco_skin": "MuJoCo + skins"}
METHOD_LABEL = {"naive": "naive field", "perturbed_no_qp": "perturbed field, no QP",
                "qp": "QP controller"}


def _f(v: float, fmt: str = ".1f") -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def outcome_text(r: Result) -> str:
    """The run's outcome; a goal reached with a force outside the window says so."""
    if not r.outcome:
        return "–"
    if r.outcome == "succeeded" and r.in_window_fraction < 1.0:
        return "succeeded, forces out of window"
    return r.outcome


def _outcome(r: Result) -> str:
    return f"**{outcome_text(r)}**"


def squeeze_table(results: Sequence[Result]) -> str:
    """Squeeze goal: naive vs perturbed without QP vs QP, per plant."""
    rows = []
    for r in results:
        if r.case.group != "squeeze":
            continue
        rows.append([
            PLANT_LABEL[r.case.plant], METHOD_LABEL[r.case.method], _outcome(r),
            _f(r.end_time_s, ".2f"), _f(r.max_normal_force_n), _f(r.min_normal_force_n, ".2f"),
            _f(100 * r.in_window_fraction, ".1f"), _f(r.joint_error_rad, ".3f"),
            _f(1000 * r.object_displacement_m), _f(1000 * r.object_max_displacement_m),
        ])
    return _table(["plant", "method", "outcome", "end [s]", "max f_n [N]", "min f_n [N]",
                   "in window [%]", "final joint error [rad]", "object moved [mm]",
                   "max [mm]"], rows)


def reach_table(results: Sequence[Result]) -> str:
    """Object goals, per goal and plant."""
    rows = []
    for r in results:
        if r.case.group != "reach":
            continue
        rows.append([
            goal_label(r.case.goal), PLANT_LABEL[r.case.plant], METHOD_LABEL[r.case.method],
            _outcome(r), _f(r.end_time_s, ".2f"), _f(1000 * r.object_position_error_m),
            _f(1000 * r.object_angle_error_rad, ".0f"), _f(r.max_normal_force_n),
            _f(r.min_normal_force_n, ".2f"), _f(100 * r.in_window_fraction, ".1f"),
        ])
    return _table(["goal", "plant", "method", "outcome", "time [s]", "position error [mm]",
                   "angle error [mrad]", "max f_n [N]", "min f_n [N]", "in window [%]"], rows)


def obstacles_table(results: Sequence[Result]) -> str:
    """Planner scenes: direct run vs planned run (planning model)."""
    rows = []
    for r in results:
        if r.case.group != "obstacles":
            continue
        why = r.reason.replace("|", "/")
        rows.append([
            goal_label(r.case.goal), r.case.method, _outcome(r), why or "–",
            str(r.waypoints) if r.case.method == "planned" else "–",
            _f(r.plan_time_s, ".2f"), _f(r.end_time_s, ".2f"),
            _f(1000 * r.min_clearance_m, ".2f"), _f(r.max_normal_force_n),
            _f(r.min_normal_force_n, ".2f"), _f(1000 * r.object_position_error_m),
        ])
    return _table(["scene", "run", "outcome", "stopped because", "waypoints", "plan [s]",
                   "time [s]", "min clearance [mm]", "max f_n [N]", "min f_n [N]",
                   "final position error [mm]"], rows)


def robustness_table(results: Sequence[Result], nominal: Sequence[Result] = ()) -> str:
    """QP controller under variations the controller does not know of."""
    rows = []
    for r in [*nominal, *results]:
        c = r.case
        err = (f"{_f(1000 * r.object_position_error_m)} mm / "
               f"{_f(1000 * r.object_angle_error_rad, '.0f')} mrad"
               if not math.isnan(r.object_position_error_m)
               else f"{_f(r.joint_error_rad, '.3f')} rad")
        rows.append([
            VARIATIONS[c.variation][1], PLANT_LABEL[c.plant], goal_label(c.goal), _outcome(r),
            _f(r.end_time_s, ".2f"), err, _f(r.max_normal_force_n),
            _f(r.min_normal_force_n, ".2f"), _f(100 * r.in_window_fraction, ".1f"),
        ])
    return _table(["variation", "plant", "goal", "outcome", "end [s]", "final error (true)",
                   "max f_n [N]", "min f_n [N]", "in window [%]"], rows)


def headline(results: Sequence[Result], cfg: SceneConfig) -> str:
    """One sentence per plant: naive vs QP on the squeeze."""
    by = {(r.case.plant, r.case.method): r for r in results if r.case.group == "squeeze"}
    lines = []
    for plant, label in PLANT_LABEL.items():
        naive, qp = by.get((plant, "naive")), by.get((plant, "qp"))
        if naive is None or qp is None:
            continue
        lines.append(
            f"- **{label}**: naive field max f_n **{naive.max_normal_force_n:.1f} N** "
            f"(object moved {1000 * naive.object_displacement_m:.1f} mm, "
            f"{outcome_text(naive)}); "
            f"QP controller max f_n **{qp.max_normal_force_n:.1f} N**, min "
            f"{qp.min_normal_force_n:.2f} N (window [{cfg.grasp.force_min_n:g}, "
            f"{cfg.grasp.force_max_n:g}] N), ends **{outcome_text(qp)}** at "
            f"{qp.end_time_s:.2f} s.")
    return "\n".join(lines)


def results_markdown(results: Sequence[Result], cfg: SceneConfig, *, command: str,
                     runtime_s: float, figures: Sequence[str], notes: str = "",
                     quick: bool = False, revision: str = "",
                     sections: Sequence[str] = ()) -> str:
    """The whole ``docs/results.md``; ``sections``: further markdown sections (the
    robustness matrix), placed after the robustness table."""
    squeeze = [r for r in results if r.case.group == "squeeze"]
    reach = [r for r in results if r.case.group == "reach"]
    robust = [r for r in results if r.case.group == "robustness"]
    robust_goals = {(r.case.plant, r.case.goal) for r in robust}
    nominal = [r for r in [*squeeze, *reach]
               if r.case.method == "qp" and (r.case.plant, r.case.goal) in robust_goals]
    parts = [
        "# Results",
        "",
        "Generated by `tools/experiments.py` — do not edit by hand; rerun "
        f"`{command}` (this run: {runtime_s:.0f} s wall"
        f"{', quick set' if quick else ''}"
        f"{f', commit {revision}' if revision else ''}). Default scene (`config/default.toml`): "
        f"force window [{cfg.grasp.force_min_n:g}, {cfg.grasp.force_max_n:g}] N, desired "
        f"{cfg.grasp.force_desired_n:g} N, controller at {cfg.controller.rate_hz:g} Hz. "
        "Every number is the plant's *true* state (not the controller's estimate).",
        "",
        "Plants: **quasi-static** — our nonlinear statics with stick/slip; **MuJoCo "
        "(stock friction)** — the generated MuJoCo scene (docs/mujoco.md), whose friction "
        "is tangentially rigid while sticking; **MuJoCo + skins** — the same scene with "
        "each link capsule on a skin sliding along the link on a spring of "
        f"{cfg.contacts.tangential_stiffness_n_per_m:g} N/m (the tangential compliance "
        "the controller's contact law assumes).",
        "",
        "## Headline: the squeeze goal",
        "",
        headline(results, cfg),
        "",
    ]
    if figures:
        parts += [f"![{f}](figures/{f})" for f in figures if f.startswith("headline")] + [""]
    parts += ["## Squeeze goal (arms closing on the object)", "", squeeze_table(squeeze), "",
              "## Object goals", "", reach_table(reach), ""]
    obstacles = [r for r in results if r.case.group == "obstacles"]
    if obstacles:
        parts += ["## Obstacle scenes: direct vs planned", "",
                  "The scenes of `config/scenes` (a tripod grasp, obstacles beside the arm "
                  "links), run on the planner's own model (quasi-static plant at the "
                  "planning rate) by `wamqp.planner.planning.execute`, which stops at the first "
                  "state closer than `d_safe` to an obstacle or with a force outside the "
                  "window. *direct*: the controller straight to the goal; *planned*: the "
                  "closed-loop RRT's waypoints tracked in turn.", "",
                  obstacles_table(obstacles), ""]
    if robust:
        parts += ["## Robustness (QP controller; the controller's model stays nominal)", "",
                  robustness_table(robust, nominal), ""]
    parts += [sec.rstrip() + "\n" for sec in sections]
    if notes:
        parts += [notes.rstrip(), ""]
    other = [f for f in figures if not f.startswith("headline")]
    if other:
        parts += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in other] + [""]
    return "\n".join(parts)
