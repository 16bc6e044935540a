"""The experiment suite: run the set, write the figures and ``docs/results.md``.

``python tools/experiments.py [--quick] [--out docs/figures] [--results docs/results.md]``
(``make experiments``). Deterministic: every plant and the joint noise are seeded.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.experiments import plots
from wamqp.experiments.cases import full_set, goal_label, quick_set
from wamqp.experiments.report import METHOD_LABEL, PLANT_LABEL, outcome_text, results_markdown
from wamqp.experiments.robustness import (
    MatrixResult,
    matrix_cases,
    matrix_markdown,
    plot_envelope,
    run_matrix,
)
from wamqp.experiments.runner import Result, run_cases
from wamqp.plotting import plot_run

COMMAND = "make experiments"

#: Observations that the tables alone do not say (kept with the generator so that the
#: page is rewritten as a whole). Written from the run of 2026-12-14; findings 1, 2 and
#: 4 re-read on the runs of 2026-12-16 (commits 80af378 and, after the tick became one
#: graph, wt-robust's merge of it), finding 2 again after the measured-progress stall;
#: rerun and re-read them after a change of the controller or the plants.
NOTES = """\
## Reading the tables

- *outcome*: `succeeded` (goal within tolerance), `jam_avoided_no_progress` (the QP
  found no jamming-free progress for `controller.stall_time_s` and held),
  `grasp_lost` (the controller's grasp model lost rank and it held), `timeout`
  (simulated time limit; the baselines without QP only end at the goal or there);
  "forces out of window" marks a goal reached with some force outside the window.
- *min f_n* is over the links touching at t = 0 (0 means a contact opened); *in
  window* is the share of ticks with all of them inside the window.
- The free direction at the default grasp rolls the disc: 2 cm along it is 15 mm in x
  and −110 mrad. The system is mirror-symmetric, so ± goals give mirrored runs.

## Findings

1. **Squeeze** (quasi-static and MuJoCo + skins): the naive field reaches the joint
   goal by crushing the object (≈ 80 N, over 3 × f_max, object moved < 4 mm); the
   perturbed field without the QP avoids the squeeze but lets the preload fall out of
   the window (a contact opens); the QP controller keeps every force inside the
   window and ends `jam_avoided_no_progress` after 1.5–1.6 s, 0.05–0.06 rad short of
   the squeeze goal, on the quasi-static plant and on MuJoCo + skins alike (on the run
   of 2026-12-14, before the tick became one graph, MuJoCo + skins stalled only after
   7.8 s).
2. **Stock MuJoCo friction breaks the controller's contact model.** MuJoCo's
   friction has no tangential spring: a sticking contact is tangentially as stiff as
   the servo chain behind it, far stiffer than the model's
   `contacts.tangential_stiffness_n_per_m`. The QP squeeze on stock MuJoCo keeps the
   forces in the window (11.6 N peak, 1.01 N least) and ends
   `jam_avoided_no_progress` at 2.1 s (on the run of 8fd724e it was still creeping at
   the 8 s limit: the measured-progress stall, docs/method.md); the ±1 cm reaches
   succeed in the window, the ±2 and ±3 cm ones succeed (1.3 and 2.5 s) with a contact
   opening for a few ticks (99.4 and 98.5 % of the ticks in the window; on the runs
   before 7aaf035, whose offline loop started the pose memory at the model's
   equilibrium instead of the first measured pose, ±2 cm stayed in it), and the 1 cm x
   translation gets there by sliding with a contact opening. (On the run of 2026-12-14
   the squeeze and the ±3 cm reaches ended `grasp_lost` on the first tick: the QP's
   command saturated the friction of all four contacts, the controller classified all
   four as sliding, for which the disc's
   rotation is indeterminate, and `G K Gᵀ` lost rank.) With the link skins (the
   tangential compliance the controller's contact law assumes) the MuJoCo results
   have the same shape as the quasi-static ones.
3. **Object goals**: ±1–3 cm along the free direction and a 50 mrad pure rotation
   succeed inside the window on the quasi-static and skinned MuJoCo plants. A pure
   1 cm translation in x is outside the reachable set: the controller stops with
   `jam_avoided_no_progress` instead of squeezing (on stock MuJoCo it gets there by
   sliding, with a contact opening on the way). Baselines on the 2 cm reach: the
   naive field gets there at 65–75 N, the perturbed field without the QP with low
   forces but an opened contact; only the QP controller does both.
4. **Robustness** (the controller's model stays nominal):
   - contact stiffness ×0.5 is harmless; ×2 and ×5 on the quasi-static plant end the
     2 cm reach `jam_avoided_no_progress` ≈ 1–1.5 mm outside the 3 mm tolerance,
     forces inside the window; on MuJoCo + skins the reach succeeds but a contact
     opens briefly; the ×0.5–×5 squeezes stall after 1.2–1.9 s, forces in the window;
   - actuator lag of 100 ms takes forces out of the window (the QP's one-tick force
     prediction assumes the command acts at once); 30 ms leaves the quasi-static
     reach hovering at the tolerance edge until the time limit;
   - joint noise of 1 mrad slows the reach (and touches f_min on the quasi-static
     plant); on the MuJoCo squeeze both noise levels let a contact open;
   - without measured forces and/or object pose the quasi-static runs are unchanged
     (the effort-based force estimate and the pose integration suffice); on MuJoCo +
     skins the estimate (from the efforts less the arms' inertial torque, see the
     matrix below) lets a contact open during the reach (in the window 91 % of the
     ticks without forces, 79 % with neither forces nor pose; with the pose alone
     missing, 100 %); without forces the squeeze stalls at 16.2 N, with neither it
     ends `grasp_lost` at 1.6 s (20.1 N peak).
5. **Obstacle scenes**: every direct run violates `d_safe` within 0.25 s (an arm link
   sweeps into the obstacle); the planned runs reach the goal with several mm of
   clearance and forces in the window (planning budget: the scene's
   `budget_iterations`, RRT iterations, so the same plan on any machine). These run on
   the planner's quasi-static model only; the planned waypoints have not been executed on MuJoCo.
"""

#: What the robustness matrix's tables alone do not say (written from the run named in
#: the section; rerun and re-read after a change of the controller or the plants).
MATRIX_NOTES = """\
Reading the matrix. *Before*: the same tick at commit a6c74ce (2026-12-16), where a
contact was sliding on the force ratio alone and the maps used the configured `k_n`;
*then*: commit 335fc36, with the slip test (`contacts.slip_speed_min_m_s` = 2 mm/s)
and the per-contact stiffness identification (`contacts.identify_stiffness`); *now*:
the defaults of this run — the same, a blind tick with efforts decides sliding on
its last force estimate (`controller.effort_sliding`; before, on the compliance
model's forces, which have no tangential part), a goal also stalls when its measured
`V` stops falling (`controller.stall_progress_fraction` 5 % in
`stall_progress_window_s` 3 s; the runs' limit went from 5 s to 8 s with it, and to
12 s with the robust profile's blind keys; *last*:
commit 8fd724e, before that stall). Sticking stays the configured spring: the
tangential stiffness identified online (`contacts.identify_tangential`, with the
pending motion gated by the rigidity it finds) lifts the sensed forces to 92 % here
but takes the nominal stock-MuJoCo reaches below f_min, so it is off (*tangential*: a
full `make experiments` run with it on, at 5c2b232). docs/method.md, Robustness, has
the measures, the diagnosis of the blind runs and the variants tried:

| runs | max f_n ≤ 1.1 f_max | no contact opens | squeeze ok | reaches succeed | terminal |
|---|---|---|---|---|---|
| QP sensed, before | 81 % | 23 % | 3 % | 87 % | 81 % |
| QP blind, before | 26 % | 8 % | 0 % | 20 % | 98 % |
| naive, before | 29 % | 21 % | 0 % | 44 % | 98 % |
| QP sensed, then (335fc36) | 89 % | 15 % | 0 % | 97 % | 78 % |
| QP blind, then (335fc36) | 26 % | 8 % | 0 % | 20 % | 98 % |
| QP sensed, last (8fd724e, 5 s) | 87 % | 14 % | 20 % | 94 % | 82 % |
| QP blind, last (8fd724e, 5 s) | 65 % | 9 % | 7 % | 84 % | 92 % |
| QP sensed, tangential (5c2b232) | 92 % | 18 % | 93 % | 92 % | 100 % |
| QP blind, tangential (5c2b232) | 68 % | 8 % | 33 % | 84 % | 98 % |
| QP sensed, `sticking = "rigid"`, `pending_leak_s = 2` | 97 % | 29 % | 3 % | 92 % | 74 % |
| QP blind, `sticking = "rigid"`, `pending_leak_s = 2` | 81 % | 3 % | 0 % | 83 % | 83 % |

(The `rigid` rows: 240 runs with those two keys changed, no naive runs, at commit
13d8353, before `controller.effort_sliding`. The sensed rows of this run differ from
335fc36's by one run each, and the naive field's not at all: the sensed tick is the
same math, rebuilt, and the closed loop on stock MuJoCo does not reproduce a run to
the last bit across builds.)

The counts below are this run's (the tables above); the traced causes are from the
matrix run at b4ebbaa (the first with `controller.effort_sliding`) unless said, whose
counts differed by one or two runs per row (a stock-MuJoCo closed loop does not
reproduce a run to the last bit across builds).

- **Squeezes end.** Runs are terminal now (sensed 82 → 100 %, blind 92 → 97–100 %: 0–3
  blind squeezes of 30 still reach the 8 s limit, run to run):
  on stock MuJoCo the QP kept promising a decrease of `V` that the plant absorbed
  (slack under the threshold, joints churning), so 20 sensed squeezes were still
  running at 5 s; 26–27 of 30 now end `jam_avoided_no_progress` (at 1.9–6.9 s), with
  the forces in the window. The same stall ends 3 sensed reaches (seeds 16, 18, 25;
  at 8fd724e 25 ran into the 5 s limit, 16 and 18 succeeded, at 4.0 and 2.8 s): 84–86
  of 90 succeed over the runs of 2026-12-17 (two runs of one tree differ by one or two
  such reaches).
- **Blind, reaches.** 71 of 90 succeed (target ≥ 80 %: missed; 76, met, on the run
  before the blind start, cc58eca; 335fc36: 18): the
  blind tick calls a contact sliding when its estimate from the efforts is at the
  cone's edge and it slips, as a sensed tick does with measured forces, and its cone
  rows no longer hold a tangential force the contact does not have. All that fail
  are forced (`path_tolerance_violated`, 19 of 19), at b4ebbaa mostly on the estimate
  with the true peak below 37.5 N (one estimate, seed 22, read 1266 N).
- **Blind, forces.** 60–67 % of the runs keep the largest true force within 1.1 f_max
  (335fc36: 26 %). The overshoot grows with the plant's stiffness (at b4ebbaa: 3 of
  36 runs on plants softer than configured, 15 of 44 at ×1–3, 24 of 40 above ×3;
  sensed: 2, 2, 10) — by default the stiffness identification needs a measured pose,
  so a blind tick's one-step prediction keeps the configured `k_n`. With the blind,
  pooled identification (`contacts.identify_blind = true`, measured on the 120 blind
  runs at b4ebbaa): 78 % within 1.1 f_max (above ×3: 11 of 40 over), but reaches 78 %
  (70 of 90) — off by default (docs/method.md).
- **Blind, squeeze.** 6–10 of 30 end without `grasp_lost` and not forced: over six
  runs of its 30 blind squeezes on 2026-12-17 (this tree and 892ce8e, before the
  tick's LDLᵀ solves and 24-point box form, alike: 7 and 10 there, 6, 6, 9 and 10
  here), 17–21 are forced, 6–9 end `jam_avoided_no_progress`, 2–3 `grasp_lost` and
  0–3 run to the 8 s limit (a stock-MuJoCo closed loop does not reproduce a run to the last
  bit, and the blind squeeze is the most sensitive row). Traced at
  b4ebbaa: most forced ones are forced on the estimate with the true peak below the
  abort's 37.5 N — the model's contact set, from the pose integrated with `M Δq`, has
  drifted onto the wrong link of an arm and the least squares puts the missing
  contact's torque on its neighbour.
- **Sensed.** 86–88 % within 1.1 f_max (the overshoot left is on the plants above ×3,
  where the identifier needs the force to change before it has a slope).
- **Contacts.** A contact touching at t = 0 still opens in 85–86 % of the sensed runs
  and 88–92 % of the blind ones: a ±3 N swing on contacts preloaded with 2.7–4 N (seed 1,
  traced: two of four open 30–50 ms after the first motion), the object's and the arms'
  dynamics on stiff sticking contacts, which no quasi-static prediction has. Traced
  on the nominal draw with the stiffness ×5 (one parameter at a time; this run's
  tree): from the first 10 ms the grasp's contacts sit at the cone's edge (|f_t| =
  μ f_n) and their normal forces swing 5–10 N within 6 ms (stick-slip); ×2, 25 ms of
  lag or k_p ×0.7 bring the least force to 0–0.5 N, the nominal plant keeps 1.09 N. A
  wider QP force margin (1 or 3 N instead of 0.25) and a command-rate cost in the QP
  (`½ w ‖q̇ − q̇_prev‖²`, w = 1–10, tried on a branch, not kept) each left the contact
  opening. Two measures built since, both off by default (docs/method.md, Robustness,
  has their matrix tables): the servo's command line in the QP's forces (a Smith
  predictor with the dead time identified from the commanded against the measured
  `q̇`, `controller.servo_delay_max_s`) cuts the ticks with a contact open by a quarter
  to a third (sensed 18 → 12–15 %) but leaves the column at 12–21 %; a bound on the
  command's acceleration away from zero (`controller.command_accel_max_rad_s2`, with
  `command_accel_release_n`) is the first that moves it (15 → 32–58 % sensed), at the
  cost of the reaches (object goals 81–89 %, below their 90 % target).
- **The robust profile** (`config/robust.toml`, the last two rows: the same plants, the
  controller with rigid sticking, the field 5× slower away from the goal (inside 1 cm it
  keeps its speed) and the object at most 2 cm/s, each contact's commanded force rate
  bounded at 5 N/s, the Lyapunov row's slack weight 10 → 1; blind, links estimated at ≥
  0.5 N kept active, the force window 0.75 N narrower at each edge where the forces are
  estimates, one pooled contact stiffness identified from the efforts' estimate and no
  sliding test on that estimate; docs/method.md, Robustness, "The robust profile", has
  why and each key's share). It meets every target, sensed and blind. Sensed: 115 of 120
  runs keep every initially touching contact closed with the peak within 1.1 f_max (96
  %; the defaults: 17), all 30 squeezes end `jam_avoided_no_progress`, 97 % of the
  reaches succeed and every run ends. Blind: 116 of 120 (97 %; the defaults 12–13 over
  two runs of this tree), all 30 squeezes end `jam_avoided_no_progress` (the defaults
  7–9), 83 of 90 object goals succeed (92 %, target 80 %; the defaults 71; the 7 others
  stall, the 50 mrad rotation on each of the six softest plants, ×0.21–0.41) and every
  run ends; the softest plant (seed 8, ×0.21) peaks at 32.4–32.7 N in three of its four
  goals. The last two blind keys are this run's: at 9236fa5, without them and with an 8
  s limit, the blind row kept 90 of 120 runs' contacts and forces, 29 of 30 squeezes, 70
  of 90 goals and ended 116 runs. Blind the slip speed that gates the sliding test
  differences a pose integrated from noisy joints (median 11 mm/s against the 2 mm/s
  gate on seed 16; sensed 0.04 mm/s), so the test was the estimate's force ratio alone
  and a contact flipped between sliding and sticking from tick to tick (seed 16's +2 cm
  reach: ρ 0.59 → 0.99 and the command 0.06 → 0.27 rad/s at each flip, a stick-slip
  cycle that opened `b_link3`). Without it the soft plants (×0.2–0.4) stall short of
  their goals; the pooled stiffness brings them back, and their reaches then converge at
  the Lyapunov row's guaranteed rate (V falls at 0.5/s), 7–9 s for ±2 cm, so the
  matrix's limit went from 8 s to 12 s: that bound (7.6 s from 2 cm to the 3 mm
  tolerance) plus the stall test's 3 s window. At 8 s, 7 blind runs were still
  converging. It is not the default: every object goal on the nominal plants takes 2–4×
  longer (±2 cm: 4.1–4.4 s against 1.0–1.3 s) and the ±3 cm reaches on the quasi-static
  and stock-MuJoCo plants do not end in 8 s.
- **The blind start** (7aaf035, every row): a blind controller's pose now starts where
  the grasp's touching links sit at the first measured joints (`Controller.reset`, as
  the service does when a bridge's stream starts; the offline loop now does the same).
  From the model's equilibrium, 12 of the 30 plants (most of them stiffer than
  configured) started with a loaded link missing from the contact set; 11 now start
  right. The sensed rows change too, their first tick's pose memory now being the
  measured pose instead of the equilibrium's (seed 18's robust squeeze: `grasp_lost` →
  `jam_avoided_no_progress`). The run before it (cc58eca) gave: defaults blind 8 % of
  runs' contacts kept, 84 % of reaches; the robust profile blind 79 %, 78 %, 28 of 30
  squeezes, 114 runs ending; sensed with it 114 both, 29 of 30 squeezes. On plants
  whose start was already right, 13 of the defaults' 72 blind runs changed outcome
  too: on stock MuJoCo one
  closed loop flips with any change of its first ticks, so a row moves by a few runs
  from one such change to the next.
