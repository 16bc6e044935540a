"""Session config building: the transport lease a user writes is the lease they get."""

from __future__ import annotations

from pathlib import Path

import pytest

from wamqp.service import zenoh_session as zs


def _lease(opts: zs.SessionOptions) -> object:
    return zs._get_json(zs.build_config(opts), zs.LEASE_KEY)


def _write(tmp_path: Path, text: str) -> str:
    path = tmp_path / "zenoh.json5"
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_no_file_gets_the_short_lease() -> None:
    assert _lease(zs.SessionOptions()) == zs.LEASE_MS


def test_file_without_lease_gets_the_short_lease(tmp_path: Path) -> None:
    cfg = _write(tmp_path, '{ mode: "peer", scouting: { multicast: { enabled: false } } }')
    assert _lease(zs.SessionOptions(config_file=cfg)) == zs.LEASE_MS


@pytest.mark.parametrize("lease_ms", [10000, 3000])
def test_explicit_lease_in_file_is_kept(tmp_path: Path, lease_ms: int) -> None:
    # 10 000 ms is Zenoh's own default: it used to be mistaken for "not set"
    cfg = _write(tmp_path, f"""{{
      // the user's choice, comments and all (JSON5)
      mode: "peer",
      transport: {{ link: {{ tx: {{ lease: {lease_ms}, }} }} }},
    }}""")
    assert zs.file_sets(cfg, zs.LEASE_KEY)
    assert _lease(zs.SessionOptions(config_file=cfg)) == lease_ms


def test_file_sets_walks_nested_keys(tmp_path: Path) -> None:
    cfg = _write(tmp_path, '{ transport: { link: { rx: { buffer_size: 65535 } } } }')
    assert zs.file_sets(cfg, "transport/link/rx/buffer_size")
    assert not zs.file_sets(cfg, zs.LEASE_KEY)
    assert not zs.file_sets(cfg, "transport/link/rx/buffer_size/deeper")
