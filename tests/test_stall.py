"""wamqp.control.stall: the stall clock that ends a goal jam_avoided_no_progress."""

from __future__ import annotations

import pytest

from wamqp.control.stall import StallClock

DT_S = 0.002  # 500 Hz


def _clock() -> StallClock:
    return StallClock(slack_threshold_rad_s=0.01, stall_time_s=1.0, recover_s=0.05)


def _run(clock: StallClock, slacks: list[float]) -> int | None:
    """The tick at which the clock reports a stall, None if it never does."""
    for i, s in enumerate(slacks):
        if clock.update(lyapunov_slack_rad_s=s, dt_s=DT_S):
            return i
    return None


def test_a_continuous_slack_stalls_after_stall_time() -> None:
    assert _run(_clock(), [0.05] * 600) == pytest.approx(499, abs=1)  # 1.0 s at 500 Hz


def test_isolated_progress_ticks_do_not_restart_the_clock() -> None:
    # the MuJoCo blind squeeze: slack 0.03-0.06 with a single tick of progress now and
    # then (every 70 ticks here); restarting on each would never end the goal
    slacks = [0.0 if i % 70 == 69 else 0.04 for i in range(1000)]
    tick = _run(_clock(), slacks)
    assert tick is not None and tick < 560  # 1 s of slack plus the isolated ticks


def test_sustained_progress_restarts_the_clock() -> None:
    clock = _clock()
    slacks = ([0.05] * 400 + [0.0] * 30) * 3  # 0.8 s stalled, then 60 ms of progress
    assert _run(clock, slacks) is None
    assert clock.stalled_s == 0.0
    clock.reset()
    assert (clock.stalled_s, clock.progress_s) == (0.0, 0.0)
