"""``wamqp grasp`` and the load-time grasp check, on the default scene.

Preloads in these tests: 8 N per contact (the shipped grasp holds 2.5–3.1 N), so
the search has to move the arms, not just confirm the start.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from wamqp.config import default_config_path, load_config, parse_config
from wamqp.exceptions import ConfigError
from wamqp.grasp_cli import main as grasp_main
from wamqp.model.grasp import grasp_matrix
from wamqp.model.grasp_search import find_grasp, grasp_report
from wamqp.model.robot import load_robot

PRELOAD_N = 8.0


def _data() -> dict:
    return tomllib.loads(default_config_path().read_text())


def _parse(data: dict, **kw):
    return parse_config(data, base_dir=default_config_path().parent, **kw)


def test_search_finds_a_balanced_grasp_at_the_preload(cfg, robot) -> None:
    found = find_grasp(cfg, robot, preload_n=PRELOAD_N)
    assert found.links == ["a_link2", "a_link3", "b_link2", "b_link3"]  # link1s cannot reach
    rep = found.report
    assert rep.ok and rep.equilibrium is not None and rep.equilibrium.converged
    fn = rep.forces_n[:, 0]
    touching = fn > 0
    assert sorted(rep.touching) == sorted(found.links)
    np.testing.assert_allclose(fn[touching], PRELOAD_N, rtol=0.05)
    # balanced: |G f + w_ext| at the settled state, recomputed from its geometry
    geo = rep.equilibrium.geometry
    G = grasp_matrix(geo.normal[touching], geo.tangent[touching], geo.lever_m[touching])
    w = G @ rep.forces_n[touching].reshape(-1) + np.asarray(cfg.object.wrench_ext)
    assert np.abs(w).max() < 1e-6
    # the true pose (the equilibrium) is the nominal one
    np.testing.assert_allclose(rep.equilibrium.object_pose, cfg.object.pose_init, atol=1e-6)


def test_cli_writes_a_scene_that_loads_and_keeps_the_rest(tmp_path, capsys) -> None:
    src = tmp_path / "scene.toml"
    (tmp_path / "default.urdf").write_text((default_config_path().parent / "default.urdf")
                                           .read_text())
    src.write_text(default_config_path().read_text())
    out = tmp_path / "new.toml"
    assert grasp_main(["--config", str(src), "--preload-n", str(PRELOAD_N),
                       "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "q_init_rad = [" in printed and "cond(S H S)" in printed
    before, after = tomllib.loads(src.read_text()), tomllib.loads(out.read_text())
    q_new = after["grasp"].pop("q_init_rad")
    before["grasp"].pop("q_init_rad")
    assert before == after  # nothing else changed
    assert out.read_text().startswith("# wamqp default scene")  # comments kept
    new = load_config(out)
    rep = grasp_report(new, load_robot(new), np.asarray(q_new))
    assert rep.ok
    np.testing.assert_allclose(rep.forces_n[rep.forces_n[:, 0] > 0, 0], PRELOAD_N, rtol=0.05)


def test_cli_out_elsewhere_rewrites_the_urdf_path(tmp_path) -> None:
    out = tmp_path / "sub" / "new.toml"
    out.parent.mkdir()
    assert grasp_main(["--config", str(default_config_path()), "--out", str(out)]) == 0
    assert load_config(out).urdf_path.resolve() == \
        (default_config_path().parent / "default.urdf").resolve()


def test_named_link_that_cannot_reach_is_an_error_naming_links(cfg, robot, capsys) -> None:
    with pytest.raises(ConfigError) as err:
        find_grasp(cfg, robot, ["a_link1", "b_link3"], links_field="--links")
    assert err.value.field == "--links" and "a_link1 cannot reach" in str(err.value)
    assert grasp_main(["--links", "a_link1", "b_link3"]) == 1
    assert "a_link1 cannot reach" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"not one of contacts\.links"):
        find_grasp(cfg, robot, ["a_link2", "nope"])
    # a name that is not a candidate link is bad input (2), unlike a search that fails (1)
    assert grasp_main(["--links", "a_link2", "nope"]) == 2
    assert "--links: 'nope' not in contacts.links" in capsys.readouterr().err


def test_equal_preloads_that_cannot_balance_are_reported(cfg, robot) -> None:
    """A tripod a_link2, a_link3, b_link3 balances only with unequal forces."""
    with pytest.raises(ConfigError, match="equal forces cannot balance") as err:
        find_grasp(cfg, robot, ["a_link2", "a_link3", "b_link3"], preload_n=4.0, max_starts=4)
    assert err.value.field == "contacts.links"
    # with a looser tolerance the same search succeeds, balanced
    found = find_grasp(cfg, robot, ["a_link2", "a_link3", "b_link3"], preload_n=4.0,
                       preload_tolerance=0.3, max_starts=4)
    assert found.report.ok and found.report.balance_n < 1e-6


def test_external_torque_and_preload_outside_window_are_errors(cfg, robot) -> None:
    data = _data()
    data["object"]["wrench_ext"] = [0.0, 0.0, 0.1]
    torqued = _parse(data, check_grasp=False)
    with pytest.raises(ConfigError) as err:
        find_grasp(torqued, robot)
    assert err.value.field == "object.wrench_ext"
    with pytest.raises(ConfigError) as err:
        find_grasp(cfg, robot, preload_n=30.0)
    assert err.value.field == "--preload-n"


def test_untouched_disc_fails_at_load_naming_q_init(tmp_path) -> None:
    data = _data()
    data["object"]["pose_init"] = [0.0, 0.9, 0.0]  # far beyond every link
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field == "grasp.q_init_rad"
    assert "0 touching contact(s)" in str(err.value) and "wamqp grasp" in str(err.value)


def test_forces_outside_the_window_fail_at_load() -> None:
    data = _data()  # the shipped grasp presses 2.5–3.1 N
    data["grasp"].update(force_min_n=0.5, force_desired_n=1.5, force_max_n=2.8)
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field == "grasp.q_init_rad"
    assert "outside the force window [0.5, 2.8]" in str(err.value)


def test_one_contact_fails_at_load() -> None:
    data = _data()
    data["contacts"]["links"] = ["a_link3", "b_link1"]  # b_link1 does not reach
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field == "grasp.q_init_rad"
    # a_link3 alone pushes the disc away until it barely touches
    assert "1 touching contact(s) (a_link3), need at least 2" in str(err.value)
    assert "ill-conditioned" in str(err.value)


def test_shipped_scenes_pass_the_check() -> None:
    for path in [default_config_path(), *sorted(
            (default_config_path().parent / "scenes").glob("*.toml"))]:
        if not path.name.endswith(".goal.toml"):
            load_config(path)


def test_cli_bad_input_exits_2_naming_the_option(capsys) -> None:
    assert grasp_main(["--max-starts", "0"]) == 2
    assert "--max-starts" in capsys.readouterr().err
    assert grasp_main(["--preload-n", "40"]) == 2
    assert "--preload-n" in capsys.readouterr().err
