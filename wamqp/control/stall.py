"""The stall clock: how long the controller has had no jamming-free progress.

Two clocks, either of which ends the goal ``jam_avoided_no_progress``:

* **Promised progress.** Each tick the QP reports its Lyapunov slack ``s`` [rad/s], the
  part of the decrease ``V̇ ≤ −α V`` it could not deliver without leaving the force
  window. A tick with ``s > stall_slack_rad_s`` adds its duration to the clock; the goal
  has stalled once the clock reaches ``stall_time_s``. The clock restarts only after
  ``stall_recover_s`` of uninterrupted progress, so isolated ticks of progress inside a
  stall (seen on MuJoCo: 13 single ticks in 0.9 s of a blind squeeze) do not keep a
  jammed goal alive forever.
* **Measured progress.** The QP's promise is about its model. On a plant stiffer than
  the model (stock MuJoCo's near-rigid sticking) the QP can keep promising a decrease
  that the plant absorbs: the joints churn, the measured ``V`` stays flat and the slack
  stays zero. So the clock also tracks the best ``V`` measured so far: when ``V`` has
  not fallen below ``(1 − stall_progress_fraction)`` of it for
  ``stall_progress_window_s`` [s], the goal has stalled too. The window is long against
  a goal that works (``V`` falls by ``1 − e^{−α·window}`` when the promise holds) and
  longer than the transient rise of ``V`` seen on MuJoCo's 50 mrad turns (up to 2.8 s)
  that then succeed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class StallClock:
    """Promised-progress stall clock (slack threshold [rad/s], stall and recovery times
    [s]) and measured-progress clock (fraction of ``V`` to shed within a window [s]; a
    fraction of 0 turns it off)."""

    slack_threshold_rad_s: float
    stall_time_s: float
    recover_s: float
    progress_fraction: float = 0.0
    progress_window_s: float = math.inf
    stalled_s: float = 0.0
    progress_s: float = 0.0
    best_lyapunov: float = math.inf
    since_best_s: float = 0.0

    def reset(self) -> None:
        self.stalled_s = 0.0
        self.progress_s = 0.0
        self.best_lyapunov = math.inf
        self.since_best_s = 0.0

    def update(self, *, lyapunov_slack_rad_s: float, lyapunov: float, dt_s: float) -> bool:
        """Account one tick of ``dt_s`` with its slack and measured ``V``; True when the
        goal has stalled (:meth:`reason` says which clock)."""
        if lyapunov_slack_rad_s > self.slack_threshold_rad_s:
            self.stalled_s += dt_s
            self.progress_s = 0.0
        else:
            self.progress_s += dt_s
            if self.progress_s >= self.recover_s:
                self.stalled_s = 0.0
        if self.progress_fraction > 0.0:
            if lyapunov < (1.0 - self.progress_fraction) * self.best_lyapunov:
                self.best_lyapunov = lyapunov
                self.since_best_s = 0.0
            else:
                self.since_best_s += dt_s
        return self.slack_stalled or self.progress_stalled

    @property
    def slack_stalled(self) -> bool:
        return self.stalled_s >= self.stall_time_s

    @property
    def progress_stalled(self) -> bool:
        return self.progress_fraction > 0.0 and self.since_best_s >= self.progress_window_s

    def reason(self, *, lyapunov_slack_rad_s: float, lyapunov: float) -> str:
        """Why the goal stalled (for the goal's error message)."""
        if self.slack_stalled:
            return (f"no jamming-free progress for {self.stalled_s:.2f} s "
                    f"(Lyapunov slack {lyapunov_slack_rad_s:.3f} rad/s)")
        return (f"no measured progress for {self.since_best_s:.2f} s: V = {lyapunov:.3g} "
                f"has not fallen {100 * self.progress_fraction:.0f} % below its best "
                f"{self.best_lyapunov:.3g} (the plant does not follow the QP's model)")
