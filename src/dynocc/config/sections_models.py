"""Typed schemas of the training and evaluation sections of ``conf/``: trainer, segmenter,
its ablation, masks, the predictors table, predictor, evaluate, stream and tracking.

The values live in ``conf/<section>/default.yaml``: every field here is typed and has no
default (``MISSING``), so a key that ``conf/`` leaves out is an error, not a silent value.
Each dataclass's ``validate`` names the offending key and value."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from omegaconf import MISSING

from dynocc.baselines import BASELINE_KINDS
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
from dynocc.store.masks import MASK_SOURCES


@dataclass
class TrainerConfig:
    """Lightning ``Trainer`` settings shared by every training stage (``trainer=ddp`` for DDP)."""

    accelerator: str = MISSING
    devices: int = MISSING
    num_nodes: int = MISSING
    strategy: str = MISSING
    precision: str = MISSING
    deterministic: bool = MISSING
    num_threads: int = MISSING
    log_every_n_steps: int = MISSING
    num_sanity_val_steps: int = MISSING

    def validate(self) -> None:
        _require(
            self.num_sanity_val_steps >= 0,
            "trainer.num_sanity_val_steps",
            self.num_sanity_val_steps,
            ">= 0",
        )
        _require(self.devices >= 1, "trainer.devices", self.devices, ">= 1")
        _require(self.num_nodes >= 1, "trainer.num_nodes", self.num_nodes, ">= 1")
        _require(self.num_threads >= 1, "trainer.num_threads", self.num_threads, ">= 1")


# Validation metrics (over occupied cells) the segmenter's best checkpoint can be chosen on.
SEGMENTER_SELECTION = ("iou_dynamic", "iou_mean")
# Lightning precisions the segmenter may train in instead of trainer.precision.
SEGMENTER_PRECISIONS = ("32-true", "bf16-mixed", "16-mixed")


@dataclass
class SegmenterConfig:
    """SalsaNext on SGM + RGM (``train_segmenter``), its threshold baseline and outputs."""

    store_dir: str = MISSING
    rgm_offsets: list[int] = MISSING
    width: float = MISSING
    dropout: float = MISSING
    batch_size: int = MISSING
    max_epochs: int = MISSING
    lr: float = MISSING
    momentum: float = MISSING
    weight_decay: float = MISSING
    warmup_epochs: float = MISSING
    decay_per_epoch: float = MISSING
    augment: bool = MISSING
    max_frames_per_split: int | None = MISSING
    threshold_dilation: int = MISSING
    class_weight_power: float = MISSING
    calibrate_threshold: bool = MISSING
    select_on: str = MISSING
    checkpoint_dir: str = MISSING
    metrics_path: str = MISSING
    variant: str = MISSING
    ablation_group: str = MISSING
    resume: bool = MISSING
    precision: str | None = MISSING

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
        _require(
            self.precision in (None, *SEGMENTER_PRECISIONS),
            "segmenter.precision",
            self.precision,
            f"null (trainer.precision) or one of {list(SEGMENTER_PRECISIONS)}",
        )


@dataclass
class SegmenterAblationConfig:
    """The equal, smaller budget every RGM-offset ablation variant trains under, and the
    validation metric that picks each variant's checkpoint (on ``iou_dynamic``, a network
    that marks every occupied cell dynamic scores the dynamic class's share; ``iou_mean``
    also counts the static class)."""

    max_epochs: int = MISSING
    max_frames_per_split: int | None = MISSING
    width: float = MISSING
    lr: float = MISSING
    select_on: str = MISSING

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

    out_dir: str = MISSING
    checkpoint: str = MISSING
    batch_size: int = MISSING

    def validate(self) -> None:
        _require(self.batch_size >= 1, "masks.batch_size", self.batch_size, ">= 1")


@dataclass
class PredictorModeConfig:
    """The budget and learning rate of one training mode of the predictors, and the weight
    of the family's ``full_weight`` term in that mode (None: ``predictor.full_weight``)."""

    max_epochs: int = MISSING
    lr: float = MISSING
    full_weight: float | None = MISSING


@dataclass
class PredictorEntryConfig:
    """One trained predictor of the pipeline (an entry of ``predictors``)."""

    family: str = MISSING
    mask_source: str = MISSING
    ego_motion: str = MISSING

    def validate_entry(self, name: str) -> None:
        """The mask source; the family is checked against the registry by the stages that
        build models (:func:`dynocc.lit.families.check_families`), which import torch."""
        _require(bool(self.family), f"predictors.{name}.family", self.family, "a family name")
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


#: The ``predictor`` keys a family's ``predictor.training.<family>`` may set: its budget and
#: training geometry, never what names it, where it reads or writes, or its network.
TRAINING_OVERRIDABLE = (
    "batch_size",
    "require_dynamic",
    "train_stride",
    "max_windows",
    "train_crop_cells",
    "gradient_clip_val",
    "dynamic_weight",
    "full_weight",
    "prediction_error",
    "occupied_weight",
    "mode1",
    "mode2",
)


