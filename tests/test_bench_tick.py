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
    assert r["timing"] in tick.TIMINGS
    if r["timing"] == "interleaved":
        # the floor is a shuffled job solving the previous tick's QP: every solved
        # tick's QP but the last is timed; the fixed-order placement on every one
        _finite_stats(r["floor_fixed_order_us"])
        assert r["floor_fixed_order_us"]["n"] == r["solved_ticks"]
        assert r["solved_ticks"] - 1 <= r["floor_us"]["n"] <= r["solved_ticks"]
        assert math.isfinite(r["ratio_median_fixed_order"])
        assert r["block_states"] is None and r["blocks"] == 0
    else:
        # the floor re-solves every recorded QP in its own blocks; no "run last" order
        assert r["floor_us"]["n"] == r["solved_ticks"]
        assert r["floor_fixed_order_us"]["n"] == 0
        assert r["other_solver_solve_us"]["n"] == r["solved_ticks"]
        assert r["blocks"] == math.ceil(ticks / r["block_states"])
        # the timed tick computed what the closed loop's did
        assert r["replay_max_diff_rad_s"] <= tick.REPLAY_TOL_RAD_S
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
    assert r["meets_targets"] == all(r["targets_met"].values())
    assert math.isfinite(r["p99_over_median"]) and r["p99_over_median"] >= 1.0


