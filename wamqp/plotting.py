"""Plots of runs (matplotlib, Agg backend: no display needed).

* :func:`plot_run` — a recorded :class:`~wamqp.sim.runlog.RunLog`: the task plane
  (object path, the disc and the arms at a few snapshots) next to the normal
  contact forces against time with the safe window ``[force_min_n, force_max_n]``.
* :func:`draw_arms` — the arms at one configuration, reusable by other plots
  (e.g. the planner's). The link capsules come from Pinocchio forward kinematics
  of the URDF: each collision cylinder is a capsule segment along its local z axis
  (length = the cylinder's), in its parent joint's frame.

Units: metres, radians, newtons, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin
from matplotlib.axes import Axes
from matplotlib.patches import Circle, Polygon

from wamqp.config import SceneConfig
from wamqp.sim.runlog import RunLog


@dataclass(frozen=True)
class Capsule:
    """One link capsule in the task plane: segment ``p0``–``p1`` [m], ``radius_m``."""

    link: str
    p0: np.ndarray
    p1: np.ndarray
    radius_m: float


class ArmKinematics:
    """Pinocchio model + collision geometry of a scene's URDF, for drawing."""

    def __init__(self, cfg: SceneConfig) -> None:
        urdf = str(cfg.urdf_path)
        self.model = pin.buildModelFromUrdf(urdf)
        self.geom = pin.buildGeomFromUrdf(self.model, urdf, pin.GeometryType.COLLISION)
        self.data = self.model.createData()
        self.geom_data = pin.GeometryData(self.geom)
        self.base_points = [
            self.model.jointPlacements[j].translation[:2].copy()
            for j in range(1, self.model.njoints) if self.model.parents[j] == 0
        ]

    def capsules(self, q_rad: np.ndarray) -> list[Capsule]:
        """World capsules at joint configuration ``q_rad`` [rad]."""
        q = np.asarray(q_rad, dtype=float)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.geom_data)
        out = []
        for obj, oMg in zip(self.geom.geometryObjects, self.geom_data.oMg, strict=True):
            shape = obj.geometry
            if not hasattr(shape, "halfLength") or not hasattr(shape, "radius"):
                continue  # only cylinders (capsule segments) are drawn
            h = float(shape.halfLength)
            p0 = oMg.act(np.array([0.0, 0.0, -h]))[:2]
            p1 = oMg.act(np.array([0.0, 0.0, h]))[:2]
            link = self.model.frames[obj.parentFrame].name
            out.append(Capsule(link, p0, p1, float(shape.radius)))
        return out


def _stadium(p0: np.ndarray, p1: np.ndarray, r: float, n: int = 12) -> np.ndarray:
    """Outline of a capsule (segment p0–p1 swept by a disc of radius r)."""
    d = p1 - p0
    a = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 1e-12 else 0.0
    cap1 = [p1 + r * np.array([np.cos(t), np.sin(t)])
            for t in np.linspace(a - np.pi / 2, a + np.pi / 2, n)]
    cap0 = [p0 + r * np.array([np.cos(t), np.sin(t)])
            for t in np.linspace(a + np.pi / 2, a + 3 * np.pi / 2, n)]
    return np.asarray(cap1 + cap0)


def draw_arms(ax: Axes, cfg: SceneConfig, q_rad: np.ndarray, color: str = "tab:blue",
              alpha: float = 0.6, kinematics: ArmKinematics | None = None,
              label: str | None = None) -> list[Capsule]:
    """Draw every link capsule at ``q_rad`` [rad] on ``ax``; return the capsules.

    Pass ``kinematics`` (an :class:`ArmKinematics`) when drawing many configurations.
    """
    kin = kinematics if kinematics is not None else ArmKinematics(cfg)
    caps = kin.capsules(q_rad)
    for i, c in enumerate(caps):
        ax.add_patch(Polygon(_stadium(c.p0, c.p1, c.radius_m), closed=True, facecolor=color,
                             edgecolor="k", linewidth=0.5, alpha=alpha,
                             label=label if i == 0 else None))
    for b in kin.base_points:
        ax.plot(b[0], b[1], marker="s", color="k", markersize=4)
    return caps


