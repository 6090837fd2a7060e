"""Typed schemas of the data sections of ``conf/``: paths, grid, data sources, simulate and
preprocess. The values live in ``conf/`` (``conf/<section>/default.yaml``, ``conf/data/``):
the fields of paths, grid, data, the simulator, simulate and preprocess have no default
(``MISSING``). Each dataclass's ``validate`` names the offending key and value."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, fields, make_dataclass
from typing import Optional

from omegaconf import MISSING

from dynocc.config.checks import require as _require
from dynocc.config.consistency import SEGMENTER_SIZE_MULTIPLE
from dynocc.data.sim.lidar import LidarConfig
from dynocc.data.sim.world import WorldConfig
from dynocc.errors import ConfigError
from dynocc.grids import FREE_SPACE_OPTIONS
from dynocc.registry import available, get


@dataclass
class PathsConfig:
    """Where the stages read and write (``conf/paths/``); other paths interpolate these."""

    output_root: str = MISSING
    data: str = MISSING
    sim: str = MISSING
    grids: str = MISSING
    masks: str = MISSING
    models: str = MISSING
    metrics: str = MISSING
    plots: str = MISSING
    reports: str = MISSING


@dataclass
class GridConfig:
    """The bird's-eye grid around the ego vehicle (vehicle frame, metres)."""

    size_cells: int = MISSING
    resolution_m: float = MISSING
    max_point_height_m: float = MISSING
    ego_footprint_x_m: list[float] = MISSING
    ego_footprint_y_m: list[float] = MISSING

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
        _require(
            self.size_cells % SEGMENTER_SIZE_MULTIPLE == 0,
            "grid.size_cells",
            self.size_cells,
            f"a multiple of {SEGMENTER_SIZE_MULTIPLE} (the segmenter, SalsaNext, halves the "
            "grid four times)",
        )
        half = self.size_cells * self.resolution_m / 2.0
        for name in ("ego_footprint_x_m", "ego_footprint_y_m"):
            low, high = (float(v) for v in getattr(self, name))
            _require(
                -half <= low and high <= half,
                "grid.size_cells",
                self.size_cells,
                f"large enough to hold the ego footprint (grid.{name}={[low, high]} m; the "
                f"grid reaches +-{half:.3g} m at grid.resolution_m={self.resolution_m:.4g})",
            )


@dataclass
class SimConfig:
    """The simulated urban LiDAR world: how many segments, how long, world and sensor."""

    num_segments: int = MISSING
    frames_per_segment: int = MISSING
    # The paper's dynamic thresholds (5 km/h vehicles, 3 km/h others) define the per-point
    # moving flag, so simulated labels mean what box-derived labels mean on real data.
    moving_speed_vehicle_mps: float = MISSING
    moving_speed_other_mps: float = MISSING
    # The simulator's own dataclasses, whose defaults are its Python API's; the schema lists
    # their keys so that validate_config rejects a composition that leaves one of them out.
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


@dataclass
class DataConfig:
    """Where frames come from: ``source`` picks a registered reader
    (:mod:`dynocc.data.sources`), ``root`` its folder, ``sim`` the simulator (the simulate
    stage reads it whatever the source). A source with options reads them from
    ``data.<source>``, whose defaults are in ``conf/data/<source>.yaml`` and whose schema is
    the source's own dataclass: :func:`data_config_type` adds one section per source."""

    source: str = MISSING
    root: str = MISSING
    sim: SimConfig = field(default_factory=SimConfig)

    def validate(self) -> None:
        names = available("source")
        _require(self.source in names, "data.source", self.source, f"one of {names}")
        _require(bool(self.root), "data.root", self.root, "a non-empty path")
        if (
            get("source", self.source).options is not None
            and getattr(self, self.source, None) is None
        ):
            raise ConfigError(
                f"data.{self.source} is missing: data.source={self.source} reads its options "
                f"there (compose with data={self.source}, conf/data/{self.source}.yaml)"
            )


SOURCES_DATA_CONFIG = "SourcesDataConfig"


def data_config_type() -> type[DataConfig]:
    """:class:`DataConfig` plus an optional section ``<name>`` (None unless configured) for
    every registered source that has options, typed by its options dataclass."""
    sections = []
    for name in available("source"):
        options = get("source", name).options
        if options is None:
            continue
        if name in {f.name for f in fields(DataConfig)}:
            raise ConfigError(f"data source {name!r} would hide the key data.{name}")
        sections.append((name, options))
    return _data_config_with(tuple(sections))


@functools.lru_cache(maxsize=8)
def _data_config_with(sections: tuple[tuple[str, type], ...]) -> type[DataConfig]:
    config_type = make_dataclass(
        SOURCES_DATA_CONFIG,
        [(name, Optional[options], None) for name, options in sections],  # noqa: UP045
        bases=(DataConfig,),
    )
    config_type.__module__ = __name__
    return config_type


def __getattr__(name: str):
    """The current :func:`data_config_type` by name, so that a validated configuration
    pickles (its data section's type is found here again)."""
    if name == SOURCES_DATA_CONFIG:
        return data_config_type()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass
class SimulateStageConfig:
    num_workers: int = MISSING
    figure_segment: int = MISSING
    figure_frame: int = MISSING

    def validate(self) -> None:
        _require(self.num_workers >= 1, "simulate.num_workers", self.num_workers, ">= 1")


@dataclass
class PreprocessConfig:
    """The ``preprocess`` stage: ground removal, grids, labels, splits."""

    out_dir: str = MISSING
    num_workers: int = MISSING
    ground_method: str = MISSING
    free_space: str = MISSING
    rgm_offsets: list[int] = MISSING
    rgm_tolerance_cells: int = MISSING
    alpha: float = MISSING
    occupied_mass: float = MISSING
    free_mass: float = MISSING
    dynamic_source: str = MISSING
    dynamic_vehicle_mps: float = MISSING
    dynamic_other_mps: float = MISSING
    box_enlarge_m: float = MISSING
    split_ratios: dict[str, float] = MISSING
    figure_frame: int = MISSING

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
