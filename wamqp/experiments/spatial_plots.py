"""Figures of the spatial experiments: 3-D snapshots of arms and box, force traces.

:func:`plot_snapshots_3d` draws, at a few instants of a run, the arms' kinematic
skeleton (joint origins, parent to child), the candidate links' collision capsules
(cylinders of the URDF radius; a touching one in red) and the box (its edges, from the
logged pose). :func:`plot_force_traces` draws the normal force of every link touching at
t = 0 against the force window, one panel per run. Units: m, N, s.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from wamqp.config import SceneConfig
from wamqp.experiments.plots import shrink_png
from wamqp.model.robot import RobotModel
from wamqp.model.spatial_maps import quaternion_to_rotation
from wamqp.sim.runlog import RunLog


def box_edges(pose: np.ndarray, size_m: Sequence[float]) -> list[np.ndarray]:
    """The 12 edges (2×3 each, world) of a box of full edges ``size_m`` at ``pose``."""
    h = 0.5 * np.asarray(size_m, dtype=float)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    world = (corners * h) @ quaternion_to_rotation(pose[3:]).T + pose[:3]
    return [world[[i, j]] for i in range(8) for j in range(i + 1, 8)
            if np.count_nonzero(corners[i] != corners[j]) == 1]


def _cylinder(ax, a: np.ndarray, b: np.ndarray, r: float, color: str) -> None:
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    th, s = np.meshgrid(np.linspace(0, 2 * np.pi, 16), np.array([0.0, 1.0]))
    pts = (a[None, None, :] + s[..., None] * axis[None, None, :]
           + r * (np.cos(th)[..., None] * x + np.sin(th)[..., None] * y))
    ax.plot_surface(pts[..., 0], pts[..., 1], pts[..., 2], color=color, alpha=0.45,
                    linewidth=0, shade=True)


def _skeleton(ax, robot: RobotModel, q: np.ndarray) -> None:
    model, data = robot.model, robot.model.createData()
    pin.forwardKinematics(model, data, q)
    for j in range(1, model.njoints):
        parent = model.parents[j]
        p0, p1 = data.oMi[parent].translation, data.oMi[j].translation
        ax.plot(*np.column_stack([p0, p1]), color="0.35", linewidth=1.2)


def _save(fig, path: str | Path) -> Path:
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return shrink_png(path)


def plot_snapshots_3d(log: RunLog, cfg: SceneConfig, robot: RobotModel, path: str | Path,
                      *, instants: int = 3, title: str | None = None) -> Path:
    """``instants`` 3-D views of a spatial run (first, evenly spaced, last tick)."""
    arr = log.arrays()
    q, pose, forces = arr["q_rad"], arr["object_pose"], arr["forces_n"]
    ticks = np.unique(np.linspace(0, len(q) - 1, instants).round().astype(int))
    fig = plt.figure(figsize=(4.2 * len(ticks), 4.4))
    start = pose[0, :3]
    for col, i in enumerate(ticks):
        ax = fig.add_subplot(1, len(ticks), col + 1, projection="3d")
        _skeleton(ax, robot, q[i])
        kin = robot.kinematics(q[i])
        for c in range(kin.seg_a_m.shape[0]):
            _cylinder(ax, kin.seg_a_m[c], kin.seg_b_m[c], float(robot.radius_m[c]),
                      "tab:red" if forces[i, c, 0] > 0.0 else "tab:blue")
        for e in box_edges(pose[i], cfg.object.size_m):
            ax.plot(*e.T, color="k", linewidth=1.0)
        ax.plot(*pose[: i + 1, :3].T, color="tab:green", linewidth=1.5)
        ax.set_xlim(start[0] - 0.45, start[0] + 0.45)
        ax.set_ylim(start[1] - 0.45, start[1] + 0.45)
        ax.set_zlim(start[2] - 0.45, start[2] + 0.45)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=22, azim=-150)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(f"t = {arr['t_s'][i]:.2f} s, z − z₀ = "
                     f"{100 * (pose[i, 2] - start[2]):.1f} cm", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_force_traces(runs: Sequence[tuple[str, RunLog]], cfg: SceneConfig,
                      path: str | Path, columns: int = 3) -> Path:
    """The normal forces of the links touching at t = 0, one panel per ``(label, log)``,
    with the force window (grey band) and 2·f_max (dashed)."""
    rows = int(np.ceil(len(runs) / columns))
    fig, axes = plt.subplots(rows, columns, figsize=(4.2 * columns, 2.6 * rows),
                             squeeze=False)
    g = cfg.grasp
    for ax, (label, log) in zip(axes.flat, runs, strict=False):
        arr = log.arrays()
        fn = arr["forces_n"][:, :, 0]
        ax.axhspan(g.force_min_n, g.force_max_n, color="0.9", zorder=0)
        ax.axhline(2 * g.force_max_n, color="tab:red", linestyle="--", linewidth=0.8)
        for c in np.nonzero(fn[0] > 0.0)[0]:
            ax.plot(arr["t_s"], fn[:, c], linewidth=1.0, label=log.link_names[c])
        ax.set_title(f"{label}: {log.outcome}", fontsize=8)
        ax.set_xlabel("t [s]", fontsize=8)
        ax.set_ylabel("f_n [N]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.set_ylim(0.0, max(2.2 * g.force_max_n, 1.05 * float(fn.max())))
    for ax in list(axes.flat)[len(runs):]:
        ax.axis("off")
    if runs:
        axes.flat[0].legend(fontsize=6, loc="upper left")
    return _save(fig, path)
