"""A recorded closed-loop run: what plots, summaries and experiments consume.

:func:`save_runlog` / :func:`load_runlog` write and read it as one ``.npz`` and
round-trip every field: the per-tick arrays (including ρ, χ, V, the Lyapunov slack
and the tick status), the link names, the force window and the outcome.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np


@dataclass
class RunLog:
    """Per-tick arrays of one run (T ticks, n joints, k candidate contact links).

    Planar and spatial runs share it: ``object_pose`` is ``(x, y, θ)`` [m, m, rad]
    (planar) or ``(x, y, z, qx, qy, qz, qw)`` (spatial), ``forces_n`` per candidate
    link ``(f_n, f_t)`` or ``(f_n, f_t1, f_t2)`` [N] — the *true* (simulator) forces
    when the log comes from a simulator; the normal force is always column 0
    (:attr:`dimension` tells which). ``status`` holds the controller's
    :class:`~wamqp.control.types.TickStatus` value per tick.
    """

    link_names: list[str]
    force_min_n: float
    force_max_n: float
    t_s: list[float] = field(default_factory=list)
    q_rad: list[np.ndarray] = field(default_factory=list)
    object_pose: list[np.ndarray] = field(default_factory=list)
    forces_n: list[np.ndarray] = field(default_factory=list)
    dq_rad_s: list[np.ndarray] = field(default_factory=list)
    rho: list[float] = field(default_factory=list)
    chi: list[float] = field(default_factory=list)
    lyapunov: list[float] = field(default_factory=list)
    lyapunov_slack: list[float] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    outcome: str = ""

    #: per-tick fields, in ``append`` order: the ones :func:`save_runlog` stores as arrays
    PER_TICK = ("t_s", "q_rad", "object_pose", "forces_n", "dq_rad_s", "rho", "chi",
                "lyapunov", "lyapunov_slack", "status")

    def append(
        self,
        t_s: float,
        q_rad: np.ndarray,
        object_pose: np.ndarray,
        forces_n: np.ndarray,
        dq_rad_s: np.ndarray,
        rho: float = 0.0,
        chi: float = 0.0,
        lyapunov: float = 0.0,
        lyapunov_slack: float = 0.0,
        status: str = "",
    ) -> None:
        self.t_s.append(float(t_s))
        self.q_rad.append(np.array(q_rad, dtype=float))
        self.object_pose.append(np.array(object_pose, dtype=float))
        self.forces_n.append(np.array(forces_n, dtype=float))
        self.dq_rad_s.append(np.array(dq_rad_s, dtype=float))
        self.rho.append(float(rho))
        self.chi.append(float(chi))
        self.lyapunov.append(float(lyapunov))
        self.lyapunov_slack.append(float(lyapunov_slack))
        self.status.append(str(status))

    def arrays(self) -> dict[str, np.ndarray]:
        """The log as stacked numpy arrays (``t_s`` (T,), ``q_rad`` (T,n), …)."""
        return {
            "t_s": np.asarray(self.t_s),
            "q_rad": np.asarray(self.q_rad),
            "object_pose": np.asarray(self.object_pose),
            "forces_n": np.asarray(self.forces_n),
            "dq_rad_s": np.asarray(self.dq_rad_s),
            "rho": np.asarray(self.rho),
            "chi": np.asarray(self.chi),
            "lyapunov": np.asarray(self.lyapunov),
            "lyapunov_slack": np.asarray(self.lyapunov_slack),
        }

    #: object pose length → task-space dimension
    POSE_DIMENSION: ClassVar[dict[int, int]] = {3: 2, 7: 3}

    @property
    def dimension(self) -> int:
        """2 (planar) or 3 (spatial), from the pose length; 2 for an empty log."""
        if not self.object_pose:
            return 2
        size = int(np.asarray(self.object_pose[0]).size)
        if size not in self.POSE_DIMENSION:
            raise ValueError(f"object pose of {size} entries is neither planar (3) nor "
                             "spatial (7)")
        return self.POSE_DIMENSION[size]

    @property
    def max_normal_force_n(self) -> float:
        return float(np.max(np.asarray(self.forces_n)[:, :, 0])) if self.forces_n else 0.0

    def initial_contact_forces(self) -> tuple[np.ndarray, np.ndarray]:
        """``(f_n (T, k), in_window (T,))``: the normal forces of the links touching at
        the first tick, and whether every one of them is inside the force window."""
        fn = np.asarray(self.forces_n)[:, :, 0]
        touching = fn[:, fn[0] > 0.0]
        inside = (touching >= self.force_min_n) & (touching <= self.force_max_n)
        return touching, np.all(inside, axis=1)

    @property
    def min_active_normal_force_n(self) -> float:
        """Smallest normal force among links touching at the first tick."""
        if not self.forces_n:
            return 0.0
        f = np.asarray(self.forces_n)[:, :, 0]
        touching = f[0] > 0.0
        return float(f[:, touching].min()) if touching.any() else 0.0


def save_runlog(runlog: RunLog, path: str | Path) -> Path:
    """Write ``runlog`` as a compressed ``.npz``: every per-tick field, names, window, outcome.

    ``status`` is stored as a unicode array (no pickles), so the file loads with
    ``allow_pickle=False``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    per_tick = {name: np.asarray(getattr(runlog, name)) for name in RunLog.PER_TICK}
    per_tick["status"] = np.asarray(runlog.status, dtype=str)
    np.savez_compressed(
        path, **per_tick, link_names=np.asarray(runlog.link_names, dtype=str),
        force_window=np.asarray([runlog.force_min_n, runlog.force_max_n]),
        outcome=np.asarray(runlog.outcome),
    )
    return path


def load_runlog(path: str | Path) -> RunLog:
    """Read a run written by :func:`save_runlog` (the inverse: every field comes back)."""
    with np.load(Path(path), allow_pickle=False) as z:
        fmin, fmax = (float(v) for v in z["force_window"])
        out = RunLog([str(s) for s in z["link_names"]], fmin, fmax)
        out.outcome = str(z["outcome"])
        columns = [z[name] for name in RunLog.PER_TICK]
    for row in zip(*columns, strict=True):
        out.append(*row)
    return out

