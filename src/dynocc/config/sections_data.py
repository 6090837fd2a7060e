"""Typed schemas of the data sections of ``conf/``: paths, grid, data sources, simulate and
preprocess. Each dataclass's ``validate`` names the offending key and value."""

from __future__ import annotations

from dataclasses import dataclass, field

from dynocc.config.checks import require as _require
from dynocc.data.sim.lidar import LidarConfig
from dynocc.data.sim.world import WorldConfig
from dynocc.errors import ConfigError
from dynocc.grids import (
    DYNAMIC_OTHER_MPS,
    DYNAMIC_VEHICLE_MPS,
    EGO_FOOTPRINT_X_M,
    EGO_FOOTPRINT_Y_M,
    FREE_SPACE_OPTIONS,
)


@dataclass
class PathsConfig:
    """Where the stages read and write (``conf/paths/``); other paths interpolate these."""

    output_root: str = "."
    data: str = "data"
    sim: str = "${paths.data}/sim"
    grids: str = "${paths.data}/grids"
    masks: str = "${paths.data}/masks"
    models: str = "models"
    metrics: str = "metrics"
    plots: str = "plots"
    reports: str = "reports"


@dataclass
class GridConfig:
    """The bird's-eye grid around the ego vehicle (vehicle frame, metres)."""

    size_cells: int = 128
    resolution_m: float = 1.0 / 3.0
    max_point_height_m: float = 3.0
    ego_footprint_x_m: list[float] = field(default_factory=lambda: list(EGO_FOOTPRINT_X_M))
    ego_footprint_y_m: list[float] = field(default_factory=lambda: list(EGO_FOOTPRINT_Y_M))

    def validate(self) -> None:
        _require(self.size_cells > 0, "grid.size_cells", self.size_cells, "> 0")
        _require(self.resolution_m > 0, "grid.resolution_m", self.resolution_m, "> 0")
        for name in ("ego_footprint_x_m", "ego_footprint_y_m"):
            value = list(getattr(self, name))
            _require(
                len(value) == 2 and value[0] < value[1],
                f"grid.{name}",
                value,
                "[min, max] with min < max",
            )


@dataclass
class SimConfig:
    """The simulated urban LiDAR world: how many segments, how long, world and sensor."""

    num_segments: int = 10
    frames_per_segment: int = 60
    # The paper's dynamic thresholds (5 km/h vehicles, 3 km/h others) define the per-point
    # moving flag, so simulated labels mean what box-derived labels mean on real data.
    moving_speed_vehicle_mps: float = "${preprocess.dynamic_vehicle_mps}"  # type: ignore[assignment]
    moving_speed_other_mps: float = "${preprocess.dynamic_other_mps}"  # type: ignore[assignment]
    world: WorldConfig = field(default_factory=WorldConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)

    def validate(self) -> None:
        _require(self.num_segments > 0, "data.sim.num_segments", self.num_segments, "> 0")
        _require(
            self.frames_per_segment > 0,
            "data.sim.frames_per_segment",
            self.frames_per_segment,
            "> 0",
        )
        for name in ("moving_speed_vehicle_mps", "moving_speed_other_mps"):
            _require(getattr(self, name) > 0, f"data.sim.{name}", getattr(self, name), "> 0")
        for prefix, sub in (("data.sim.world", self.world), ("data.sim.lidar", self.lidar)):
            try:
                sub.validate()
            except ValueError as error:
                raise ConfigError(f"{prefix}: {error}") from error


SOURCES = ("sim", "waymo_v2", "semantickitti")
WAYMO_LASERS = ("TOP", "FRONT", "SIDE_LEFT", "SIDE_RIGHT", "REAR")


@dataclass
class WaymoV2Config:
    """Waymo Open Dataset v2 reader (``data.source=waymo_v2``, :mod:`dynocc.data.waymo_v2`)."""

    lidars: list[str] = field(default_factory=lambda: ["TOP"])
    returns: int = 1
    segments: list[str] = field(default_factory=list)

    def validate(self) -> None:
        lidars = list(self.lidars)
        _require(
            len(lidars) > 0 and all(name in WAYMO_LASERS for name in lidars),
            "data.waymo_v2.lidars",
            lidars,
            f"a non-empty list of {list(WAYMO_LASERS)}",
        )
        _require(
            self.returns in (1, 2),
            "data.waymo_v2.returns",
            self.returns,
            "1 (first return) or 2 (both)",
        )


