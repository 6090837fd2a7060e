"""One entry point from a ``data`` config section to the segments of a dataset.

``sim``: the frame archives the ``simulate`` stage wrote under ``data.root``.
``waymo_v2``: Waymo Open Dataset v2 parquet components under ``data.root``
(:mod:`dynocc.data.waymo_v2`, options ``data.waymo_v2``).
``semantickitti``: SemanticKITTI-layout sequences under ``data.root/sequences``
(:mod:`dynocc.data.semantickitti`, options ``data.semantickitti``).

A segment that cannot be opened (a corrupt simulator archive, a broken real-data file)
comes back as an empty segment whose frames raise its error (:class:`ArchiveError`,
:class:`SourceError`), so that a stage reports it and goes on with the others.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from dynocc.data import archive
from dynocc.data.frame import Segment, unreadable_segment
from dynocc.errors import ArchiveError, SourceError

log = logging.getLogger(__name__)


def open_segments(data_cfg: Any) -> list[Segment]:
    """The segments of the configured dataset, in a stable order (frames stream lazily)."""
    root = Path(data_cfg.root)
    if data_cfg.source == "sim":
        manifest_path = root / "manifest.json"
        if not manifest_path.exists():
            raise SourceError(
                f"{manifest_path} does not exist: run the simulate stage first (dvc repro simulate)"
            )
        manifest = json.loads(manifest_path.read_text())
        return [_open_archive(root / entry["file"], entry) for entry in manifest["segments"]]
    if data_cfg.source == "waymo_v2":
        from dynocc.data import waymo_v2

        options = data_cfg.waymo_v2
        return waymo_v2.open_segments(
            root,
            lidars=list(options.lidars),
            returns=int(options.returns),
            segments=list(options.segments),
        )
    if data_cfg.source == "semantickitti":
        from dynocc.data import semantickitti

        options = data_cfg.semantickitti
        return semantickitti.open_segments(
            root,
            sequences=[str(s) for s in options.sequences],
            use_labels=bool(options.use_labels),
            sensor_xyz_m=list(options.sensor_xyz_m),
        )
    raise SourceError(f"data.source {data_cfg.source!r} has no reader")


def source_fingerprint(data_cfg: Any) -> str | None:
    """The fingerprint the producer of the configured data recorded (``simulate``'s, in its
    manifest), or None (real data: its files are what they are)."""
    if data_cfg.source != "sim":
        return None
    path = Path(data_cfg.root) / "manifest.json"
    try:
        return json.loads(path.read_text()).get("fingerprint")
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


def has_dynamic_labels(segment: Segment) -> bool:
    """Whether the segment's frames carry what dynamic ground truth needs (per-point moving
    labels or tracked boxes); False for e.g. an unlabelled SemanticKITTI sequence, whose
    stored dynamic masks are empty and must be replaced by the segmenter's predictions."""
    return bool(getattr(segment.frames, "has_dynamic_labels", True))
