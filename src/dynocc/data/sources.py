"""One entry point from a ``data`` config section to the segments of a dataset.

``sim``: the frame archives the ``simulate`` stage wrote under ``data.root``.
Real datasets (Waymo v2, SemanticKITTI layout) plug in here and yield the same records.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dynocc.data import archive
from dynocc.data.frame import Segment


class SourceError(ValueError):
    """A dataset folder is missing or does not look like the configured source."""


def open_segments(data_cfg: Any) -> list[Segment]:
    """The segments of the configured dataset, in a stable order (frames stream lazily)."""
    root = Path(data_cfg.root)
    if data_cfg.source == "sim":
        manifest_path = root / "manifest.json"
        if not manifest_path.exists():
            raise SourceError(f"{manifest_path} does not exist: run the simulate stage first (dvc repro simulate)")
        manifest = json.loads(manifest_path.read_text())
        return [archive.read_segment(root / entry["file"]) for entry in manifest["segments"]]
    raise SourceError(f"data.source {data_cfg.source!r} has no reader")
