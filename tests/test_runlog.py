"""save_runlog / load_runlog round-trip every field of a RunLog."""

from __future__ import annotations

import dataclasses

import numpy as np

from wamqp.sim.runlog import RunLog, load_runlog, save_runlog


def _filled_log() -> RunLog:
    """Three ticks where every per-tick field differs from its default and between ticks."""
    log = RunLog(["a_link1", "b_link2"], 1.5, 22.0)
    rng = np.random.default_rng(3)
    for i, status in enumerate(["tracking", "force_limited", "at_goal"]):
        log.append(0.002 * i, rng.normal(size=6), rng.normal(size=3), rng.normal(size=(2, 2)),
                   rng.normal(size=6), rho=0.1 + i, chi=0.2 + i, lyapunov=3.0 - i,
                   lyapunov_slack=0.01 * (i + 1), status=status)
    log.outcome = "succeeded"
    return log


def test_per_tick_lists_every_field() -> None:
    names = {f.name for f in dataclasses.fields(RunLog)}
    assert names == {"link_names", "force_min_n", "force_max_n", "outcome", *RunLog.PER_TICK}


def test_round_trip_keeps_every_field(tmp_path) -> None:
    log = _filled_log()
    back = load_runlog(save_runlog(log, tmp_path / "sub" / "run.npz"))
    for f in dataclasses.fields(RunLog):
        want, got = getattr(log, f.name), getattr(back, f.name)
        if f.name in RunLog.PER_TICK and f.name != "status":
            assert len(got) == len(want), f.name
            for w, g in zip(want, got, strict=True):
                np.testing.assert_array_equal(g, w, err_msg=f.name)
        else:
            assert got == want, f.name
    assert back.status == ["tracking", "force_limited", "at_goal"]
    assert isinstance(back.status[0], str) and isinstance(back.rho[0], float)


def test_empty_log_round_trips(tmp_path) -> None:
    log = RunLog(["a_link1"], 1.0, 25.0)
    back = load_runlog(save_runlog(log, tmp_path / "empty.npz"))
    assert back.t_s == [] and back.status == [] and back.link_names == ["a_link1"]


def test_spatial_round_trip_keeps_shapes(tmp_path) -> None:
    """A spatial run (7-entry poses, k×3 forces) round-trips and says it is spatial."""
    log = RunLog(["l1", "l2", "l3"], 2.0, 60.0)
    rng = np.random.default_rng(5)
    for i in range(4):
        quat = rng.normal(size=4)
        log.append(0.002 * i, rng.normal(size=14),
                   np.concatenate([rng.normal(size=3), quat / np.linalg.norm(quat)]),
                   rng.normal(size=(3, 3)) + np.array([30.0, 0.0, 0.0]), rng.normal(size=14),
                   status="ok")
    back = load_runlog(save_runlog(log, tmp_path / "spatial.npz"))
    assert back.dimension == 3 and _filled_log().dimension == 2
    arr = back.arrays()
    assert arr["object_pose"].shape == (4, 7) and arr["forces_n"].shape == (4, 3, 3)
    np.testing.assert_array_equal(arr["forces_n"], log.arrays()["forces_n"])
    assert back.max_normal_force_n == float(np.max(arr["forces_n"][:, :, 0]))