"""


def _git_revision() -> str:
    """Short commit hash of the working tree ("unknown" outside git)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=5, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def _figures(results: Sequence[Result], cfg: SceneConfig, out: Path) -> list[str]:
    """Write the PNGs into ``out``; return their file names."""
    names: list[str] = []

    def keep(p: Path | None) -> None:
        if p is not None:
            names.append(p.name)

    keep(plots.plot_squeeze_headline(results, out / "headline_squeeze.png"))
    keep(plots.plot_rho_chi(results, out / "rho_chi.png"))
    by = {(r.case.plant, r.case.goal, r.case.method): r for r in results if r.log is not None}
    for plant, goal, method, name in (
        ("quasistatic", "reach:0.02", "qp", "reach_quasistatic.png"),
        ("mujoco_skin", "reach:0.02", "qp", "reach_mujoco_skin.png"),
        ("mujoco_skin", "squeeze", "naive", "squeeze_naive_mujoco_skin.png"),
    ):
        r = by.get((plant, goal, method))
        if r is not None:
            plot_run(r.log, cfg, out / name, snapshots=3,
                     title=f"{PLANT_LABEL[plant]}, {goal_label(goal)}, "
                           f"{METHOD_LABEL[method]}: {outcome_text(r)}")
            names.append(plots.shrink_png(out / name).name)
    keep(plots.plot_robustness(results, out / "robustness.png",
                               (cfg.grasp.force_min_n, cfg.grasp.force_max_n)))
    return names


