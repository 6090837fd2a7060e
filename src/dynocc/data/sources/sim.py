"""``data.source=sim``: the frame archives the ``simulate`` stage wrote under ``data.root``
(:mod:`dynocc.data.archive`), listed by its ``manifest.json``. The simulator's own settings
are ``data.sim`` (read by the ``simulate`` stage whatever the source)."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from dynocc.data import archive
from dynocc.data.frame import Segment, unreadable_segment
from dynocc.data.sources._base import DataSource
from dynocc.errors import ArchiveError, SourceError
from dynocc.registry import register

log = logging.getLogger(__name__)


@register("source", "sim")
class SimulatorArchives(DataSource):
    """The simulated segments, one archive each, in the manifest's order."""

    options = None

    def open_segments(self, root: Path, options: Any) -> list[Segment]:
        manifest_path = root / "manifest.json"
        if not manifest_path.exists():
            raise SourceError(
                f"{manifest_path} does not exist: run the simulate stage first (dvc repro simulate)"
            )
        manifest = json.loads(manifest_path.read_text())
        return [_open_archive(root / entry["file"], entry) for entry in manifest["segments"]]

    def fingerprint(self, root: Path, options: Any) -> str | None:
        """The ``simulate`` stage's fingerprint from its manifest (None when unreadable)."""
        try:
            return json.loads((root / "manifest.json").read_text()).get("fingerprint")
        except (OSError, ValueError):
            return None


def _open_archive(path: Path, entry: dict) -> Segment:
    """One simulator archive; an unreadable one becomes an :func:`unreadable_segment` (its
    error raised when it is iterated), so the stage skips and lists it."""
    try:
        return archive.read_segment(path)
    except ArchiveError as error:
        log.error("sim: archive %s cannot be read: %s", path, error)
        return unreadable_segment(entry.get("name", path.stem), "sim", error)
