"""A scene config with some keys of one section changed, validated like a file's."""

from __future__ import annotations

from wamqp.config import SceneConfig


def with_keys(cfg: SceneConfig, section: str, **values: object) -> SceneConfig:
    """``cfg`` with ``values`` set in its ``section`` table (e.g. ``"contacts"``); the
    section is re-validated, so a bad value is the same ``ConfigError`` a file gives."""
    part = getattr(cfg, section)
    return cfg.model_copy(update={section: part.model_validate({**part.model_dump(),
                                                                **values})})
