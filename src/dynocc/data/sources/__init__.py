"""Data sources as plug-ins: one entry point from a ``data`` config section to the segments
of a dataset.

Each source is one module of this package, registered as ``("source", name)`` in
:mod:`dynocc.registry` (a :class:`DataSource` subclass), plus its configuration
``conf/data/<name>.yaml``; ``data.source`` picks one and ``data.<name>`` holds its options:

    sim.py            the frame archives the ``simulate`` stage wrote under ``data.root``
    waymo_v2.py       Waymo Open Dataset v2 parquet components (:mod:`dynocc.data.waymo_v2`)
    semantickitti.py  SemanticKITTI-layout sequences (:mod:`dynocc.data.semantickitti`)
    scan_folder.py    a folder of ``.bin`` / ``.pcd`` / ``.ply`` scans, poses from a file or
                      estimated by LiDAR odometry (:mod:`dynocc.data.scans`)

A segment that cannot be opened (a corrupt simulator archive, a broken real-data file)
comes back as an empty segment whose frames raise its error (:class:`ArchiveError`,
:class:`SourceError`), so that a stage reports it and goes on with the others.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from dynocc.data.frame import Segment
from dynocc.data.sources._base import DataSource
from dynocc.errors import ConfigError, SourceError
from dynocc.registry import available, get


def source_names() -> list[str]:
    """Names of every registered data source, sorted."""
    return available("source")


def source_class(name: str) -> type[DataSource]:
    """The source registered as ``name``; SourceError naming it and the registered ones."""
    try:
        return get("source", name)
    except KeyError:
        known = ", ".join(source_names()) or "none"
        raise SourceError(
            f"data.source {name!r} is not a registered data source (registered: {known})"
        ) from None


def source_options(data_cfg: Any) -> Any:
    """The configured source's options: its :attr:`DataSource.options` dataclass filled
    from ``data.<source>`` and validated, or None for a source without options.

    Raises:
        ConfigError: ``data.<source>`` is missing, has an unknown key or a bad value.
    """
    name = str(data_cfg.source)
    options_type = source_class(name).options
    if options_type is None:
        return None
    section = data_cfg.get(name) if isinstance(data_cfg, (dict, DictConfig)) else None
    if section is None:
        raise ConfigError(
            f"data.{name} is missing: data.source={name} reads its options there "
            f"(compose with data={name}, conf/data/{name}.yaml)"
        )
    try:
        options = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(options_type), section))
    except OmegaConfBaseException as error:
        key = getattr(error, "full_key", None) or "?"
        message = (getattr(error, "msg", None) or str(error)).split("\n")[0]
        raise ConfigError(f"invalid config key 'data.{name}.{key}': {message}") from None
    if hasattr(options, "validate"):
        options.validate()
    return options


def open_segments(data_cfg: Any) -> list[Segment]:
    """The segments of the configured dataset, in a stable order (frames stream lazily):
    the reader registered as ``data_cfg.source`` on ``data_cfg.root`` with its options."""
    source = source_class(str(data_cfg.source))()
    return source.open_segments(Path(data_cfg.root), source_options(data_cfg))


def source_fingerprint(data_cfg: Any) -> str | None:
    """The fingerprint the producer of the configured data recorded (``simulate``'s, in its
    manifest), or None (real data: its files are what they are)."""
    source = source_class(str(data_cfg.source))()
    return source.fingerprint(Path(data_cfg.root), source_options(data_cfg))


def has_dynamic_labels(segment: Segment) -> bool:
    """Whether the segment's frames carry what dynamic ground truth needs (per-point moving
    labels or tracked boxes); False for e.g. an unlabelled SemanticKITTI sequence, whose
    stored dynamic masks are empty and must be replaced by the segmenter's predictions."""
    return bool(getattr(segment.frames, "has_dynamic_labels", True))


# Sources whose segments carry tracked, labelled boxes: the ground-truth motion (flow and
# object ids, :mod:`dynocc.grids.motion`) comes from them.
MOTION_LABEL_SOURCES = ("sim", "waymo_v2")


def has_motion_labels(segment: Segment) -> bool:
    """Whether the segment's frames carry labelled boxes with track ids that the ground-truth
    motion needs: the frames' ``has_motion_labels`` where they say, else whether the segment
    comes from one of :data:`MOTION_LABEL_SOURCES`."""
    return bool(
        getattr(segment.frames, "has_motion_labels", segment.source in MOTION_LABEL_SOURCES)
    )


__all__ = [
    "MOTION_LABEL_SOURCES",
    "ConfigError",
    "DataSource",
    "SourceError",
    "has_dynamic_labels",
    "has_motion_labels",
    "open_segments",
    "source_class",
    "source_fingerprint",
    "source_names",
    "source_options",
]
