"""Spatial experiments (issue 11): Baxter hugs a 2 kg box, sensed and blind.

Scene ``config/spatial/baxter_box.toml`` (14 arm joints, 8 candidate links, the
forearms and wrists touching, 2 kg box under gravity). Goals, all from the settled
initial grasp (the quasi-static plant's initial equilibrium):

- ``squeeze``: the joint goal along the grasp's object-fixed squeeze direction
  (:func:`wamqp.scenarios.max_min_squeeze` on the spatial sticking maps, every touching
  contact sticking, restricted to ``ker M``: the box held still while every normal
  force rises), where the linear prediction puts every contact at 2.5 f_max or beyond
  (:func:`wamqp.scenarios.squeeze_goal_along`);
- ``lift:<d>``: the box raised ``d`` [m] (world z);
- ``side:<d>``: the box moved ``d`` [m] sideways (world y, from one arm to the other);
- ``yaw:<a>``: the box turned ``a`` [rad] about the world vertical through its centre.

Methods: ``qp`` (the controller's QP command) and ``naive`` (the naive field, scaled
into the velocity limits, no QP: ends only at the goal or the time limit). Modes:
``sensed`` (pose and forces published) and ``blind`` (``sim.publish_object = false``,
``sim.publish_forces = false``: q, dq and efforts only). Plants: any kind
:func:`wamqp.experiments.cases.make_plant` builds (``quasistatic`` here; a MuJoCo kind
runs the same cases once its plant serves spatial scenes: ``--plant mujoco``). Every
metric comes from the plant's true state. Units: N, m, rad, s.

``python -m wamqp.experiments.spatial [--out docs/figures] [--quick]`` runs the set and
prints the markdown section; ``make experiments`` runs it as part of the suite.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from wamqp.config import SceneConfig, data_dir, load_config
from wamqp.control.types import Goal
from wamqp.experiments.cases import make_plant
from wamqp.experiments.runner import closed_loop, run_cases
from wamqp.model.robot import RobotModel, load_robot
from wamqp.model.spatial_grasp import object_geometry
from wamqp.model.spatial_maps import quaternion_to_rotation, sticking_maps_at
from wamqp.scenarios import max_min_squeeze, squeeze_goal_along
from wamqp.sim.runlog import RunLog

#: The spatial scene of the experiments.
SCENE = "spatial/baxter_box.toml"
#: A box touched by fewer links than this at any tick counts as dropped (held between
#: two arms it needs one a side; the squeeze lowers the box on purpose, so a height
#: criterion would not tell).
HELD_LINKS = 2


def scene_path() -> Path:
    return data_dir() / SCENE


@dataclass(frozen=True)
class SpatialCase:
    """One run: goal spec, method, sensing mode, plant kind, simulated time limit [s]."""

    goal: str
    method: str = "qp"
    mode: str = "sensed"
    plant: str = "quasistatic"
    duration_s: float = 4.0

    @property
    def key(self) -> str:
        return f"spatial/{self.plant}/{self.goal}/{self.method}/{self.mode}"


@dataclass
class SpatialResult:
    """Metrics of one spatial run (true plant state)."""

    case: SpatialCase
    outcome: str
    end_time_s: float  #: simulated time when the run ended [s]
    position_error_m: float  #: final ‖p − p_goal‖ (object goals), else NaN
    angle_error_rad: float  #: final ‖log(R_goalᵀ R)‖ (object goals), else NaN
    joint_error_rad: float  #: final max |q − q_goal| (joint goals), else NaN
    max_normal_force_n: float  #: largest f_n of any link over the run [N]
    min_normal_force_n: float  #: smallest f_n of the links touching at t = 0 [N]
    in_window_fraction: float  #: ticks with every initially touching f_n in the window
    dropped: bool  #: at some tick fewer than HELD_LINKS links touched the box
    rise_m: float  #: final z − z_0 [m]
    wall_s: float  #: wall time of the run [s] (machine-dependent)
    log: RunLog | None = field(default=None, repr=False)


def settled_state(cfg: SceneConfig, robot: RobotModel):
    """The quasi-static plant's initial equilibrium (the grasp taken, weight carried)."""
    return make_plant(cfg, "quasistatic", robot).state


