"""The stall clock: how long the controller has had no jamming-free progress.

Each tick the QP reports its Lyapunov slack ``s`` [rad/s], the part of the decrease
``V̇ ≤ −α V`` it could not deliver without leaving the force window. A tick with
``s > stall_slack_rad_s`` adds its duration to the clock; the goal ends
``jam_avoided_no_progress`` once the clock reaches ``stall_time_s``. The clock restarts
only after ``stall_recover_s`` of uninterrupted progress, so isolated ticks of
progress inside a stall (seen on MuJoCo: 13 single ticks in 0.9 s of a blind squeeze)
do not keep a jammed goal alive forever.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class StallClock:
    """Stall time [s] under the slack threshold [rad/s] and the recovery time [s]."""

    slack_threshold_rad_s: float
    stall_time_s: float
    recover_s: float
    stalled_s: float = 0.0
    progress_s: float = 0.0

    def reset(self) -> None:
        self.stalled_s = 0.0
        self.progress_s = 0.0

    def update(self, *, lyapunov_slack_rad_s: float, dt_s: float) -> bool:
        """Account one tick of ``dt_s``; True when the goal has stalled."""
        if lyapunov_slack_rad_s > self.slack_threshold_rad_s:
            self.stalled_s += dt_s
            self.progress_s = 0.0
        else:
            self.progress_s += dt_s
            if self.progress_s >= self.recover_s:
                self.stalled_s = 0.0
        return self.stalled_s >= self.stall_time_s
