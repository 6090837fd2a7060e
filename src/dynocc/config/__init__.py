"""Typed configuration: schemas for ``conf/`` and their validation (see ``schema.py``)."""

from dynocc.config.schema import ConfigError, RootConfig, validate_config

__all__ = ["ConfigError", "RootConfig", "validate_config"]
