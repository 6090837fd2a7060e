"""Typed schemas for every section of ``conf/`` and one validation entry point.

DVC composes ``conf/`` into ``params.yaml`` outside this code, so Hydra cannot enforce the
schema at composition time; every stage therefore calls :func:`validate_config` first. It
rejects unknown keys and wrongly typed values (OmegaConf structured merge) and out-of-range
values (each dataclass's ``validate``), always naming the offending key and value.

The sections live in :mod:`dynocc.config.sections_data` (paths, grid, data, simulate,
preprocess) and :mod:`dynocc.config.sections_models` (trainer, segmenter, masks, predictors,
evaluate, tracking); this module assembles them into :class:`RootConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from dynocc.config.checks import require as _require
from dynocc.config.sections_data import (
    DataConfig,
    GridConfig,
    PathsConfig,
    PreprocessConfig,
    SemanticKittiConfig,
    SimConfig,
    SimulateStageConfig,
    WaymoV2Config,
)
from dynocc.config.sections_models import (
    DEFAULT_PREDICTORS,
    EvaluateConfig,
    MasksConfig,
    PredictorConfig,
    PredictorEntryConfig,
    PredictorModeConfig,
    SegmenterAblationConfig,
    SegmenterConfig,
    StreamConfig,
    TrackingConfig,
    TrainerConfig,
)
from dynocc.errors import ConfigError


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
    stream: StreamConfig = field(default_factory=StreamConfig)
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


__all__ = [
    "DataConfig",
    "EvaluateConfig",
    "GridConfig",
    "MasksConfig",
    "PathsConfig",
    "PredictorConfig",
    "PredictorEntryConfig",
    "PredictorModeConfig",
    "PreprocessConfig",
    "RootConfig",
    "SegmenterAblationConfig",
    "SegmenterConfig",
    "SemanticKittiConfig",
    "SimConfig",
    "SimulateStageConfig",
    "TrackingConfig",
    "TrainerConfig",
    "WaymoV2Config",
    "ConfigError",
    "validate_config",
]
