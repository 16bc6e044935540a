"""Scene config validation: every bad key is an error that names it."""

from __future__ import annotations

import os
import tomllib

import pytest

from wamqp.config import default_config_path, load_config, parse_config
from wamqp.exceptions import ConfigError


def _base() -> dict:
    return tomllib.loads(default_config_path().read_text())


def _parse(data: dict):
    return parse_config(data, base_dir=default_config_path().parent)


def test_default_config_loads_with_units_and_two_arms() -> None:
    cfg = load_config(default_config_path())
    assert cfg.urdf_path.is_file()
    assert len(cfg.grasp.q_init_rad) == 6
    assert cfg.grasp.force_min_n < cfg.grasp.force_desired_n < cfg.grasp.force_max_n
    assert cfg.dt_s == pytest.approx(1.0 / cfg.controller.rate_hz)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d["controller"].update(gain=1.0), "controller.gain"),
        (lambda d: d.update(bogus_table={}), "bogus_table"),
        (lambda d: d["grasp"].update(q_init_rad=[0.1] * 5), "grasp.q_init_rad"),
        (lambda d: d["object"].update(radius_m=float("nan")), "object.radius_m"),
        (lambda d: d["object"].update(pose_init=[0.0, 0.3]), "object"),
        (lambda d: d["contacts"].update(links=["a_link2", "no_such_link"]), "contacts.links.1"),
        (lambda d: d["robot"].update(velocity_max_rad_s=5.0), "robot.velocity_max_rad_s"),
        (lambda d: d["grasp"].update(force_min_n=30.0), "grasp"),
        (lambda d: d["grasp"].update(q_init_rad=[3.5, 0, 0, 0, 0, 0]), "grasp.q_init_rad"),
        (lambda d: d["robot"].update(urdf="missing.urdf"), "robot.urdf"),
        (lambda d: d["controller"].update(rho_low=0.95), "controller"),
        (lambda d: d["controller"].update(qp_solver="osqp"), "controller.qp_solver"),
        (lambda d: d["controller"].update(backend="gpu"), "controller.backend"),
        (lambda d: d["controller"].update(force_barrier_rate_per_s=-1.0),
         "controller.force_barrier_rate_per_s"),
        (lambda d: d["controller"].update(grasp_lost_time_s=float("inf")),
         "controller.grasp_lost_time_s"),
        (lambda d: d["mujoco"].update(timestep_s=0.0), "mujoco.timestep_s"),
        (lambda d: d["service"].update(state_timeout_s="fast"), "service.state_timeout_s"),
        (lambda d: d["controller"].update(stall_progress_fraction=1.0),
         "controller.stall_progress_fraction"),
        (lambda d: d["controller"].update(stall_progress_window_s=0.0),
         "controller.stall_progress_window_s"),
        (lambda d: d["contacts"].update(identify_tangential="maybe"),
         "contacts.identify_tangential"),
        (lambda d: d["controller"].update(pending_when_rigid=[1]),
         "controller.pending_when_rigid"),
        (lambda d: d.setdefault("service", {}).update(plan_margin_m=-0.001),
         "service.plan_margin_m"),
        (lambda d: d.setdefault("service", {}).update(plan_margin_m=float("nan")),
         "service.plan_margin_m"),
    ],
)
def test_bad_config_names_the_key(mutate, field: str) -> None:
    data = _base()
    mutate(data)
    with pytest.raises(ConfigError) as err:
        _parse(data)
    assert err.value.field is not None
    assert err.value.field.startswith(field), err.value.field


def test_not_toml_and_missing_file(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nname=")
    with pytest.raises(ConfigError, match="TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "nope.toml")


def test_a_spatial_pose_init_is_written_scalar_first_and_held_scalar_last() -> None:
    """One order for every pose a user types (the wire's ``[x, y, z, qw, qx, qy, qz]``),
    Pinocchio's inside: the shipped box sits unrotated, a dump reads back the same."""
    from wamqp.config import data_dir

    path = data_dir() / "spatial" / "baxter_box.toml"
    written = tomllib.loads(path.read_text())["object"]["pose_init"]
    assert written[3] == pytest.approx(1.0)  # qw first in the file
    cfg = load_config(path, check_grasp=False)
    assert cfg.object.pose_init[3:] == pytest.approx([0.0, 0.0, 0.0, 1.0])  # qw last inside
    dumped = cfg.model_dump()  # as the planner's rollout config does it
    assert dumped["object"]["pose_init"] == pytest.approx(written)
    dumped["object"].pop("wrench_ext")
    again = parse_config(dumped, base_dir=dumped.pop("base_dir"), check_grasp=False)
    assert again.object.pose_init == pytest.approx(cfg.object.pose_init)


def test_a_spatial_pose_init_follows_the_wire_quaternion_rule() -> None:
    from wamqp.config import ObjectConfig

    half = 0.5 ** 0.5
    near = ObjectConfig(shape="box", size_m=[0.3, 0.4, 0.3],
                        pose_init=[0.5, 0.0, 0.4, half * 1.0005, 0.0, 0.0, half * 1.0005])
    assert near.pose_init[3:] == pytest.approx([0.0, 0.0, half, half])  # 90° about z
    with pytest.raises(ValueError, match="qw qx qy qz"):
        ObjectConfig(shape="box", size_m=[0.3, 0.4, 0.3], pose_init=[0.5, 0, 0.4, 0.9, 0, 0, 0])


def _write(path, text: str):
    path.write_text(text)
    return path


def test_a_scene_can_extend_another_and_override_keys(tmp_path) -> None:
    base = default_config_path()
    rel = os.path.relpath(base, tmp_path)
    child = _write(tmp_path / "mine.toml", f'extends = "{rel}"\n'
                   "[controller]\ngain_per_s = 2.5\n"
                   "[[obstacles]]\nshape = \"disc\"\ncenter_m = [0.0, 0.9]\nradius_m = 0.05\n")
    cfg, ref = load_config(child), load_config(base)
    assert cfg.controller.gain_per_s == 2.5 and ref.controller.gain_per_s != 2.5
    # the rest of the table and the other tables are the base's
    assert cfg.controller.decay_per_s == ref.controller.decay_per_s
    assert cfg.grasp == ref.grasp and cfg.contacts == ref.contacts
    # the base's relative URDF still names the file next to the base
    assert cfg.urdf_path.resolve() == ref.urdf_path.resolve() and cfg.urdf_path.is_file()
    assert len(cfg.obstacles) == 1 and not ref.obstacles
    # extends chains: a delta over the delta
    grand = _write(tmp_path / "grand.toml",
                   'extends = "mine.toml"\n[controller]\nrate_hz = 250.0\n')
    g = load_config(grand)
    assert (g.controller.gain_per_s, g.controller.rate_hz) == (2.5, 250.0)


@pytest.mark.parametrize(("text", "what"), [
    ('extends = "missing.toml"\n', "no such file"),
    ('extends = 3\n', "path of a scene file"),
    ('extends = "loop.toml"\n', "extends itself"),
])
def test_a_bad_extends_is_an_error_naming_it(tmp_path, text: str, what: str) -> None:
    path = _write(tmp_path / "loop.toml", text)
    with pytest.raises(ConfigError, match=what) as err:
        load_config(path)
    assert err.value.field == "extends"


def test_an_unknown_key_in_a_delta_is_still_named(tmp_path) -> None:
    rel = os.path.relpath(default_config_path(), tmp_path)
    path = _write(tmp_path / "bad.toml", f'extends = "{rel}"\n[controller]\ngain = 1.0\n')
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.field == "controller.gain"