def spatial_squeeze_goal(cfg: SceneConfig, robot: RobotModel) -> Goal:
    """The squeeze joint goal of the module docstring (every touching contact sticking)."""
    eq = settled_state(cfg, robot)
    c = cfg.contacts
    maps, _ = sticking_maps_at(robot, object_geometry(cfg, robot), eq.q_rad, eq.position_m,
                               eq.rotation, c.normal_stiffness_n_per_m,
                               c.tangential_stiffness_n_per_m,
                               cfg.robot.joint_stiffness_nm_per_rad)
    u, rates = max_min_squeeze(maps.M, maps.F[0::3], object_fixed=True)
    return squeeze_goal_along(cfg, robot, u, rates, eq.forces_n)


#: Angle tolerance of the object goals [rad]: tighter than the 0.03 rad default of
#: :class:`~wamqp.control.types.Goal`, which would pass a 0.2 rad turn 15 % short.
ANGLE_TOLERANCE_RAD = 0.01


def object_goal(pose: np.ndarray, *, offset_m: Sequence[float] = (0.0, 0.0, 0.0),
                yaw_rad: float = 0.0) -> Goal:
    """The box moved by ``offset_m`` (world) and turned ``yaw_rad`` about world z
    (position tolerance the default 3 mm, angle :data:`ANGLE_TOLERANCE_RAD`)."""
    p = np.asarray(pose[:3], dtype=float) + np.asarray(offset_m, dtype=float)
    R = pin.exp3(np.array([0.0, 0.0, yaw_rad])) @ quaternion_to_rotation(pose[3:])
    return Goal(object_pose=np.concatenate([p, pin.Quaternion(R).coeffs()]),
                tolerance_theta_rad=ANGLE_TOLERANCE_RAD)


def make_goal(cfg: SceneConfig, spec: str, robot: RobotModel) -> Goal:
    """``squeeze``, ``lift:<m>``, ``side:<m>`` or ``yaw:<rad>`` (module docstring)."""
    kind, _, arg = spec.partition(":")
    if kind == "squeeze":
        return spatial_squeeze_goal(cfg, robot)
    pose = settled_state(cfg, robot).object_pose
    value = float(arg)
    if kind == "lift":
        return object_goal(pose, offset_m=(0.0, 0.0, value))
    if kind == "side":
        return object_goal(pose, offset_m=(0.0, value, 0.0))
    if kind == "yaw":
        return object_goal(pose, yaw_rad=value)
    raise ValueError(f"unknown spatial goal {spec!r}")


def goal_label(spec: str) -> str:
    kind, _, arg = spec.partition(":")
    if kind == "squeeze":
        return "squeeze"
    if kind == "yaw":
        return f"turn {float(arg):g} rad about z"
    word = {"lift": "lift", "side": "sideways"}[kind]
    return f"{word} {100 * float(arg):g} cm"


def mode_cfg(cfg: SceneConfig, mode: str) -> SceneConfig:
    """The scene with the ``[sim]`` publishing flags of ``mode`` (sensed or blind)."""
    if mode == "sensed":
        return cfg
    if mode != "blind":
        raise ValueError(f"unknown mode {mode!r}")
    sim = cfg.sim.model_copy(update={"publish_object": False, "publish_forces": False})
    return cfg.model_copy(update={"sim": sim})


def pose_errors(pose: np.ndarray, goal_pose: np.ndarray) -> tuple[float, float]:
    """``(‖p − p_g‖ [m], ‖log(R_gᵀ R)‖ [rad])`` of 7-entry poses."""
    R, Rg = quaternion_to_rotation(pose[3:]), quaternion_to_rotation(goal_pose[3:])
    return (float(np.linalg.norm(pose[:3] - goal_pose[:3])),
            float(np.linalg.norm(pin.log3(Rg.T @ R))))


