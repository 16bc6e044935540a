"""The wheel carries every subpackage and the shipped data (default scene, URDF, scenes).

The data lives once, in ``config/``; pyproject.toml maps it into the wheel as
``wamqp/data``. Building the wheel (no dependencies, no build isolation, from a copy
of the sources so the checkout stays clean) is the check that the mapping holds.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory: pytest.TempPathFactory) -> set[str]:
    src = tmp_path_factory.mktemp("src")
    for name in ("wamqp", "config"):
        shutil.copytree(ROOT / name, src / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    out = tmp_path_factory.mktemp("dist")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
         "--quiet", "--wheel-dir", str(out), str(src)],
        capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (wheel,) = out.glob("wamqp-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        return set(zf.namelist())


def test_wheel_ships_default_scene_urdf_and_scenes(wheel_names: set[str]) -> None:
    for name in ("default.toml", "default.urdf"):
        assert f"wamqp/data/{name}" in wheel_names
    scenes = {p.name for p in (ROOT / "config" / "scenes").glob("*.toml")}
    assert scenes and all(f"wamqp/data/scenes/{s}" in wheel_names for s in scenes)
    zenoh = {p.name for p in (ROOT / "config" / "zenoh").glob("*.json5")}
    assert all(f"wamqp/data/zenoh/{z}" in wheel_names for z in zenoh)


def test_wheel_ships_the_c_compiled_where_it_runs(wheel_names: set[str]) -> None:
    """entry.c and daqp_arena.c are compiled where the controller runs: without them
    every tick loads its state in Python and DAQP allocates with malloc."""
    assert "wamqp/control/entry.c" in wheel_names
    assert "wamqp/control/daqp_arena.c" in wheel_names


def test_wheel_has_every_subpackage(wheel_names: set[str]) -> None:
    modules = {str(p.relative_to(ROOT)) for p in (ROOT / "wamqp").rglob("*.py")
               if "__pycache__" not in p.parts}
    missing = sorted(m for m in modules if m not in wheel_names)
    assert not missing, f"add their packages to [tool.setuptools] packages: {missing}"


def test_installed_layout_finds_the_data(tmp_path: Path) -> None:
    """A wheel's layout (``wamqp/data`` beside config.py, no ``config/`` above) resolves."""
    from wamqp import config

    pkg = tmp_path / "site" / "wamqp"
    shutil.copytree(ROOT / "config", pkg / "data")
    fake = pkg / "config.py"
    fake.write_text("")
    original = config.__file__
    try:
        config.__file__ = str(fake)
        assert config.default_config_path() == (pkg / "data" / "default.toml").resolve()
        cfg = config.load_config(config.default_config_path())
        assert cfg.urdf_path.is_file() and cfg.urdf_path.parent == (pkg / "data").resolve()
    finally:
        config.__file__ = original


def test_source_tree_reads_config_dir() -> None:
    from wamqp.config import data_dir, default_config_path

    assert data_dir() == (ROOT / "config").resolve()
    assert default_config_path().is_file()


def test_extras_cover_the_optional_imports() -> None:
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = meta["optional-dependencies"]
    for dist in ("mujoco", "ompl"):
        assert not any(d.startswith(dist) for d in meta["dependencies"]), dist
        assert any(d.startswith(dist) for d in extras[dist]), dist
    assert extras["all"] == ["wamqp[mujoco,ompl,bench]"]


def test_cli_names_the_extra_when_mujoco_is_missing(monkeypatch, capsys) -> None:
    from wamqp import cli

    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco → ModuleNotFoundError
    for mod in ("wamqp.service.mujoco_bridge", "wamqp.sim.mujoco_plant"):
        monkeypatch.delitem(sys.modules, mod, raising=False)
    assert cli.main(["mujoco", "--config", str(ROOT / "config" / "default.toml")]) == 2
    assert "pip install 'wamqp[mujoco]'" in capsys.readouterr().err
