"""Typed configuration: schemas for ``conf/`` and their validation (see ``schema.py``)."""

from dynocc.config.schema import RootConfig, validate_config
from dynocc.errors import ConfigError

__all__ = ["ConfigError", "RootConfig", "validate_config"]