@dataclass
class SemanticKittiConfig:
    """SemanticKITTI-layout reader (``data.source=semantickitti``, :mod:`dynocc.data.semantickitti`)."""

    sequences: list[str] = field(default_factory=list)
    use_labels: bool = True
    sensor_xyz_m: list[float] = field(default_factory=lambda: [0.81, 0.0, 1.73])

    def validate(self) -> None:
        xyz = list(self.sensor_xyz_m)
        _require(len(xyz) == 3, "data.semantickitti.sensor_xyz_m", xyz, "three numbers [x, y, z]")


@dataclass
class DataConfig:
    """Where frames come from: ``source`` picks the reader, ``root`` its folder; each real
    source's options live under its own key (``waymo_v2``, ``semantickitti``)."""

    source: str = "sim"
    root: str = "${paths.sim}"
    sim: SimConfig = field(default_factory=SimConfig)
    waymo_v2: WaymoV2Config = field(default_factory=WaymoV2Config)
    semantickitti: SemanticKittiConfig = field(default_factory=SemanticKittiConfig)

    def validate(self) -> None:
        _require(self.source in SOURCES, "data.source", self.source, f"one of {list(SOURCES)}")
        _require(bool(self.root), "data.root", self.root, "a non-empty path")


@dataclass
class SimulateStageConfig:
    num_workers: int = 2
    figure_segment: int = 0
    figure_frame: int = 10

    def validate(self) -> None:
        _require(self.num_workers >= 1, "simulate.num_workers", self.num_workers, ">= 1")


@dataclass
class PreprocessConfig:
    """The ``preprocess`` stage: ground removal, grids, labels, splits."""

    out_dir: str = "${paths.grids}"
    num_workers: int = 2
    ground_method: str = "mrf"
    free_space: str = "all_returns"
    rgm_offsets: list[int] = field(default_factory=lambda: [1, 2, 5])
    rgm_tolerance_cells: int = 1
    alpha: float = 0.9
    occupied_mass: float = 0.95
    free_mass: float = 0.95
    dynamic_source: str = "auto"
    dynamic_vehicle_mps: float = DYNAMIC_VEHICLE_MPS
    dynamic_other_mps: float = DYNAMIC_OTHER_MPS
    box_enlarge_m: float = 0.4
    split_ratios: dict[str, float] = field(
        default_factory=lambda: {"train": 0.6, "val": 0.1, "test": 0.3}
    )
    figure_frame: int = 30

    def validate(self) -> None:
        _require(self.num_workers >= 1, "preprocess.num_workers", self.num_workers, ">= 1")
        _require(
            self.ground_method in ("mrf", "rings"),
            "preprocess.ground_method",
            self.ground_method,
            "'mrf' or 'rings'",
        )
        _require(
            self.free_space in FREE_SPACE_OPTIONS,
            "preprocess.free_space",
            self.free_space,
            " | ".join(FREE_SPACE_OPTIONS),
        )
        offsets = list(self.rgm_offsets)
        _require(
            len(offsets) > 0 and all(k >= 1 for k in offsets),
            "preprocess.rgm_offsets",
            offsets,
            "a non-empty list of offsets >= 1",
        )
        _require(
            0 <= self.rgm_tolerance_cells <= 3,
            "preprocess.rgm_tolerance_cells",
            self.rgm_tolerance_cells,
            "in [0, 3]",
        )
        _require(0 < self.alpha <= 1, "preprocess.alpha", self.alpha, "in (0, 1]")
        for name in ("occupied_mass", "free_mass"):
            _require(
                0 < getattr(self, name) <= 1, f"preprocess.{name}", getattr(self, name), "in (0, 1]"
            )
        _require(
            self.dynamic_source in ("auto", "moving", "boxes"),
            "preprocess.dynamic_source",
            self.dynamic_source,
            "'auto', 'moving' or 'boxes'",
        )
        for name in ("dynamic_vehicle_mps", "dynamic_other_mps"):
            _require(getattr(self, name) > 0, f"preprocess.{name}", getattr(self, name), "> 0")
        _require(self.box_enlarge_m >= 0, "preprocess.box_enlarge_m", self.box_enlarge_m, ">= 0")
        ratios = dict(self.split_ratios)
        _require(
            set(ratios) == {"train", "val", "test"},
            "preprocess.split_ratios",
            ratios,
            "keys train, val, test",
        )
        _require(
            all(v >= 0 for v in ratios.values()) and sum(ratios.values()) > 0,
            "preprocess.split_ratios",
            ratios,
            "non-negative with a positive sum",
        )
