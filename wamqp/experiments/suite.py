"""The experiment suite: run the set, write the figures and ``docs/results.md``.

``python tools/experiments.py [--quick] [--out docs/figures] [--results docs/results.md]``
(``make experiments``). Deterministic: every plant and the joint noise are seeded.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from wamqp.config import SceneConfig, default_config_path, load_config
from wamqp.experiments import plots
from wamqp.experiments.cases import full_set, goal_label, quick_set
from wamqp.experiments.report import METHOD_LABEL, PLANT_LABEL, outcome_text, results_markdown
from wamqp.experiments.runner import Result, run_cases
from wamqp.plotting import plot_run

COMMAND = "make experiments"

#: Observations that the tables alone do not say (kept with the generator so that the
#: page is rewritten as a whole). Written from the run of 2026-12-14; rerun and re-read
#: them after a change of the controller or the plants.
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
   window and ends `jam_avoided_no_progress`. On MuJoCo + skins it stalls only after
   ≈ 7.8 s, ending 0.03 rad from the squeeze goal (0.30 rad on the quasi-static
   plant): MuJoCo lets the links slide round the disc, and the controller keeps
   making slow, jamming-free progress while the forces stay in the window.
2. **Stock MuJoCo friction breaks the controller's contact model.** MuJoCo's
   friction has no tangential spring: a sticking contact is tangentially as stiff as
   the servo chain behind it, far stiffer than the model's
   `contacts.tangential_stiffness_n_per_m`. On the first 2 ms tick of the squeeze the
   QP's command saturates the friction of all four contacts (|f_t| = μ f_n, and f_n
   of the links 2 drops from 1.96 to 0.78 N within that tick); the
   controller classifies all four as sliding, for which the disc's rotation is
   indeterminate (every normal passes through its centre), so `G K Gᵀ` is
   rank-deficient and the goal ends `grasp_lost` after one tick. The ±3 cm reaches
   end the same way; the ±1 and ±2 cm reaches succeed but a contact opens. With the
   link skins (the tangential compliance the controller's contact law assumes) the
   MuJoCo results have the same shape as the quasi-static ones.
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
     opens briefly, and the ×5 squeeze ends `grasp_lost` (as in 2);
   - actuator lag of 100 ms takes forces out of the window (the QP's one-tick force
     prediction assumes the command acts at once); 30 ms leaves the quasi-static
     reach hovering at the tolerance edge until the time limit;
   - joint noise of 1 mrad slows the reach (and touches f_min on the quasi-static
     plant); on the MuJoCo squeeze both noise levels let a contact open;
   - without measured forces and/or object pose the quasi-static runs are unchanged
     (the effort-based force estimate and the pose integration suffice); on MuJoCo the
     effort-based estimate (efforts include servo damping and inertia) lets a contact
     open during the reach, and the squeeze runs up to 24.9 N without stalling.
5. **Obstacle scenes**: every direct run violates `d_safe` within 0.25 s (an arm link
   sweeps into the obstacle); the planned runs reach the goal with several mm of
   clearance and forces in the window (planning budget: the scene's
   `budget_iterations`, RRT iterations, so the same plan on any machine). These run on
   the planner's quasi-static model only; the planned waypoints have not been executed on MuJoCo.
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


def run_suite(out: Path, results_md: Path | None, quick: bool = False,
              workers: int | None = None, config_path: str | None = None,
              progress: bool = True) -> tuple[list[Result], float]:
    """Run the (quick or full) set, write figures to ``out`` and the markdown page.

    Returns the results (in case order) and the wall time [s].
    """
    t0 = time.perf_counter()
    cfg = load_config(config_path or default_config_path())
    cases = quick_set() if quick else full_set()
    bar = tqdm(total=len(cases), desc="experiments", unit="run", file=sys.stderr,
               disable=not progress)

    def tick(r: Result) -> None:
        bar.set_postfix_str(f"{r.case.key}: {r.outcome}", refresh=False)
        bar.update(1)

    try:
        results = run_cases(cases, workers=workers, config_path=config_path, progress=tick)
    finally:
        bar.close()
    out.mkdir(parents=True, exist_ok=True)
    figures = _figures(results, cfg, out)
    runtime = time.perf_counter() - t0
    if results_md is not None:
        results_md.parent.mkdir(parents=True, exist_ok=True)
        results_md.write_text(results_markdown(
            results, cfg, command=COMMAND + (" (quick: --quick)" if quick else ""),
            runtime_s=runtime, figures=figures, notes=NOTES, quick=quick,
            revision=_git_revision()))
    return results, runtime


def result_record(r: Result) -> dict[str, object]:
    """A JSON-able record of one result (no time series)."""
    c = r.case
    rec: dict[str, object] = {"group": c.group, "plant": c.plant, "goal": c.goal,
                              "method": c.method, "variation": c.variation}
    for k, v in vars(r).items():
        if k not in ("case", "log"):
            rec[k] = v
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
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = Path(args.out)
    md = Path(args.results) if args.results else out.parent / "results.md"
    results, runtime = run_suite(out, md, quick=args.quick, workers=args.workers,
                                 config_path=args.config, progress=not args.no_progress)
    if args.json:
        Path(args.json).write_text(json.dumps([result_record(r) for r in results], indent=1))
    print(f"{len(results)} runs in {runtime:.0f} s; figures in {out}, tables in {md}")
    return 0
