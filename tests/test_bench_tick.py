"""The tick benchmark runs and reports finite numbers (no timing assertions)."""

from __future__ import annotations

import json
import math

import pytest

from wamqp.benchmarks import tick

STAT_KEYS = {"median", "p99", "mean", "max", "n"}


def _finite_stats(s: dict) -> None:
    assert set(s) >= STAT_KEYS
    for key in ("median", "p99", "mean", "max"):
        assert math.isfinite(s[key]) and s[key] > 0.0, key


def _check_report(r: dict, backend: str, ticks: int) -> None:
    assert r["benchmark"] == "tick" and r["backend"] == backend and r["ticks"] == ticks
    for key in ("tick_us", "tick_internal_us", "floor_us", "floor_kinematics_us",
                "floor_solve_us"):
        _finite_stats(r[key])
    assert r["tick_us"]["n"] == ticks
    assert 0 < r["solved_ticks"] <= ticks
    assert math.isfinite(r["ratio_median"]) and r["ratio_median"] > 0.0
    assert math.isfinite(r["ratio_p99"]) and r["ratio_p99"] > 0.0
    assert r["stages_us"], "no per-stage breakdown"
    for s in r["stages_us"].values():
        _finite_stats(s)
    assert isinstance(r["fallback_ticks"], int) and r["fallback_ticks"] >= 0
    assert sum(r["statuses"].values()) == ticks
    # the robot moves: almost every tick solves a QP toward a goal
    assert r["statuses"].get("ok", 0) > ticks // 2
    assert isinstance(r["meets_targets"], bool)


def test_bench_tick_json_numpy(capsys: pytest.CaptureFixture[str]) -> None:
    assert tick.main(["--ticks", "300", "--json", "--no-progress"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, "--json prints exactly one JSON object"
    r = json.loads(out[0])
    _check_report(r, "numpy", 300)
    assert set(r["stages_us"]) == {"python_in", "native_tick", "python_out"}
    assert r["compiled"] is False  # backend numpy: CasADi evaluates the graph


def test_bench_tick_text(capsys: pytest.CaptureFixture[str]) -> None:
    assert tick.main(["--ticks", "20", "--no-stages", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "median" in out and "p99" in out and "ratio tick/floor" in out


def test_bench_tick_rejects_bad_ticks() -> None:
    with pytest.raises(SystemExit):
        tick.main(["--ticks", "0"])


def test_bench_tick_json_casadi(capsys: pytest.CaptureFixture[str]) -> None:
    from wamqp.control.fast_tick import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler: the casadi backend is unavailable")
    assert tick.main(["--ticks", "150", "--backend", "casadi", "--solver", "daqp", "--json",
                      "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    _check_report(r, "casadi", 150)
    assert r["qp_solver"] == "daqp"
    assert r["compiled"] is True
    assert set(r["stages_us"]) == {"python_in", "native_tick", "python_out"}


def test_bench_tick_compare(capsys: pytest.CaptureFixture[str]) -> None:
    from wamqp.control.fast_tick import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler: the casadi backend is unavailable")
    assert tick.main(["--ticks", "60", "--compare", "--no-stages", "--json",
                      "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(r["compare_us"]) == {f"{b}/{s}" for b, s in tick.CONFIGS}
    for s in r["compare_us"].values():
        _finite_stats(s)
        assert s["n"] == 60
