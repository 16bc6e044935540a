"""wamqp.control.stall: the stall clock that ends a goal jam_avoided_no_progress."""

from __future__ import annotations

import math

import pytest

from wamqp.control.stall import StallClock

DT_S = 0.002  # 500 Hz


def _clock(**progress: float) -> StallClock:
    return StallClock(slack_threshold_rad_s=0.01, stall_time_s=1.0, recover_s=0.05,
                      **progress)


def _run(clock: StallClock, slacks: list[float],
         lyapunovs: list[float] | None = None) -> int | None:
    """The tick at which the clock reports a stall, None if it never does (``V``
    falling 1 % a tick unless ``lyapunovs`` is given)."""
    vs = lyapunovs if lyapunovs is not None else [0.99 ** i for i in range(len(slacks))]
    for i, (s, v) in enumerate(zip(slacks, vs, strict=True)):
        if clock.update(lyapunov_slack_rad_s=s, lyapunov=v, dt_s=DT_S):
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


def _measured(**kw: float) -> StallClock:
    return _clock(progress_fraction=0.05, progress_window_s=3.0, **kw)


def test_a_flat_measured_lyapunov_stalls_with_zero_slack() -> None:
    # stock MuJoCo squeeze: the QP promises a decrease (slack 0), the plant absorbs it
    clock = _measured()
    n = 2000
    vs = [0.0055 * (1 + 0.01 * math.sin(0.3 * i)) for i in range(n)]
    tick = _run(clock, [0.0] * n, vs)
    assert tick == pytest.approx(1500, abs=2)  # 3 s at 500 Hz from the first tick
    assert clock.progress_stalled and not clock.slack_stalled
    assert "no measured progress" in clock.reason(lyapunov_slack_rad_s=0.0, lyapunov=vs[-1])


def test_a_transient_rise_shorter_than_the_window_is_not_a_stall() -> None:
    # MuJoCo's 50 mrad turn: V rises for 1.4 s, then falls and the goal succeeds
    rise = [1e-3 * (1 + 0.3 * i / 700) for i in range(700)]
    fall = [rise[-1] * 0.999 ** i for i in range(1500)]
    assert _run(_measured(), [0.0] * 2200, rise + fall) is None


def test_slow_but_steady_progress_is_not_a_stall() -> None:
    # 2 %/s, far below the promise but a real decrease: 5 % falls within 3 s
    vs = [math.exp(-0.02 * DT_S * i) for i in range(5000)]
    assert _run(_measured(), [0.0] * 5000, vs) is None


def test_the_measured_clock_is_off_with_a_zero_fraction_and_reset_forgets_the_best() -> None:
    assert _run(_clock(), [0.0] * 2000, [1.0] * 2000) is None
    clock = _measured()
    _run(clock, [0.0] * 1000, [1.0] * 1000)
    assert clock.since_best_s > 1.9 and clock.best_lyapunov == 1.0
    clock.reset()
    assert (clock.best_lyapunov, clock.since_best_s) == (math.inf, 0.0)
    assert _run(clock, [0.0] * 1000, [5.0] * 1000) is None  # a new goal's V, higher
