"""``wamqp run``: the offline closed loop from the command line."""

from __future__ import annotations

import json

from wamqp.offline import main


def test_reach_run_succeeds_and_reports_json(capsys, tmp_path) -> None:
    png = tmp_path / "reach.png"
    code = main(["--scenario", "reach", "--distance-m", "0.02", "--json", "--plot", str(png)])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["outcome"] == "succeeded"
    assert out["max_normal_force_n"] <= out["force_window_n"][1]
    assert png.stat().st_size > 10_000


def test_bad_arguments_are_named(capsys) -> None:
    assert main(["--duration-s", "-1"]) == 2
    assert "--duration-s" in capsys.readouterr().err
    assert main(["--object", "0.5", "0.3", "0.0"]) == 2  # outside the object workspace
    assert "object" in capsys.readouterr().err
