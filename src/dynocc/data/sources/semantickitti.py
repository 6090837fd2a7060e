"""``data.source=semantickitti``: SemanticKITTI-layout sequences under
``data.root/sequences`` (:mod:`dynocc.data.semantickitti`); options ``data.semantickitti``,
whose defaults are in ``conf/data/semantickitti.yaml``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from omegaconf import MISSING

from dynocc.data.frame import Segment
from dynocc.data.sources._base import DataSource, require
from dynocc.registry import register


@dataclass
class SemanticKittiOptions:
    """``data.semantickitti``: which sequences, whether to read labels, the sensor mounting."""

    sequences: list[str] = MISSING
    use_labels: bool = MISSING
    sensor_xyz_m: list[float] = MISSING

    def validate(self) -> None:
        xyz = list(self.sensor_xyz_m)
        require(len(xyz) == 3, "data.semantickitti.sensor_xyz_m", xyz, "three numbers [x, y, z]")


@register("source", "semantickitti")
class SemanticKittiSource(DataSource):
    """The sequences of a SemanticKITTI-layout folder, in name order."""

    options = SemanticKittiOptions

    def open_segments(self, root: Path, options: SemanticKittiOptions) -> list[Segment]:
        from dynocc.data import semantickitti

        return semantickitti.open_segments(
            root,
            sequences=[str(s) for s in options.sequences],
            use_labels=bool(options.use_labels),
            sensor_xyz_m=list(options.sensor_xyz_m),
        )
