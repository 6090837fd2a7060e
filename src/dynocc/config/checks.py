"""The one check every configuration section uses: a named key with a stated expectation."""

from __future__ import annotations

from typing import Any

from dynocc.errors import ConfigError


def require(condition: bool, key: str, value: Any, expectation: str) -> None:
    """Raise ConfigError ``"<key> must be <expectation>, got <value>"`` unless ``condition``."""
    if not condition:
        raise ConfigError(f"{key} must be {expectation}, got {value!r}")
