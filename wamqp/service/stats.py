"""Controller tick time statistics for ``…/status`` (``tick``: count, mean, p99, max,
overruns), without Zenoh.

A tick is one ``controller.step`` [s]; an overrun is a tick longer than the control
period ``1 / controller.rate_hz``. The p99 is taken over a ring of the last
:data:`RING` ticks.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from wamqp.service import protocol as wire

#: Ticks the p99 is taken over.
RING = 10000
#: The p99 (a percentile over :data:`RING` values, ≈ 0.3 ms) is recomputed at most
#: this often [s] once :data:`WARMUP_TICKS` ticks were seen, so that status messages
#: stay cheap.
P99_REFRESH_S = 1.0
WARMUP_TICKS = 100


class TickStatistics:
    """Running statistics of tick durations; ``clock`` is monotonic [s]."""

    def __init__(self, *, period_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = period_s
        self._clock = clock
        self._times = np.zeros(RING)
        self._p99: tuple[float, float] = (-float("inf"), 0.0)  # (computed at, value)
        self.count = 0
        self._sum = 0.0
        self.max_s = 0.0
        self.overruns = 0

    def record(self, dt_s: float) -> None:
        """One tick took ``dt_s`` [s]."""
        self._times[self.count % RING] = dt_s
        self.count += 1
        self._sum += dt_s
        self.max_s = max(self.max_s, dt_s)
        if dt_s > self.period_s:
            self.overruns += 1

    def snapshot(self) -> wire.TickStats:
        now = self._clock()
        if now - self._p99[0] > P99_REFRESH_S or self.count < WARMUP_TICKS:
            n = min(self.count, RING)
            self._p99 = (now, float(np.percentile(self._times[:n], 99)) if n else 0.0)
        return wire.TickStats(
            count=self.count, mean_s=self._sum / self.count if self.count else 0.0,
            p99_s=self._p99[1], max_s=self.max_s, overruns=self.overruns,
        )
