"""The experiment suite: run the set, write the figures and ``docs/results.md``.

``python tools/experiments.py [--quick] [--out docs/figures] [--results docs/results.md]``
(``make experiments``). Deterministic: every plant and the joint noise are seeded.
"""

from __future__ import annotations

import argparse
import json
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
#: page is rewritten as a whole).
NOTES = """\
## Reading the tables

- *outcome* is how the run ended: `succeeded` (goal within tolerance),
  `jam_avoided_no_progress` (the QP found no jamming-free progress for
  `controller.stall_time_s` and held), `grasp_lost` (the controller's grasp model lost
  rank and it held), `timeout` (simulated time limit; the baselines without QP only end
  at the goal or there).
- *min f_n* is over the links touching at t = 0; *in window* is the share of ticks
  with all of them inside the force window.
- The free direction at the default grasp rolls the disc: 2 cm along it is 15 mm in x
  and −110 mrad. The system is mirror-symmetric, so ± goals give mirrored runs.
"""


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
            runtime_s=runtime, figures=figures, notes=NOTES, quick=quick))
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