@dataclass
class PredictorConfig:
    """``train_predictor``: one occupancy predictor, trained in mode 1 (t+1) then mode 2
    (recursive), on windows of ``window`` frames of which ``observed`` are given;
    ``networks`` maps each family to its network's keyword arguments, ``training`` each
    family to the keys of this section it trains with instead of the shared ones
    (:data:`TRAINING_OVERRIDABLE`, and ``precision`` for ``trainer.precision``; merged by
    :func:`dynocc.stages.train_predictor.with_family_training`, for that family only)."""

    store_dir: str = MISSING
    masks_dir: str = MISSING
    family: str = MISSING
    mask_source: str = MISSING
    ego_motion: str = MISSING
    output: str = MISSING
    future_poses: str = MISSING
    outside_fill: str = MISSING
    loss_cells: str = MISSING
    footprint: str = MISSING
    name: str = MISSING
    checkpoint_root: str = MISSING
    metrics_dir: str = MISSING
    window: int = MISSING
    observed: int = MISSING
    batch_size: int = MISSING
    require_dynamic: bool = MISSING
    train_stride: int = MISSING
    max_windows: int | None = MISSING
    max_eval_windows: int | None = MISSING
    train_crop_cells: int | None = MISSING
    gradient_clip_val: float = MISSING
    dynamic_weight: float = MISSING
    full_weight: float = MISSING
    prediction_error: str = MISSING
    occupied_weight: float = MISSING
    ss_start: float = MISSING
    ss_steps: int | None = MISSING
    num_workers: int = MISSING
    resume: bool = MISSING
    mode1: PredictorModeConfig = MISSING
    mode2: PredictorModeConfig = MISSING
    networks: dict[str, Any] = MISSING
    training: dict[str, Any] = MISSING

    def validate(self) -> None:
        for family, overrides in self.training.items():
            unknown = sorted(set(overrides or {}) - set(TRAINING_OVERRIDABLE) - {"precision"})
            _require(
                not unknown,
                f"predictor.training.{family}",
                unknown,
                f"keys among {sorted(TRAINING_OVERRIDABLE)} or precision",
            )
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
                sub.full_weight is None or sub.full_weight >= 0,
                f"predictor.{mode}.full_weight",
                sub.full_weight,
                "null or >= 0",
            )
        _require(
            self.mode1.max_epochs >= 1, "predictor.mode1.max_epochs", self.mode1.max_epochs, ">= 1"
        )


def headline_metrics() -> dict[str, str]:
    """The short names of ``evaluate.headline`` -> the ``metrics/eval.json`` field they
    read: each prediction metric's ``short_name`` (:func:`dynocc.metrics.headline_fields`)
    and ``latency_ms``."""
    from dynocc.metrics import headline_fields

    return {**headline_fields(), "latency_ms": "latency_ms"}


def _metric_options_error(options: dict) -> str | None:
    """Why ``evaluate.metrics`` (``{metric: {option: value}}``) builds no metrics, or None."""
    from dynocc.metrics import prediction_metrics

    try:
        prediction_metrics(options)
    except (TypeError, ValueError) as error:
        return str(error)
    return None


@dataclass
class EvaluateConfig:
    """``evaluate``: the trained predictors and trivial baselines on the test windows."""

    models: list[str] = MISSING
    baselines: list[str] = MISSING
    # {metric: {option: value}} for the prediction metrics (dynocc.metrics.prediction)
    metrics: dict[str, dict[str, Any]] = MISSING
    checkpoint_root: str = MISSING
    store_dir: str = MISSING
    masks_dir: str = MISSING
    batch_size: int = MISSING
    max_test_windows: int | None = MISSING
    latency_repeats: int = MISSING
    report_path: str = MISSING
    # metrics/headline.json: {metric: {column: table row}}, the few numbers `dvc exp show`
    # keeps (the filter of docs/usage.md, DVC); metrics are short names of headline_metrics().
    headline: dict[str, dict[str, str]] = MISSING

    def validate(self) -> None:
        known = headline_metrics()
        bad_metrics = [m for m in self.headline if m not in known]
        _require(not bad_metrics, "evaluate.headline", bad_metrics, f"metrics among {list(known)}")
        bad = [b for b in self.baselines if b not in BASELINE_KINDS]
        _require(not bad, "evaluate.baselines", bad, f"among {list(BASELINE_KINDS)}")
        error = _metric_options_error(self.metrics)
        _require(error is None, "evaluate.metrics", self.metrics, f"valid options ({error})")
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

    models_dir: str = MISSING
    predictor: str | None = MISSING
    segment: str = MISSING
    max_frames: int | None = MISSING
    realtime: bool = MISSING
    precision: str = MISSING
    backend: str = MISSING
    observed_frames: int | None = MISSING
    summary_every: int = MISSING
    viewer: bool = MISSING
    viewer_address: str = MISSING
    recording: str | None = MISSING
    gif: str | None = MISSING
    summary_path: str | None = MISSING

    def validate(self) -> None:
        _require(self.precision in ("32", "bf16"), "stream.precision", self.precision, "32 or bf16")
        _require(
            self._is_ip_address(self.viewer_address),
            "stream.viewer_address",
            self.viewer_address,
            "an IP address (127.0.0.1: this machine only; 0.0.0.0: every interface)",
        )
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

    @staticmethod
    def _is_ip_address(text: str) -> bool:
        """Whether ``text`` is an IPv4 or IPv6 address (rerun binds to an IP, not a name)."""
        import ipaddress

        try:
            ipaddress.ip_address(str(text))
        except ValueError:
            return False
        return True


@dataclass
class TrackingConfig:
    """MLflow: ``uri`` null means the checkout's ``sqlite:///<root>/mlflow.db``."""

    enabled: bool = MISSING
    experiment: str = MISSING
    uri: str | None = MISSING
