"""Figures of the experiments (matplotlib, Agg backend). Units: N, s, m.

- :func:`plot_squeeze_headline`: naive field vs QP controller on the squeeze, side by
  side, normal forces against time with the safe window (one row per plant);
- :func:`plot_rho_chi`: the jamming indicators ρ (redundancy ratio) and χ
  (incompatibility) against time;
- :func:`plot_robustness`: max / min normal force and outcome per variation;
- object paths with arm snapshots reuse :func:`wamqp.plotting.plot_run`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from wamqp.experiments.report import METHOD_LABEL, PLANT_LABEL, outcome_text
from wamqp.experiments.runner import Result
from wamqp.sim.runlog import RunLog

DPI = 90


def _forces(ax: Axes, log: RunLog, title: str) -> None:
    a = log.arrays()
    t, fn = a["t_s"], a["forces_n"][:, :, 0]
    ax.axhspan(log.force_min_n, log.force_max_n, color="tab:green", alpha=0.10,
               label="safe window")
    for v in (log.force_min_n, log.force_max_n):
        ax.axhline(v, color="tab:green", linestyle="--", linewidth=0.8)
    for k, name in enumerate(log.link_names):
        if np.any(fn[:, k] > 0):
            ax.plot(t, fn[:, k], linewidth=1.0, label=name)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("t [s]")
    ax.grid(alpha=0.3)


def plot_squeeze_headline(results: Sequence[Result], path: str | Path,
                          plants: Sequence[str] = ("quasistatic", "mujoco_skin")) -> Path | None:
    """Naive field (left) vs QP controller (right) on the squeeze goal, per plant."""
    by = {(r.case.plant, r.case.method): r for r in results
          if r.case.group == "squeeze" and r.log is not None}
    rows = [p for p in plants if (p, "naive") in by and (p, "qp") in by]
    if not rows:
        return None
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 3.3 * len(rows)), squeeze=False,
                             sharey="row")
    for i, plant in enumerate(rows):
        for j, method in enumerate(("naive", "qp")):
            r = by[(plant, method)]
            _forces(axes[i, j], r.log,
                    f"{PLANT_LABEL[plant]} — {METHOD_LABEL[method]}\nmax "
                    f"{r.max_normal_force_n:.1f} N, {outcome_text(r)}")
        axes[i, 0].set_ylabel("normal force f_n [N]")
        top = max(by[(plant, "naive")].max_normal_force_n, 30.0) * 1.08
        axes[i, 0].set_ylim(0.0, top)
    axes[0, 1].legend(loc="upper right", fontsize=7)
    fig.suptitle("Squeeze goal (arms closing): the naive field crushes, the QP controller "
                 "keeps the forces in the window and stops", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_rho_chi(results: Sequence[Result], path: str | Path,
                 plants: Sequence[str] = ("quasistatic", "mujoco_skin")) -> Path | None:
    """ρ and χ against time: squeeze (naive, QP) and the 2 cm reach (QP), per plant."""
    picks = [("squeeze", "squeeze", "naive"), ("squeeze", "squeeze", "qp"),
             ("reach", "reach:0.02", "qp")]
    by = {(r.case.plant, r.case.goal, r.case.method): r for r in results if r.log is not None}
    rows = [p for p in plants if any((p, g, m) in by for _, g, m in picks)]
    if not rows:
        return None
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 2.8 * len(rows)), squeeze=False,
                             sharex=True)
    for i, plant in enumerate(rows):
        for _, goal, method in picks:
            r = by.get((plant, goal, method))
            if r is None:
                continue
            a = r.log.arrays()
            label = f"{goal.split(':')[0]}, {METHOD_LABEL[method]}"
            axes[i, 0].plot(a["t_s"], np.asarray(r.log.rho), linewidth=1.0, label=label)
            axes[i, 1].plot(a["t_s"], np.asarray(r.log.chi), linewidth=1.0, label=label)
        axes[i, 0].set_ylabel(f"{PLANT_LABEL[plant]}\nρ (redundancy)", fontsize=8)
        axes[i, 1].set_ylabel("χ (incompatibility)", fontsize=8)
        for ax in axes[i]:
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 1].legend(loc="lower right", fontsize=7)
    fig.suptitle("Jamming indicators: ρ of the field's nominal velocity, χ of the command",
                 fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_robustness(results: Sequence[Result], path: str | Path,
                    force_window: tuple[float, float]) -> Path | None:
    """Range of the normal forces [N] per variation, one panel per goal, one bar per
    plant; the label is the outcome, red when a force left the window."""
    from wamqp.experiments.cases import VARIATIONS, goal_label

    rs = [r for r in results if r.case.group == "robustness"]
    if not rs:
        return None
    goals = list(dict.fromkeys(r.case.goal for r in rs))
    plants = list(dict.fromkeys(r.case.plant for r in rs))
    variations = [v for v in VARIATIONS if any(r.case.variation == v for r in rs)]
    by = {(r.case.goal, r.case.plant, r.case.variation): r for r in rs}
    colours = ["tab:blue", "tab:purple", "tab:brown"]
    fig, axes = plt.subplots(1, len(goals), figsize=(5.2 * len(goals), 0.42 * len(variations)
                                                       + 1.3), squeeze=False, sharey=True)
    top = max(force_window[1] * 1.55, max(r.max_normal_force_n for r in rs) * 1.35)
    for ax, goal in zip(axes[0], goals, strict=True):
        ax.axvspan(*force_window, color="tab:green", alpha=0.10)
        for i, v in enumerate(variations):
            for j, plant in enumerate(plants):
                r = by.get((goal, plant, v))
                if r is None:
                    continue
                y = i + (j - (len(plants) - 1) / 2) * 0.3
                ax.plot([r.min_normal_force_n, r.max_normal_force_n], [y, y], "-",
                        color=colours[j % len(colours)], linewidth=3,
                        label=PLANT_LABEL[plant] if i == 0 else None)
                ok = r.in_window_fraction == 1.0
                ax.text(max(r.max_normal_force_n, force_window[1]) + 0.4, y,
                        outcome_text(r).replace("_", " "), va="center", fontsize=6,
                        color="k" if ok else "tab:red")
        ax.set_title(goal_label(goal), fontsize=9)
        ax.set_xlim(0.0, top)
        ax.set_xlabel("normal force range over the run [N]")
        ax.grid(alpha=0.3, axis="x")
    axes[0, 0].set_yticks(range(len(variations)), [VARIATIONS[v][1] for v in variations],
                          fontsize=7)
    axes[0, 0].invert_yaxis()
    fig.suptitle("Robustness of the QP controller (window shaded; red: a force left it)",
                 fontsize=10)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.93))
    fig.legend(loc="upper right", fontsize=7, ncols=len(plants), frameon=False)
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return shrink_png(path)


def shrink_png(path: str | Path, colors: int = 64) -> Path:
    """Re-save a PNG with a ``colors``-entry palette (line plots: ~3× smaller)."""
    from PIL import Image

    path = Path(path)
    with Image.open(path) as im:
        small = im.convert("RGB").quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    small.save(path, optimize=True)
    return path
