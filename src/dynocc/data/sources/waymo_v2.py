"""``data.source=waymo_v2``: Waymo Open Dataset v2 perception parquet components under
``data.root`` (:mod:`dynocc.data.waymo_v2`); options ``data.waymo_v2``, whose defaults are in
``conf/data/waymo_v2.yaml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import MISSING

from dynocc.data.frame import Segment
from dynocc.data.sources._base import DataSource, require
from dynocc.registry import register

# The laser names of dynocc.data.waymo_v2.schema.LASER_NAMES, here so that validating the
# configuration does not import the reader (and pyarrow).
LASERS = ("TOP", "FRONT", "SIDE_LEFT", "SIDE_RIGHT", "REAR")


@dataclass
class WaymoV2Options:
    """``data.waymo_v2``: which lasers, first or both returns, a subset of segments."""

    lidars: list[str] = MISSING
    returns: int = MISSING
    segments: list[str] = MISSING

    def validate(self) -> None:
        lidars = list(self.lidars)
        require(
            len(lidars) > 0 and all(name in LASERS for name in lidars),
            "data.waymo_v2.lidars",
            lidars,
            f"a non-empty list of {list(LASERS)}",
        )
        require(
            self.returns in (1, 2),
            "data.waymo_v2.returns",
            self.returns,
            "1 (first return) or 2 (both)",
        )


@register("source", "waymo_v2")
class WaymoV2Source(DataSource):
    """The segments (``key.segment_context_name``) of a Waymo v2 folder, in name order."""

    options = WaymoV2Options

    def open_segments(self, root: Path, options: WaymoV2Options) -> list[Segment]:
        from dynocc.data import waymo_v2

        return waymo_v2.open_segments(
            root,
            lidars=list(options.lidars),
            returns=int(options.returns),
            segments=list(options.segments),
        )