#: Robustness matrix (``wamqp.experiments.robustness``): seeds and simulated time limit
#: [s] of the full and the ``--quick`` suite.
# 12 s: a goal either converges — the QP's Lyapunov row guarantees V̇ ≤ −decay V, and a
# soft plant's reach under the robust profile runs at that rate (0.5/s): 2 cm to the
# 3 mm tolerance in 2 ln(20/3)/0.5 ≈ 7.6 s — or stalls, which the measured-progress test
# (3 s window) declares; the limit leaves both (tests/test_robust_profile.py).
MATRIX_SEEDS, MATRIX_DURATION_S = 30, 12.0
QUICK_MATRIX_SEEDS, QUICK_MATRIX_DURATION_S = 2, 2.0


def _progress_bar(total: int, desc: str, enabled: bool) -> tuple[Any, Callable[[Any], None]]:
    """A tqdm bar and the callback that advances it by one run (showing its outcome)."""
    bar = tqdm(total=total, desc=desc, unit="run", file=sys.stderr, disable=not enabled)

    def tick(r: Any) -> None:
        bar.set_postfix_str(f"{r.case.key}: {r.outcome}", refresh=False)
        bar.update(1)

    return bar, tick


def run_robustness_matrix(cfg: SceneConfig, out: Path, *, seeds: int, duration_s: float,
                          workers: int | None = None, config_path: str | None = None,
                          progress: bool = True, command: str = COMMAND,
                          json_path: Path | None = None) -> tuple[list[MatrixResult], str]:
    """Run the matrix, write its envelope plot into ``out`` (and its metrics as JSON
    to ``json_path``); return the results and the markdown section."""
    cases = matrix_cases(seeds, duration_s=duration_s)
    bar, tick = _progress_bar(len(cases), "robustness matrix", progress)
    try:
        results = run_matrix(cases, workers=workers, config_path=config_path, progress=tick)
    finally:
        bar.close()
    if json_path is not None:
        json_path.write_text(json.dumps([matrix_record(r) for r in results], indent=1))
    png = plot_envelope(results, out / "robustness_matrix.png",
                        (cfg.grasp.force_min_n, cfg.grasp.force_max_n))
    section = matrix_markdown(results, cfg, command=command,
                              figure=png.name if png is not None else None,
                              notes=MATRIX_NOTES)
    return results, section


