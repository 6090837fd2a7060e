"""The project's error types, one home for all of them.

Every stage entry (:func:`dynocc.stages.hydra_entry`) maps them to exit statuses:
:class:`ConfigError` -> 2, :class:`FrameError` / :class:`SourceError` / :class:`StoreError` /
:class:`CheckpointError` (bad input data) -> 3, a diverged training run -> 4,
:class:`OutputError` (an output that cannot be written) -> :data:`OUTPUT_EXIT_CODE`,
:class:`TrackingError` (an MLflow tracking server that cannot be reached) -> 6.
Each message names the key, file or field at fault.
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


class OutputError(OSError):
    """An output cannot be written (read-only folder, full disk, a path through a file, a
    folder where a file should be); the message names the path and the cause. The write
    left nothing half-written: the previous file, if any, is still there."""

    def __str__(self) -> str:
        return str(self.strerror)


class TrackingError(RuntimeError):
    """The MLflow tracking server cannot be reached; the message names its URI."""


INPUT_ERRORS = (FrameError, SourceError, StoreError, CheckpointError)
OUTPUT_EXIT_CODE = 5

__all__ = [
    "INPUT_ERRORS",
    "OUTPUT_EXIT_CODE",
    "ArchiveError",
    "CheckpointError",
    "ConfigError",
    "FrameError",
    "OutputError",
    "SourceError",
    "StoreError",
    "TrackingError",
]