def summarize(case: SpatialCase, log: RunLog, goal: Goal, wall_s: float,
              keep: bool = True) -> SpatialResult:
    """Reduce a spatial run to a :class:`SpatialResult` (see its fields)."""
    a = log.arrays()
    fn = a["forces_n"][:, :, 0]
    ft, in_window = log.initial_contact_forces()
    pose = a["object_pose"]
    z = pose[:, 2]
    if goal.object_pose is not None:
        pos_err, ang_err = pose_errors(pose[-1], goal.object_pose)
    else:
        pos_err = ang_err = float("nan")
    q_err = (float(np.max(np.abs(a["q_rad"][-1] - goal.q_rad))) if goal.q_rad is not None
             else float("nan"))
    dropped = bool(np.min(np.count_nonzero(fn > 0.0, axis=1)) < HELD_LINKS)
    return SpatialResult(
        case=case, outcome=log.outcome, end_time_s=float(a["t_s"][-1]),
        position_error_m=pos_err, angle_error_rad=ang_err, joint_error_rad=q_err,
        max_normal_force_n=float(fn.max()),
        min_normal_force_n=float(ft.min()) if ft.size else 0.0,
        in_window_fraction=float(in_window.mean()) if ft.size else 0.0,
        dropped=dropped, rise_m=float(z[-1] - z[0]), wall_s=wall_s,
        log=log if keep else None)


def run_spatial_case(case: SpatialCase, config_path: str | None = None) -> SpatialResult:
    """One closed loop of ``case`` on a fresh plant and controller (scene at
    ``config_path``, default :data:`SCENE`)."""
    t0 = time.perf_counter()
    nominal = load_config(config_path or scene_path())
    robot = load_robot(nominal, spatial=True)
    goal = make_goal(nominal, case.goal, robot)
    log = closed_loop(mode_cfg(nominal, case.mode), case.plant, robot, goal, case.method,
                      case.duration_s)
    return summarize(case, log, goal, wall_s=time.perf_counter() - t0)


#: The goals of the set and their simulated time limits [s].
GOALS: tuple[tuple[str, float], ...] = (
    ("lift:0.05", 3.0), ("side:0.05", 3.0), ("yaw:0.2", 3.0))
#: The squeeze's time limits [s]: the naive field's (it only ends at the goal or
#: there; on the quasi-static plant it passes 2·f_max at every link by 0.6 s, and
#: at ≈ 1.05 s the box, squeezed at ≈ 200 N, squirts out of the grasp) and the QP's
#: (it stalls after ``controller.stall_time_s`` of no progress).
SQUEEZE_NAIVE_S, SQUEEZE_QP_S = 0.8, 3.0


def spatial_cases(plants: Sequence[str] = ("quasistatic",), quick: bool = False
                  ) -> list[SpatialCase]:
    """The set on each plant kind: the squeeze (naive sensed; QP sensed and blind),
    then every goal of :data:`GOALS` with the QP, sensed and blind. ``quick`` cuts
    every time limit to a quarter (figures and smoke runs only)."""
    cut = 0.25 if quick else 1.0
    cases: list[SpatialCase] = []
    for plant in plants:
        cases.append(SpatialCase("squeeze", "naive", "sensed", plant, SQUEEZE_NAIVE_S * cut))
        for mode in ("sensed", "blind"):
            cases.append(SpatialCase("squeeze", "qp", mode, plant, SQUEEZE_QP_S * cut))
        for goal, duration in GOALS:
            for mode in ("sensed", "blind"):
                cases.append(SpatialCase(goal, "qp", mode, plant, duration * cut))
    return cases