def test_bench_tick_defaults_to_the_daemon_controller(
        capsys: pytest.CaptureFixture[str]) -> None:
    from wamqp.config import default_config_path, load_config

    cfg = load_config(default_config_path())
    assert tick.main(["--ticks", "120", "--block", "50", "--json", "--no-progress"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, "--json prints exactly one JSON object"
    r = json.loads(out[0])
    _check_report(r, cfg.controller.backend, 120)
    assert r["timing"] == "blocked" and r["blocks"] == 3  # the default: steady state
    assert r["qp_solver"] == cfg.controller.qp_solver
    # every tick kind ran on the same states, each mostly moving
    assert set(r["kinds_us"]) == set(tick.KINDS)
    for kind in tick.KINDS:
        _finite_stats(r["kinds_us"][kind])
        assert r["kinds_us"][kind]["n"] == 120
        assert r["kind_statuses"][kind].get("ok", 0) > 60, kind
    assert r["kind_ratio"]["sensed"] == 1.0
    assert "kind_ratio" in r["targets_met"]
    assert r["pink_us"] == {} and "pink_speedup" not in r["targets_met"]


def test_bench_tick_json_numpy(capsys: pytest.CaptureFixture[str]) -> None:
    assert tick.main(["--ticks", "300", "--backend", "interpreted", "--no-kinds", "--json",
                      "--timing", "interleaved", "--no-progress"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1, "--json prints exactly one JSON object"
    r = json.loads(out[0])
    _check_report(r, "interpreted", 300)
    assert r["timing"] == "interleaved"
    assert set(r["kinds_us"]) == {"sensed"}
    assert "kind_ratio" not in r["targets_met"]  # not measured, so not judged
    assert set(r["stages_us"]) == {"python_in", "native_tick", "python_out"}
    assert r["compiled"] is False  # backend interpreted: CasADi evaluates the graph
    assert r["state_entry"] is False


@pytest.mark.parametrize("timing", tick.TIMINGS)
def test_bench_tick_text(capsys: pytest.CaptureFixture[str], timing: str) -> None:
    assert tick.main(["--ticks", "20", "--no-stages", "--no-progress",
                      "--timing", timing]) == 0
    out = capsys.readouterr().out
    assert "median" in out and "p99" in out and "tick/floor median" in out
    assert f"timing: {timing}" in out  # the report says which mode gave the figures
    assert ("floor, run last" in out) == (timing == "interleaved")


def test_bench_tick_rejects_bad_ticks() -> None:
    with pytest.raises(SystemExit):
        tick.main(["--ticks", "0"])
    with pytest.raises(SystemExit):
        tick.main(["--ticks", "10", "--block", "0"])
    with pytest.raises(SystemExit):
        tick.main(["--ticks", "10", "--timing", "round-robin"])


def test_replaying_the_recorded_loop_gives_its_commands() -> None:
    """The blocked timing's premise: a fresh controller fed the recorded states, with the
    recording's goal switches, in blocks, computes the recorded commands (here bitwise);
    fed them from the other goal it does not, so the check can fail."""
    from wamqp.config import default_config_path, load_config
    from wamqp.control.factory import make_controller

    cfg = load_config(default_config_path())
    plant, goals = tick._new_plant(cfg, 0.005)  # near goals: the loop switches often
    ctrl = make_controller(cfg, plant.robot)
    rec = tick.record_closed_loop(plant, ctrl, goals, 200)
    assert rec.events.count(tick.SWITCH) >= 2, rec.statuses
    assert len(rec.qps) > 100 and max(float(abs(c).max()) for c in rec.commands) > 0.0

    def replayed(first_goal: int) -> tuple[list, list[str]]:
        fresh = make_controller(cfg, plant.robot)
        fresh.set_goal(goals[first_goal])
        commands, statuses = [], []

        def keep(i: int, seconds: float, out) -> None:
            assert seconds > 0.0
            commands.append(out.dq_rad_s.copy())
            statuses.append(out.diagnostics.status.value)

        for a in (0, 70, 140):  # blocks, as the benchmark replays them
            tick.replay(fresh, rec, a, min(a + 70, 200), on_tick=keep)
        return commands, statuses

    assert tick.replay_mismatch(rec, *replayed(0)) <= tick.REPLAY_TOL_RAD_S
    assert tick.replay_mismatch(rec, *replayed(1)) > 1e-6


def test_bench_tick_json_casadi(capsys: pytest.CaptureFixture[str]) -> None:
    from wamqp.control.native import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler: the compiled backend is unavailable")
    assert tick.main(["--ticks", "150", "--backend", "compiled", "--solver", "daqp", "--json",
                      "--no-kinds", "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    _check_report(r, "compiled", 150)
    assert r["qp_solver"] == "daqp"
    assert r["compiled"] is True
    # where the Python headers exist the tick is entered in one native call
    assert r["state_entry"] is _has_python_headers()
    assert set(r["stages_us"]) == {"python_in", "native_tick", "python_out"}


def test_bench_tick_compare(capsys: pytest.CaptureFixture[str]) -> None:
    from wamqp.control.native import find_compiler

    if find_compiler() is None:
        pytest.skip("no C compiler: the compiled backend is unavailable")
    assert tick.main(["--ticks", "60", "--compare", "--no-stages", "--no-kinds", "--json",
                      "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    main = f"{r['backend']}/{r['qp_solver']}"
    assert set(r["compare_us"]) == {f"{b}/{s}" for b, s in tick.CONFIGS} | {main}
    for s in r["compare_us"].values():
        _finite_stats(s)
        assert s["n"] == 60


def test_bench_tick_compare_pink(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("pink", reason="the 'bench' extra (pin-pink) is not installed")
    assert tick.main(["--ticks", "40", "--compare-pink", "--no-kinds", "--json",
                      "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    _finite_stats(r["pink_us"])
    assert r["pink_us"]["n"] == 40
    assert r["pink_speedup"] == pytest.approx(r["pink_us"]["median"] / r["tick_us"]["median"])
    assert "pink_speedup" in r["targets_met"]


def test_bench_tick_on_the_spatial_baxter_scene(capsys: pytest.CaptureFixture[str]) -> None:
    """``--config`` a spatial scene: the 14-joint Baxter on the 3-D statics, every tick
    kind, Pink on the same model (CasADi evaluation: no compile in a unit test)."""
    from wamqp.config import data_dir

    pytest.importorskip("pink", reason="the 'bench' extra (pin-pink) is not installed")
    scene = data_dir() / "spatial" / "baxter_box.toml"
    assert tick.main(["--config", str(scene), "--ticks", "40", "--backend", "interpreted",
                      "--compare-pink", "--json", "--no-progress"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    _check_report(r, "interpreted", 40)
    assert r["scene"]["dimension"] == 3 and r["scene"]["joints"] == 14
    assert r["scene"]["candidates"] >= 8  # issue 11
    _finite_stats(r["pink_us"])
    for kind in tick.KINDS:
        assert r["kind_statuses"][kind].get("ok", 0) > 20, (kind, r["kind_statuses"][kind])


def test_the_pink_target_is_the_scenes() -> None:
    """Issue 9's 10× in the plane, issue 11's 5× for the spatial (Baxter) scene; the
    other targets are the same for both."""
    from wamqp.benchmarks.tick import TARGETS, targets_for

    assert targets_for(2)["pink_speedup"] == 10.0
    assert targets_for(3)["pink_speedup"] == 5.0
    assert {k: v for k, v in targets_for(3).items() if k != "pink_speedup"} == \
        {k: v for k, v in TARGETS.items() if k != "pink_speedup"}


def test_replay_applies_the_recordings_resets() -> None:
    """A reset the loop made (grasp lost) is replayed at the same tick, with the goal
    the loop set then: with one marked in a recording, the replay matches a controller
    reset by hand there, and differs from the recording it no longer follows."""
    from wamqp.config import default_config_path, load_config
    from wamqp.control.factory import make_controller

    cfg = load_config(default_config_path())
    plant, goals = tick._new_plant(cfg, None)
    rec = tick.record_closed_loop(plant, make_controller(cfg, plant.robot), goals, 80)
    assert tick.RESET not in rec.events
    k = 40
    rec.events[k] = tick.RESET  # the loop restarted the grasp after tick k, …
    rec.goal_after[k:] = [1] * (80 - k)  # … toward the other goal
    by_hand = make_controller(cfg, plant.robot)
    by_hand.set_goal(goals[0])
    expected = []
    for i, state in enumerate(rec.states):
        expected.append(by_hand.step(state).dq_rad_s.copy())
        if i == k:
            by_hand.reset()
            by_hand.set_goal(goals[rec.goal_after[i]])
    replayed = make_controller(cfg, plant.robot)
    replayed.set_goal(goals[0])
    got: list = []
    statuses: list[str] = []

    def keep(i: int, seconds: float, out) -> None:
        got.append(out.dq_rad_s.copy())
        statuses.append(out.diagnostics.status.value)

    tick.replay(replayed, rec, 0, 80, on_tick=keep)
    assert max(float(abs(a - b).max()) for a, b in zip(got, expected, strict=True)) == 0.0
    # the reset and its goal changed what follows: the recording is not reproduced
    assert tick.replay_mismatch(rec, got, statuses) > 1e-6


def _has_python_headers() -> bool:
    import sysconfig
    from pathlib import Path

    return (Path(sysconfig.get_paths()["include"]) / "Python.h").exists()
