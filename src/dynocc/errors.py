"""The project's error types, one home for all of them.

Every stage entry (:func:`dynocc.stages.hydra_entry`) maps them to exit statuses:
:class:`ConfigError` -> 2, :class:`FrameError` / :class:`SourceError` / :class:`StoreError` /
:class:`CheckpointError` (bad input data) -> 3. Each message names the key, file or field at fault.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """The configuration has an unknown key or a bad value; the message names it."""


class FrameError(ValueError):
    """A frame record breaks its contract (wrong shape, non-rigid pose, ...)."""


class ArchiveError(FrameError):
    """A simulator archive file is missing, corrupt or inconsistent."""


class SourceError(ValueError):
    """A dataset folder is missing or does not look like the configured source."""


class StoreError(ValueError):
    """A store file (grids or predicted masks) is missing, corrupt or inconsistent."""


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, refused (it holds more than tensors and plain
    containers) or does not fit the module it describes."""


INPUT_ERRORS = (FrameError, SourceError, StoreError, CheckpointError)

__all__ = [
    "INPUT_ERRORS",
    "ArchiveError",
    "CheckpointError",
    "ConfigError",
    "FrameError",
    "SourceError",
    "StoreError",
]