def run_spatial(cases: Sequence[SpatialCase], workers: int | None = None,
                config_path: str | None = None,
                progress: Callable[[SpatialResult], None] | None = None
                ) -> list[SpatialResult]:
    """Run ``cases`` (in worker processes, like the planar set); results in case order."""
    return run_cases(cases, workers=workers, config_path=config_path, progress=progress,
                     run=run_spatial_case)


def _num(v: float, scale: float = 1.0, fmt: str = ".1f") -> str:
    return "–" if not np.isfinite(v) else format(v * scale, fmt)


def spatial_table(results: Sequence[SpatialResult]) -> str:
    """The markdown table of the runs (errors in mm / mrad, forces in N)."""
    rows = ["| plant | goal | method | sensing | outcome | end [s] | final error | "
            "max f_n [N] | min f_n [N] | in window | dropped | Δz [mm] |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        c = r.case
        if np.isfinite(r.joint_error_rad):
            err = f"{_num(r.joint_error_rad, 1e3, '.0f')} mrad (joints)"
        else:
            err = (f"{_num(r.position_error_m, 1e3)} mm, "
                   f"{_num(r.angle_error_rad, 1e3, '.0f')} mrad")
        rows.append(
            f"| {c.plant} | {goal_label(c.goal)} | {c.method} | {c.mode} | `{r.outcome}` | "
            f"{r.end_time_s:.2f} | {err} | {r.max_normal_force_n:.1f} | "
            f"{r.min_normal_force_n:.1f} | {100 * r.in_window_fraction:.0f} % | "
            f"{'yes' if r.dropped else 'no'} | {1e3 * r.rise_m:+.1f} |")
    return "\n".join(rows)


def spatial_markdown(results: Sequence[SpatialResult], cfg: SceneConfig, *, command: str,
                     figures: Sequence[str] = (), notes: str = "",
                     machine: str = "") -> str:
    """The section ``## Spatial: Baxter hugs a box`` of docs/results.md."""
    g = cfg.grasp
    wall = sum(r.wall_s for r in results)
    parts = [
        "## Spatial: Baxter hugs a box",
        "",
        f"Scene `config/{SCENE}`: Baxter (14 arm joints), a {cfg.object.mass_kg:g} kg box "
        f"of {' × '.join(f'{v:g}' for v in cfg.object.size_m)} m under gravity, "
        f"{len(cfg.contacts.links)} candidate links; force window "
        f"[{g.force_min_n:g}, {g.force_max_n:g}] N (2·f_max = {2 * g.force_max_n:g} N). "
        f"Command: `{command}`"
        + ("" if command.startswith("python -m wamqp.experiments.spatial") else
           " (the spatial set alone: `python -m wamqp.experiments.spatial`)")
        + ". Blind: `sim.publish_object = false`, "
        "`sim.publish_forces = false` (q, dq and efforts only). Errors in mm and mrad "
        "(the rotation vector of `R_goalᵀ R`); *min f_n* over the links touching at "
        "t = 0; *in window*: ticks with all of them inside the window; *dropped*: at "
        f"some tick fewer than {HELD_LINKS} links touching the box; *Δz*: final height "
        f"change. Wall time of the set: {wall:.0f} s of runs{machine}.",
        "",
        spatial_table(results),
        "",
    ]
    parts += [f"![{name}](figures/{name})" for name in figures]
    if notes:
        parts += ["", notes.rstrip()]
    return "\n".join(parts) + "\n"


def spatial_figures(results: Sequence[SpatialResult], cfg: SceneConfig, out: Path
                    ) -> list[str]:
    """The 3-D snapshots and force traces into ``out``; their file names."""
    from wamqp.experiments.spatial_plots import plot_force_traces, plot_snapshots_3d

    robot = load_robot(cfg, spatial=True)
    by = {(r.case.plant, r.case.goal, r.case.method, r.case.mode): r for r in results
          if r.log is not None}
    names: list[str] = []
    for plant in sorted({r.case.plant for r in results}):
        lift = by.get((plant, "lift:0.05", "qp", "sensed"))
        if lift is not None:
            p = plot_snapshots_3d(lift.log, cfg, robot, out / f"spatial_lift_{plant}.png",
                                  title=f"{plant}: lift 5 cm, QP, sensed: {lift.outcome}")
            names.append(p.name)
        runs = [(f"{goal_label(goal)}, {method}, {mode}", by[key].log)
                for key in sorted(by) if key[0] == plant
                for goal, method, mode in [key[1:]]]
        if runs:
            p = plot_force_traces(runs, cfg, out / f"spatial_forces_{plant}.png")
            names.append(p.name)
    return names


#: What the table alone does not say (written from the run named in the section;
#: rerun and re-read after a change of the controller, the plants or the scene).
NOTES = """\
Reading (runs of 2026-12-16, the MuJoCo squeeze re-read after the scene's `impratio`
change; the grasp of docs/scenes.md, "Finding the grasp": each arm's forearm and wrist
touch; wall times above, on the 2 cores of the shared development container; the runs
are deterministic, the times are not):

- **The grasp decides the object goals.** With four links sticking, the box's
  squeeze-free motions are `M ker F` (`spatial_maps.squeeze_free_twists`, printed by
  `wamqp grasp`). The earlier upper-arm + forearm grasp had 2 of them: its touching
  links hung on 4 joints per arm (the 6 wrist joints touched nothing), so the 5 cm
  lift stalled at 4.2 cm (`jam_avoided_no_progress`) and the 0.2 rad turn 195 mrad
  short. With forearm + wrist every arm joint is upstream of a contact and all 6
  directions are free: lift, sideways and turn succeed on both plants, sensed and
  blind, every force in the window (≤ 40 N), the box never dropped. Object goals end
  within 3 mm and 10 mrad (this set's tolerances; the `Goal` default of 30 mrad would
  pass the turn 15 % short).
- **Blind on MuJoCo** the final errors are 28–34 mrad although the controller reports
  the goal reached: MuJoCo settles the box 2.5 mm and 28 mrad away from the model's
  equilibrium, where the blind controller's pose estimate starts and which it cannot
  see (q, dq and efforts only). Sensed runs correct it (≤ 10 mrad).
- **Squeeze** (object-fixed now: this grasp has joint motions that raise every normal
  force with the box held still, ≈ 400 N/rad each). Quasi-static: the naive field
  passes 2·f_max at every link by 0.6 s (185.6 N at its 0.8 s limit; the statics
  converge throughout); run on, the box squirts out of the grasp at ≈ 1.05 s at ≈ 200
  N. The QP keeps every force in the window (≤ 27 N) and ends
  `jam_avoided_no_progress` at 2.0 s, sensed and blind. MuJoCo: the naive field stops
  at 104.7 N, because Baxter's motors saturate (from 0.3 s left_s0 and right_e0 at
  their 50 N·m, left_w1 at its 15 N·m: the URDF's effort limits, which the
  quasi-static plant does not have); the box then slides. The sensed QP keeps every
  force in the window (10.7–37.3 N) and ends `jam_avoided_no_progress` at 2.2 s. At
  MuJoCo's default `impratio` of 200 it did so on only 99 % of the ticks: the right
  wrist, sliding on the box's edge at the friction limit (the controller had it
  sliding, correctly), lost depth (1.28 → 0.01 mm in 16 ticks) while MuJoCo kept its
  force at 21 N (force/depth while sliding: 75 kN/m median against the configured 10
  kN/m; sticking contacts measure ≈ 10 kN/m), then dropped it in one step when the
  depth reached 0 (21 → 0 N, back ≈ 4 ticks later). The scene sets `[mujoco] impratio
  = 50`: every MuJoCo case here keeps every force in the window; at 100 the drop
  remained (98.4 %); the cost is a held box creeping 1.5 mm per 10 s instead of 0.5 mm
  (a gradual solimp onset or pyramidal cones did not help). On the skin variant
  (`mujoco_skin`, not in the table) the same sensed squeeze loses the grasp
  (`grasp_lost` at 1.07 s, measured before the stall clock's change). The blind QP
  squeeze on stock MuJoCo keeps every force in the window and ends
  `jam_avoided_no_progress` at 2.18 s. Two controller changes decide that row: (1) the
  stall clock restarts only after `controller.stall_recover_s` (50 ms) of
  uninterrupted progress — the slack stays above `stall_slack_rad_s` from 1.2 s except
  on 13 isolated ticks, and each of them restarted it, so the run timed out at 3 s;
  (2) this scene sets `controller.effort_sliding = false`: with the planar default's
  blind sliding test (sliding decided on the efforts' estimate) the same run let the
  box drop (timeout at 3 s, 61 % of the ticks in the window, the box 2.6 m down) — the
  estimate of a Baxter wrist at its cone's edge is not reliable enough to release a
  contact on.
- **Controller finding** (wamqp/control, reproduced on the earlier grasp, not changed
  here): before the upper-arm grasp's lift stall the command alternates sign every
  tick for 1 s (left_e1 up to ±0.48 rad/s, the box's height ±0.05 mm), a period-2
  cycle; the blind MuJoCo QP squeeze above flips joints by > 0.4 rad/s from 1.3 s.
"""


def default_plants() -> tuple[str, ...]:
    """The quasi-static plant, and stock MuJoCo when the ``mujoco`` extra is installed."""
    import importlib.util

    return ("quasistatic",) + (("mujoco",) if importlib.util.find_spec("mujoco") else ())


def run_spatial_section(out: Path, *, quick: bool = False, workers: int | None = None,
                        plants: Sequence[str] | None = None, command: str,
                        goals: Sequence[str] | None = None, machine: str = "",
                        progress: Callable[[SpatialResult], None] | None = None
                        ) -> tuple[list[SpatialResult], str]:
    """Run the set (only the cases of ``goals`` when given, e.g. ``["lift:0.05"]``),
    write its figures into ``out``; return results and the section."""
    cfg = load_config(scene_path())
    cases = spatial_cases(plants or default_plants(), quick=quick)
    if goals:
        cases = [c for c in cases if c.goal in goals]
        if not cases:
            raise ValueError(f"no case has a goal in {list(goals)}: the set's goals are "
                             f"squeeze, {', '.join(g for g, _ in GOALS)}")
    results = run_spatial(cases, workers=workers, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    figures = spatial_figures(results, cfg, out)
    return results, spatial_markdown(results, cfg, command=command, figures=figures,
                                     notes=NOTES, machine=machine)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m wamqp.experiments.spatial",
                                description=__doc__.splitlines()[0])
    p.add_argument("--out", default="docs/figures", help="directory for the PNG figures")
    p.add_argument("--quick", action="store_true", help="time limits cut to a quarter")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--plant", action="append", default=None,
                   help="plant kind (repeatable; default quasistatic and, when "
                        "installed, mujoco)")
    p.add_argument("--goal", action="append", default=None,
                   help="only this goal's cases (repeatable): squeeze, "
                        + ", ".join(g for g, _ in GOALS))
    args = p.parse_args(argv)

    def show(r: SpatialResult) -> None:
        print(f"{r.case.key}: {r.outcome} in {r.wall_s:.0f} s", flush=True)

    import os

    # wall times depend on the machine and its load: say which gave them
    machine = (f" on {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} "
               "when the set started")
    _, section = run_spatial_section(Path(args.out), quick=args.quick, workers=args.workers,
                                     plants=args.plant, goals=args.goal,
                                     command="python -m wamqp.experiments.spatial",
                                     machine=machine, progress=show)
    print(section)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