def run_suite(out: Path, results_md: Path | None, quick: bool = False,
              workers: int | None = None, config_path: str | None = None,
              progress: bool = True, matrix_seeds: int | None = None,
              matrix_json: Path | None = None, spatial: bool = False
              ) -> tuple[list[Result], float]:
    """Run the (quick or full) set, the robustness matrix (``matrix_seeds`` seeds;
    None: the set's default, 0: none) and the spatial set (``spatial``,
    :mod:`wamqp.experiments.spatial`, its section last), write figures to ``out`` and
    the markdown page.

    Returns the results of the set (in case order) and the wall time [s].
    """
    t0 = time.perf_counter()
    cfg = load_config(config_path or default_config_path())
    cases = quick_set() if quick else full_set()
    command = COMMAND + (" (quick: --quick)" if quick else "")
    bar, tick = _progress_bar(len(cases), "experiments", progress)
    try:
        results = run_cases(cases, workers=workers, config_path=config_path, progress=tick)
    finally:
        bar.close()
    out.mkdir(parents=True, exist_ok=True)
    figures = _figures(results, cfg, out)
    seeds = (QUICK_MATRIX_SEEDS if quick else MATRIX_SEEDS) if matrix_seeds is None \
        else matrix_seeds
    sections: list[str] = []
    if seeds > 0:
        _, section = run_robustness_matrix(
            cfg, out, seeds=seeds,
            duration_s=QUICK_MATRIX_DURATION_S if quick else MATRIX_DURATION_S,
            workers=workers, config_path=config_path, progress=progress, command=command,
            json_path=matrix_json)
        sections.append(section)
    if spatial:
        from wamqp.experiments.spatial import run_spatial_section

        bar, tick = _progress_bar(len(spatial_cases_for(quick)), "spatial", progress)
        try:
            _, section = run_spatial_section(out, quick=quick, workers=workers,
                                             command=command, progress=tick)
        finally:
            bar.close()
        sections.append(section)
    runtime = time.perf_counter() - t0
    if results_md is not None:
        results_md.parent.mkdir(parents=True, exist_ok=True)
        results_md.write_text(results_markdown(
            results, cfg, command=command, runtime_s=runtime, figures=figures, notes=NOTES,
            quick=quick, revision=_git_revision(), sections=sections))
    return results, runtime