def style_task_plane(ax: Axes, title: str) -> None:
    """Equal-aspect x–y axes in metres with a legend and a light grid."""
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="lower left", fontsize=7)
    ax.grid(alpha=0.3)


def draw_obstacles(ax: Axes, obstacles: list[dict]) -> None:
    """Obstacles in the wire format (``disc``: ``center_m``, ``radius_m``; ``polygon``)."""
    for ob in obstacles:
        if ob.get("shape") == "disc":
            ax.add_patch(Circle(tuple(ob["center_m"]), ob["radius_m"], color="0.4", alpha=0.5))
        elif ob.get("shape") == "polygon":
            ax.add_patch(Polygon(np.asarray(ob["vertices_m"]), closed=True, color="0.4",
                                 alpha=0.5))


def plot_run(log: RunLog, cfg: SceneConfig, path: str | Path, title: str | None = None,
             snapshots: int = 4, obstacles: list[dict] | None = None) -> Path:
    """Write a PNG of ``log``: task plane with arm snapshots | normal forces vs time."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arr = log.arrays()
    t, q = arr["t_s"], arr["q_rad"]
    pose, forces = arr["object_pose"], arr["forces_n"]
    fig, (ax_xy, ax_f) = plt.subplots(1, 2, figsize=(13, 5.5),
                                      gridspec_kw={"width_ratios": [1.0, 1.3]})
    kin = ArmKinematics(cfg)
    n = len(t)
    if n:
        idx = sorted({int(np.rint(i)) for i in np.linspace(0, n - 1, max(2, snapshots))})
        cmap = plt.get_cmap("viridis")
        for j, i in enumerate(idx):
            colour = matplotlib.colors.to_hex(cmap(j / max(1, len(idx) - 1)))
            draw_arms(ax_xy, cfg, q[i], color=colour, alpha=0.35 + 0.4 * j / max(1, len(idx) - 1),
                      kinematics=kin, label=f"t = {t[i]:.2f} s")
            if np.all(np.isfinite(pose[i])):
                ax_xy.add_patch(Circle((pose[i, 0], pose[i, 1]), cfg.object.radius_m,
                                       fill=False, edgecolor=colour, linewidth=1.2))
        ok = np.all(np.isfinite(pose), axis=1)
        if ok.any():
            ax_xy.plot(pose[ok, 0], pose[ok, 1], "r-", linewidth=1.5, label="object path")
            ax_xy.plot(pose[ok][-1, 0], pose[ok][-1, 1], "r.", markersize=6)
    draw_obstacles(ax_xy, obstacles if obstacles is not None else list(cfg.obstacles))
    style_task_plane(ax_xy, "task plane")

    ax_f.axhspan(log.force_min_n, log.force_max_n, color="tab:green", alpha=0.08,
                 label="safe window")
    for v in (log.force_min_n, log.force_max_n):
        ax_f.axhline(v, color="tab:green", linestyle="--", linewidth=1)
    if n and forces.size:
        fn = forces[:, :, 0]
        for k, name in enumerate(log.link_names):
            if np.any(fn[:, k] > 0):
                ax_f.plot(t, fn[:, k], label=name, linewidth=1.2)
    ax_f.set_xlabel("t [s]")
    ax_f.set_ylabel("normal force f_n [N]")
    ax_f.set_ylim(bottom=0.0, top=max(log.force_max_n * 1.15, log.max_normal_force_n * 1.1))
    ax_f.set_title("contact normal forces")
    ax_f.legend(loc="upper right", fontsize=8)
    ax_f.grid(alpha=0.3)
    fig.suptitle(title or (f"wamqp run: {log.outcome}" if log.outcome else "wamqp run"))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
