"""A recorded closed-loop run: what plots, summaries and experiments consume."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RunLog:
    """Per-tick arrays of one run (T ticks, n joints, k candidate contact links).

    ``forces_n`` are the *true* (simulator) forces when the log comes from a
    simulator, ``(f_n, f_t)`` per candidate link [N]; ``status`` holds the
    controller's :class:`~wamqp.control.types.TickStatus` value per tick.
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

    @property
    def max_normal_force_n(self) -> float:
        return float(np.max(np.asarray(self.forces_n)[:, :, 0])) if self.forces_n else 0.0

    @property
    def min_active_normal_force_n(self) -> float:
        """Smallest normal force among links touching at the first tick."""
        if not self.forces_n:
            return 0.0
        f = np.asarray(self.forces_n)[:, :, 0]
        touching = f[0] > 0.0
        return float(f[:, touching].min()) if touching.any() else 0.0
