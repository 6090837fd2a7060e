"""Typed schemas for every section of ``conf/`` and one validation entry point.

DVC composes ``conf/`` into ``params.yaml`` outside this code, so Hydra cannot enforce the
schema at composition time; every stage therefore calls :func:`validate_config` first. It
rejects unknown keys and wrongly typed values (OmegaConf structured merge) and out-of-range
values (each dataclass's ``validate``), always naming the offending key and value.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from dynocc.data.sim.lidar import LidarConfig
from dynocc.data.sim.world import WorldConfig
from dynocc.errors import ConfigError
from dynocc.grids import (
    DYNAMIC_OTHER_MPS,
    DYNAMIC_VEHICLE_MPS,
    EGO_FOOTPRINT_X_M,
    EGO_FOOTPRINT_Y_M,
)
from dynocc.metrics.baselines import BASELINE_KINDS
from dynocc.store.masks import MASK_SOURCES


def _require(condition: bool, key: str, value: Any, expectation: str) -> None:
    if not condition:
        raise ConfigError(f"{key} must be {expectation}, got {value!r}")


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
    root: str = "${paths.data}/sim"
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


@dataclass
class TrainerConfig:
    """Lightning ``Trainer`` settings shared by every training stage (``trainer=ddp`` for DDP)."""

    accelerator: str = "cpu"
    devices: int = 1
    num_nodes: int = 1
    strategy: str = "auto"
    precision: str = "32-true"
    deterministic: bool = True
    num_threads: int = 2
    log_every_n_steps: int = 10

    def validate(self) -> None:
        _require(self.devices >= 1, "trainer.devices", self.devices, ">= 1")
        _require(self.num_nodes >= 1, "trainer.num_nodes", self.num_nodes, ">= 1")
        _require(self.num_threads >= 1, "trainer.num_threads", self.num_threads, ">= 1")


@dataclass
class SegmenterConfig:
    """SalsaNext on SGM + RGM (``train_segmenter``), its threshold baseline and outputs."""

    store_dir: str = "${paths.grids}"
    rgm_offsets: list[int] = field(default_factory=lambda: [5])
    width: float = 0.25
    dropout: float = 0.2
    batch_size: int = 8
    max_epochs: int = 12
    lr: float = 0.01
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_epochs: float = 1.0
    decay_per_epoch: float = 0.99
    augment: bool = True
    max_frames_per_split: int | None = 200
    threshold_dilation: int = 0
    class_weight_power: float = 0.0
    calibrate_threshold: bool = False
    checkpoint_dir: str = "${paths.models}/segmenter"
    metrics_path: str = "${paths.metrics}/segmenter.json"
    variant: str = "main"
    ablation_group: str = ""
    resume: bool = False

    def validate(self) -> None:
        offsets = list(self.rgm_offsets)
        _require(all(k >= 1 for k in offsets), "segmenter.rgm_offsets", offsets, "offsets >= 1")
        _require(0 < self.width <= 4, "segmenter.width", self.width, "in (0, 4]")
        _require(0 <= self.dropout < 1, "segmenter.dropout", self.dropout, "in [0, 1)")
        _require(self.batch_size >= 1, "segmenter.batch_size", self.batch_size, ">= 1")
        _require(self.max_epochs >= 1, "segmenter.max_epochs", self.max_epochs, ">= 1")
        _require(self.lr > 0, "segmenter.lr", self.lr, "> 0")
        _require(
            self.threshold_dilation >= 0,
            "segmenter.threshold_dilation",
            self.threshold_dilation,
            ">= 0",
        )


@dataclass
class SegmenterAblationConfig:
    """The equal, smaller budget every RGM-offset ablation variant trains under."""

    max_epochs: int = 3
    max_frames_per_split: int | None = 100

    def validate(self) -> None:
        _require(self.max_epochs >= 1, "segmenter_ablation.max_epochs", self.max_epochs, ">= 1")


@dataclass
class MasksConfig:
    """``generate_masks``: predicted dynamic masks for every frame of every split."""

    out_dir: str = "${paths.masks}"
    checkpoint: str = "${paths.models}/segmenter/best.ckpt"
    batch_size: int = 16

    def validate(self) -> None:
        _require(self.batch_size >= 1, "masks.batch_size", self.batch_size, ">= 1")


@dataclass
class PredictorModeConfig:
    """The budget and learning rate of one training mode of the predictors."""

    max_epochs: int = 1
    lr: float = 1e-4


def predictor_families() -> list[str]:
    """The registered predictor families (``dynocc.lit.forecasters``; imported on first use)."""
    from dynocc.registry import available

    return available("forecaster")


# The CPU demo's network sizes (``predictor.networks``); the paper's are in
# ``conf/experiment/paper.yaml``.
DEMO_PREDICTOR_NETWORKS = {
    "double_prong": {"static_stack": [2, 16, 32], "dynamic_stack": [2, 16]},
    "prednet": {"stack_sizes": [2, 16, 32]},
    "predrnnpp": {"num_hidden": [16, 16], "filter_size": 5, "patch_size": 4},
    "mim": {"num_hidden": [16, 16, 16], "filter_size": 5, "patch_size": 4},
}


@dataclass
class PredictorEntryConfig:
    """One trained predictor of the pipeline (an entry of ``predictors``)."""

    model: str = "double_prong"
    mask_source: str = "none"

    def validate_entry(self, name: str) -> None:
        families = predictor_families()
        _require(
            self.model in families, f"predictors.{name}.model", self.model, f"one of {families}"
        )
        _require(
            self.mask_source in MASK_SOURCES,
            f"predictors.{name}.mask_source",
            self.mask_source,
            f"one of {list(MASK_SOURCES)}",
        )


DEFAULT_PREDICTORS = {
    "double_prong_predicted": {"model": "double_prong", "mask_source": "predicted"},
    "double_prong_gt": {"model": "double_prong", "mask_source": "gt"},
    "double_prong_none": {"model": "double_prong", "mask_source": "none"},
    "prednet": {"model": "prednet", "mask_source": "none"},
    "predrnnpp": {"model": "predrnnpp", "mask_source": "none"},
    "mim": {"model": "mim", "mask_source": "none"},
}


@dataclass
class PathsConfig:
    """Where the stages read and write (``conf/paths/``); other paths interpolate these."""

    data: str = "data"
    grids: str = "${paths.data}/grids"
    masks: str = "${paths.data}/masks"
    models: str = "models"
    metrics: str = "metrics"
    reports: str = "reports"


@dataclass
class PredictorConfig:
    """``train_predictor``: one occupancy predictor, trained in mode 1 (t+1) then mode 2
    (recursive), on windows of ``window`` frames of which ``observed`` are given."""

    store_dir: str = "${paths.grids}"
    masks_dir: str = "${paths.masks}"
    model: str = "double_prong"
    mask_source: str = "predicted"
    name: str = "double_prong_predicted"
    checkpoint_root: str = "${paths.models}/predictor"
    metrics_dir: str = "${paths.metrics}/predictor"
    window: int = 20
    observed: int = 5
    batch_size: int = 8
    require_dynamic: bool = True
    train_stride: int = 1
    max_windows: int | None = 200
    max_eval_windows: int | None = 8
    train_crop_cells: int | None = 32
    gradient_clip_val: float = 1.0
    dynamic_weight: float = 10.0
    full_weight: float = 10.0
    ss_start: float = 1.0
    ss_steps: int | None = None
    num_workers: int = 0
    mode1: PredictorModeConfig = field(
        default_factory=lambda: PredictorModeConfig(max_epochs=2, lr=3e-3)
    )
    mode2: PredictorModeConfig = field(
        default_factory=lambda: PredictorModeConfig(max_epochs=1, lr=3e-4)
    )
    networks: dict[str, Any] = field(default_factory=lambda: copy.deepcopy(DEMO_PREDICTOR_NETWORKS))

    def validate(self) -> None:
        families = predictor_families()
        _require(self.model in families, "predictor.model", self.model, f"one of {families}")
        _require(
            self.mask_source in MASK_SOURCES,
            "predictor.mask_source",
            self.mask_source,
            f"one of {list(MASK_SOURCES)}",
        )
        _require(
            bool(self.name) and "/" not in self.name,
            "predictor.name",
            self.name,
            "a non-empty name without '/'",
        )
        _require(self.window >= 2, "predictor.window", self.window, ">= 2")
        _require(
            1 <= self.observed < self.window,
            "predictor.observed",
            self.observed,
            f"in [1, window={self.window})",
        )
        _require(self.batch_size >= 1, "predictor.batch_size", self.batch_size, ">= 1")
        _require(self.train_stride >= 1, "predictor.train_stride", self.train_stride, ">= 1")
        for key in ("max_windows", "max_eval_windows", "train_crop_cells", "ss_steps"):
            value = getattr(self, key)
            _require(value is None or value >= 1, f"predictor.{key}", value, "null or >= 1")
        _require(
            self.gradient_clip_val >= 0,
            "predictor.gradient_clip_val",
            self.gradient_clip_val,
            ">= 0",
        )
        _require(0 <= self.ss_start <= 1, "predictor.ss_start", self.ss_start, "in [0, 1]")
        for mode in ("mode1", "mode2"):
            sub = getattr(self, mode)
            _require(sub.max_epochs >= 0, f"predictor.{mode}.max_epochs", sub.max_epochs, ">= 0")
            _require(sub.lr > 0, f"predictor.{mode}.lr", sub.lr, "> 0")
        _require(
            self.mode1.max_epochs >= 1, "predictor.mode1.max_epochs", self.mode1.max_epochs, ">= 1"
        )
        unknown = sorted(set(self.networks) - set(families))
        _require(not unknown, "predictor.networks", unknown, f"keys among {families}")


@dataclass
class EvaluateConfig:
    """``evaluate``: the trained predictors and trivial baselines on the test windows."""

    models: list[str] = "${oc.dict.keys:predictors}"  # type: ignore[assignment]
    baselines: list[str] = field(
        default_factory=lambda: ["last_frame", "ego_compensated_last_frame"]
    )
    checkpoint_root: str = "${predictor.checkpoint_root}"
    store_dir: str = "${paths.grids}"
    masks_dir: str = "${paths.masks}"
    batch_size: int = 4
    max_test_windows: int | None = None
    latency_repeats: int = 5
    report_path: str = "${paths.reports}/results.md"

    def validate(self) -> None:
        bad = [b for b in self.baselines if b not in BASELINE_KINDS]
        _require(not bad, "evaluate.baselines", bad, f"among {list(BASELINE_KINDS)}")
        _require(
            len(set(self.models)) == len(self.models),
            "evaluate.models",
            list(self.models),
            "unique names",
        )
        _require(self.batch_size >= 1, "evaluate.batch_size", self.batch_size, ">= 1")
        _require(
            self.latency_repeats >= 1, "evaluate.latency_repeats", self.latency_repeats, ">= 1"
        )
        _require(
            self.max_test_windows is None or self.max_test_windows >= 1,
            "evaluate.max_test_windows",
            self.max_test_windows,
            "null or >= 1",
        )


@dataclass
class TrackingConfig:
    """MLflow: ``uri`` null means the checkout's ``sqlite:///<root>/mlflow.db``."""

    enabled: bool = True
    experiment: str = "dynocc"
    uri: str | None = None


