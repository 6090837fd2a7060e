"""Typed schemas of the training and evaluation sections of ``conf/``: trainer, segmenter,
its ablation, masks, the predictors table, predictor, evaluate and tracking. Each dataclass's
``validate`` names the offending key and value."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any

from dynocc.config.checks import require as _require
from dynocc.ego_motion import (
    EGO_MOTION_MODES,
    FOOTPRINT_MODES,
    FUTURE_POSE_SOURCES,
    LOSS_CELLS,
    OUTSIDE_FILLS,
    PREDICTION_ERRORS,
    PREDICTOR_OUTPUTS,
)
from dynocc.metrics.baselines import BASELINE_KINDS
from dynocc.metrics.similarity import MISSING_RULES
from dynocc.store.masks import MASK_SOURCES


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


# Validation metrics (over occupied cells) the segmenter's best checkpoint can be chosen on.
SEGMENTER_SELECTION = ("iou_dynamic", "iou_mean")


@dataclass
class SegmenterConfig:
    """SalsaNext on SGM + RGM (``train_segmenter``), its threshold baseline and outputs."""

    store_dir: str = "${paths.grids}"
    rgm_offsets: list[int] = field(default_factory=lambda: [5])
    width: float = 0.125
    dropout: float = 0.2
    batch_size: int = 8
    max_epochs: int = 10
    lr: float = 0.005
    momentum: float = 0.9
    weight_decay: float = 1e-4
    warmup_epochs: float = 1.0
    decay_per_epoch: float = 0.99
    augment: bool = True
    max_frames_per_split: int | None = 200
    threshold_dilation: int = 0
    class_weight_power: float = 0.0
    calibrate_threshold: bool = False
    select_on: str = "iou_dynamic"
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
        _require(
            self.select_on in SEGMENTER_SELECTION,
            "segmenter.select_on",
            self.select_on,
            f"one of {list(SEGMENTER_SELECTION)}",
        )
        _require(self.lr > 0, "segmenter.lr", self.lr, "> 0")
        _require(
            self.threshold_dilation >= 0,
            "segmenter.threshold_dilation",
            self.threshold_dilation,
            ">= 0",
        )


@dataclass
class SegmenterAblationConfig:
    """The equal, smaller budget every RGM-offset ablation variant trains under, and the
    validation metric that picks each variant's checkpoint (``iou_mean``: a network that
    marks every occupied cell dynamic scores the dynamic class's share as its dynamic IoU,
    which picked that degenerate first epoch for the variants that had not learned)."""

    max_epochs: int = 8
    max_frames_per_split: int | None = 100
    width: float = 0.125
    lr: float = 0.005
    select_on: str = "iou_mean"

    def validate(self) -> None:
        _require(self.max_epochs >= 1, "segmenter_ablation.max_epochs", self.max_epochs, ">= 1")
        _require(self.width > 0, "segmenter_ablation.width", self.width, "> 0")
        _require(self.lr > 0, "segmenter_ablation.lr", self.lr, "> 0")
        _require(
            self.select_on in SEGMENTER_SELECTION,
            "segmenter_ablation.select_on",
            self.select_on,
            f"one of {list(SEGMENTER_SELECTION)}",
        )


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
    ego_motion: str = "implicit"

    def validate_entry(self, name: str) -> None:
        """The mask source; the family is checked against the registry by the stages that
        build models (:func:`dynocc.lit.forecasters.check_families`), which import torch."""
        _require(bool(self.model), f"predictors.{name}.model", self.model, "a family name")
        _require(
            self.mask_source in MASK_SOURCES,
            f"predictors.{name}.mask_source",
            self.mask_source,
            f"one of {list(MASK_SOURCES)}",
        )
        _require(
            self.ego_motion in EGO_MOTION_MODES,
            f"predictors.{name}.ego_motion",
            self.ego_motion,
            f"one of {list(EGO_MOTION_MODES)}",
        )


def _entry(model: str, mask_source: str, ego_motion: str) -> dict[str, str]:
    return {"model": model, "mask_source": mask_source, "ego_motion": ego_motion}


# The demo's table: the paper's implicit setting for the double prong and PredNet, and
# every family with the ego motion compensated (evaluated with constant-velocity and with
# recorded future poses; ``conf/config.yaml`` holds the same).
DEFAULT_PREDICTORS = {
    "double_prong_predicted": _entry("double_prong", "predicted", "implicit"),
    "prednet": _entry("prednet", "none", "implicit"),
    "double_prong_predicted_ego": _entry("double_prong", "predicted", "compensated"),
    "double_prong_gt_ego": _entry("double_prong", "gt", "compensated"),
    "double_prong_none_ego": _entry("double_prong", "none", "compensated"),
    "prednet_ego": _entry("prednet", "none", "compensated"),
    "predrnnpp_ego": _entry("predrnnpp", "none", "compensated"),
    "mim_ego": _entry("mim", "none", "compensated"),
}


@dataclass
class PredictorConfig:
    """``train_predictor``: one occupancy predictor, trained in mode 1 (t+1) then mode 2
    (recursive), on windows of ``window`` frames of which ``observed`` are given."""

    store_dir: str = "${paths.grids}"
    masks_dir: str = "${paths.masks}"
    model: str = "double_prong"
    mask_source: str = "predicted"
    ego_motion: str = "implicit"
    output: str = "residual"
    future_poses: str = "constant_velocity"
    outside_fill: str = "border"
    loss_cells: str = "covered"
    footprint: str = "learned"
    name: str = "double_prong_predicted"
    checkpoint_root: str = "${paths.models}/predictor"
    metrics_dir: str = "${paths.metrics}/predictor"
    window: int = 20
    observed: int = 5
    batch_size: int = 4
    require_dynamic: bool = True
    train_stride: int = 1
    max_windows: int | None = 100
    max_eval_windows: int | None = 4
    train_crop_cells: int | None = 32
    gradient_clip_val: float = 1.0
    dynamic_weight: float = 10.0
    full_weight: float = 10.0
    prediction_error: str = "abs"
    occupied_weight: float = 1.0
    ss_start: float = 1.0
    ss_steps: int | None = None
    num_workers: int = 0
    resume: bool = False
    mode1: PredictorModeConfig = field(
        default_factory=lambda: PredictorModeConfig(max_epochs=2, lr=3e-3)
    )
    mode2: PredictorModeConfig = field(
        default_factory=lambda: PredictorModeConfig(max_epochs=1, lr=3e-4)
    )
    networks: dict[str, Any] = field(default_factory=lambda: copy.deepcopy(DEMO_PREDICTOR_NETWORKS))

    def validate(self) -> None:
        _require(
            self.mask_source in MASK_SOURCES,
            "predictor.mask_source",
            self.mask_source,
            f"one of {list(MASK_SOURCES)}",
        )
        _require(
            self.ego_motion in EGO_MOTION_MODES,
            "predictor.ego_motion",
            self.ego_motion,
            f"one of {list(EGO_MOTION_MODES)}",
        )
        _require(
            self.output in PREDICTOR_OUTPUTS,
            "predictor.output",
            self.output,
            f"one of {list(PREDICTOR_OUTPUTS)}",
        )
        _require(
            self.future_poses in FUTURE_POSE_SOURCES,
            "predictor.future_poses",
            self.future_poses,
            f"one of {list(FUTURE_POSE_SOURCES)}",
        )
        _require(
            self.outside_fill in OUTSIDE_FILLS,
            "predictor.outside_fill",
            self.outside_fill,
            f"one of {list(OUTSIDE_FILLS)}",
        )
        _require(
            self.loss_cells in LOSS_CELLS,
            "predictor.loss_cells",
            self.loss_cells,
            f"one of {list(LOSS_CELLS)}",
        )
        _require(
            self.footprint in FOOTPRINT_MODES,
            "predictor.footprint",
            self.footprint,
            f"one of {list(FOOTPRINT_MODES)}",
        )
        _require(
            self.prediction_error in PREDICTION_ERRORS,
            "predictor.prediction_error",
            self.prediction_error,
            f"one of {list(PREDICTION_ERRORS)}",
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
        _require(
            self.occupied_weight >= 1, "predictor.occupied_weight", self.occupied_weight, ">= 1"
        )
        for mode in ("mode1", "mode2"):
            sub = getattr(self, mode)
            _require(sub.max_epochs >= 0, f"predictor.{mode}.max_epochs", sub.max_epochs, ">= 0")
            _require(sub.lr > 0, f"predictor.{mode}.lr", sub.lr, "> 0")
        _require(
            self.mode1.max_epochs >= 1, "predictor.mode1.max_epochs", self.mode1.max_epochs, ">= 1"
        )


# The short names of evaluate.headline -> the metrics/eval.json field they read.
HEADLINE_METRICS = {
    "mse": "mse",
    "dyn_mse": "dynamic_mse",
    "is": "image_similarity",
    "latency_ms": "latency_ms",
}


@dataclass
class EvaluateConfig:
    """``evaluate``: the trained predictors and trivial baselines on the test windows."""

    models: list[str] = "${oc.dict.keys:predictors}"  # type: ignore[assignment]
    baselines: list[str] = field(default_factory=lambda: list(BASELINE_KINDS))
    image_similarity_rule: str = "reference"
    checkpoint_root: str = "${predictor.checkpoint_root}"
    store_dir: str = "${paths.grids}"
    masks_dir: str = "${paths.masks}"
    batch_size: int = 4
    max_test_windows: int | None = None
    latency_repeats: int = 3
    report_path: str = "${paths.reports}/results.md"
    # metrics/headline.json: {metric: {column: table row}}, the few numbers `dvc exp show`
    # keeps (the README's filter); metrics are short names of HEADLINE_METRICS.
    headline: dict[str, dict[str, str]] = field(
        default_factory=lambda: {
            "mse": {
                "dp_ego": "double_prong_predicted_ego",
                "cv_border": "constant_velocity_last_frame_border",
                "cv_vacated": "constant_velocity_last_frame_border_vacated",
                "cv_last": "constant_velocity_last_frame",
                "dp": "double_prong_predicted",
                "last": "last_frame",
            },
            "is": {
                "dp_ego": "double_prong_predicted_ego",
                "cv_border": "constant_velocity_last_frame_border",
                "cv_vacated": "constant_velocity_last_frame_border_vacated",
                "cv_last": "constant_velocity_last_frame",
            },
        }
    )

    def validate(self) -> None:
        bad_metrics = [m for m in self.headline if m not in HEADLINE_METRICS]
        _require(
            not bad_metrics,
            "evaluate.headline",
            bad_metrics,
            f"metrics among {list(HEADLINE_METRICS)}",
        )
        bad = [b for b in self.baselines if b not in BASELINE_KINDS]
        _require(not bad, "evaluate.baselines", bad, f"among {list(BASELINE_KINDS)}")
        _require(
            self.image_similarity_rule in MISSING_RULES,
            "evaluate.image_similarity_rule",
            self.image_similarity_rule,
            f"one of {list(MISSING_RULES)}",
        )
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
class StreamConfig:
    """``stream``: the replay of one segment through :mod:`dynocc.runtime` (not a DVC stage)."""

    models_dir: str = "${paths.models}"
    predictor: str | None = "double_prong_predicted_ego"
    segment: str = "0"
    max_frames: int | None = None
    realtime: bool = False
    precision: str = "bf16"
    backend: str = "openvino"
    observed_frames: int | None = None
    summary_every: int = 10
    viewer: bool = False
    recording: str | None = None
    gif: str | None = None
    summary_path: str | None = None

    def validate(self) -> None:
        _require(self.precision in ("32", "bf16"), "stream.precision", self.precision, "32 or bf16")
        _require(
            self.backend in ("torch", "onnxruntime", "openvino"),
            "stream.backend",
            self.backend,
            "torch, onnxruntime or openvino",
        )
        _require(
            self.max_frames is None or self.max_frames >= 1,
            "stream.max_frames",
            self.max_frames,
            "null or >= 1",
        )
        _require(
            self.observed_frames is None or self.observed_frames >= 2,
            "stream.observed_frames",
            self.observed_frames,
            "null or >= 2 (at most the observed frames the predictor was trained on, checked "
            "when it loads)",
        )
        _require(self.summary_every >= 0, "stream.summary_every", self.summary_every, ">= 0")


@dataclass
class TrackingConfig:
    """MLflow: ``uri`` null means the checkout's ``sqlite:///<root>/mlflow.db``."""

    enabled: bool = True
    experiment: str = "dynocc"
    uri: str | None = None