def spatial_cases_for(quick: bool) -> list[Any]:
    """The spatial set :func:`run_suite` runs (for its progress bar)."""
    from wamqp.experiments.spatial import default_plants, spatial_cases

    return spatial_cases(default_plants(), quick=quick)


def result_record(r: Result) -> dict[str, object]:
    """A JSON-able record of one result (no time series)."""
    c = r.case
    rec: dict[str, object] = {"group": c.group, "plant": c.plant, "goal": c.goal,
                              "method": c.method, "variation": c.variation}
    for k, v in vars(r).items():
        if k not in ("case", "log"):
            rec[k] = v
    return rec


def matrix_record(r: MatrixResult) -> dict[str, object]:
    """A JSON-able record of one matrix run (its plant draw, metrics and verdicts)."""
    rec: dict[str, object] = {"goal": r.case.goal, "method": r.case.method,
                              "mode": r.case.mode, "profile": r.case.profile,
                              **dataclasses.asdict(r.case.draw)}
    rec.update({k: v for k, v in result_record(r.result).items()
                if k not in ("group", "plant", "goal", "method", "variation")})
    rec.update(abort_time_s=r.abort_time_s, watched_peak_n=r.watched_peak_n,
               force_ok=r.force_ok, contact_kept=r.contact_kept, goal_ok=r.goal_ok,
               terminal=r.terminal, passed=r.passed)
    return rec


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tools/experiments.py", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="short set (under a minute)")
    p.add_argument("--out", default="docs/figures", help="directory for the PNG figures")
    p.add_argument("--results", default=None,
                   help="markdown page to write (default: <out>/../results.md)")
    p.add_argument("--json", default=None, help="also write the metrics as JSON here")
    p.add_argument("--workers", type=int, default=None, help="processes (default ≤ 2)")
    p.add_argument("--config", default=None, help="scene TOML (default: the default scene)")
    p.add_argument("--matrix-json", default=None,
                   help="also write the robustness matrix's metrics as JSON here")
    p.add_argument("--matrix-seeds", type=int, default=None,
                   help="seeds of the robustness matrix (default 30, quick 2; 0: skip it)")
    p.add_argument("--no-spatial", action="store_true",
                   help="skip the spatial set (wamqp.experiments.spatial)")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    md = Path(args.results) if args.results else out.parent / "results.md"
    results, runtime = run_suite(out, md, quick=args.quick, workers=args.workers,
                                 config_path=args.config, progress=not args.no_progress,
                                 matrix_seeds=args.matrix_seeds,
                                 matrix_json=Path(args.matrix_json) if args.matrix_json else None,
                                 spatial=not args.no_spatial)
    if args.json:
        Path(args.json).write_text(json.dumps([result_record(r) for r in results], indent=1))
    print(f"{len(results)} runs in {runtime:.0f} s; figures in {out}, tables in {md}")
    return 0