@dataclass
class RootConfig:
    seed: int = 0
    paths: PathsConfig = field(default_factory=PathsConfig)
    data: DataConfig = field(default_factory=DataConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    simulate: SimulateStageConfig = field(default_factory=SimulateStageConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    masks: MasksConfig = field(default_factory=MasksConfig)
    segmenter_ablation: SegmenterAblationConfig = field(default_factory=SegmenterAblationConfig)
    predictors: dict[str, PredictorEntryConfig] = field(
        default_factory=lambda: {
            k: PredictorEntryConfig(**v) for k, v in DEFAULT_PREDICTORS.items()
        }
    )
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def validate(self) -> None:
        for name, entry in self.predictors.items():
            _require(bool(name) and "/" not in name, "predictors", name, "names without '/'")
            entry.validate_entry(name)


def _validate_tree(node: Any) -> None:
    if not is_dataclass(node):
        return
    if hasattr(node, "validate"):
        node.validate()
    for f in fields(node):
        _validate_tree(getattr(node, f.name))


def validate_config(cfg: DictConfig | dict) -> DictConfig:
    """Merge ``cfg`` onto the schema; return a typed, read-only config or raise ConfigError."""
    if isinstance(cfg, DictConfig) and "hydra" in cfg:
        cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    try:
        typed = OmegaConf.merge(OmegaConf.structured(RootConfig), cfg)
        _validate_tree(OmegaConf.to_object(typed))
    except OmegaConfBaseException as error:
        key = getattr(error, "full_key", None) or "?"
        message = getattr(error, "msg", None) or str(error)
        message = message.split("\n")[0]
        raise ConfigError(f"invalid config key '{key}': {message}") from None
    OmegaConf.set_readonly(typed, True)
    return typed
