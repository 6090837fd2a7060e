"""Typed schemas for every section of ``conf/`` and one validation entry point.

DVC composes ``conf/`` into ``params.yaml`` outside this code, so Hydra cannot enforce the
schema at composition time; every stage therefore calls :func:`validate_config` first. It
rejects unknown keys and wrongly typed values (OmegaConf structured merge), keys that
``conf/`` leaves unset, out-of-range values (each dataclass's ``validate``) and values of
one section that another's cannot use (:mod:`dynocc.config.consistency`: RGM offsets
against the frames of a segment, the grid against the sensor), always naming the key.

The schema holds types and checks, not values: every value has its one home in ``conf/``
(``conf/<section>/default.yaml``, picked by the defaults list of ``conf/config.yaml``), so a
field has no default (``MISSING``). The simulator's own dataclasses (``data.sim.world``,
``data.sim.lidar``) keep the defaults of their Python API; a composition must still set
every one of their keys.

The sections live in :mod:`dynocc.config.sections_data` (paths, grid, data, simulate,
preprocess) and :mod:`dynocc.config.sections_models` (trainer, segmenter, masks, predictors,
evaluate, stream, tracking); this module assembles them into :class:`RootConfig`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from dynocc.config.checks import require as _require
from dynocc.config.consistency import check_sections
from dynocc.config.sections_data import (
    DataConfig,
    GridConfig,
    PathsConfig,
    PreprocessConfig,
    SimConfig,
    SimulateStageConfig,
    data_config_type,
)
from dynocc.config.sections_models import (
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
    seed: int = MISSING
    paths: PathsConfig = field(default_factory=PathsConfig)
    data: DataConfig = field(default_factory=DataConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    simulate: SimulateStageConfig = field(default_factory=SimulateStageConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    masks: MasksConfig = field(default_factory=MasksConfig)
    segmenter_ablation: SegmenterAblationConfig = field(default_factory=SegmenterAblationConfig)
    predictors: dict[str, PredictorEntryConfig] = MISSING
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


def _has_value(cfg: Any, key: str) -> bool:
    if isinstance(cfg, DictConfig):
        return key in cfg and not OmegaConf.is_missing(cfg, key)
    return isinstance(cfg, dict) and key in cfg and cfg[key] != MISSING


def unset_key(schema: DictConfig, cfg: Any, prefix: str = "") -> str | None:
    """The first key of the structured ``schema`` that ``cfg`` leaves unset (dotted), or
    None. A schema key with a default of its own (the simulator's dataclasses) counts too:
    its value must come from ``conf/``; a section whose default is None is optional."""
    for key in schema:
        path = f"{prefix}{key}"
        if OmegaConf.is_missing(schema, key) or OmegaConf.is_interpolation(schema, key):
            if not _has_value(cfg, key):
                return path
            continue
        value = schema[key]
        if not _has_value(cfg, key):
            if value is None:
                continue
            return path
        if isinstance(value, DictConfig) and is_dataclass(OmegaConf.get_type(value)):
            below = unset_key(value, cfg[key], f"{path}.")
            if below is not None:
                return below
    return None


def validate_config(cfg: DictConfig | dict) -> DictConfig:
    """Merge ``cfg`` onto the schema; return a typed, read-only config or raise ConfigError."""
    if isinstance(cfg, DictConfig) and "hydra" in cfg:
        cfg = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    try:
        schema = OmegaConf.structured(RootConfig)
        schema.data = OmegaConf.structured(data_config_type())  # with each source's options
        typed = OmegaConf.merge(schema, cfg)
        unset = unset_key(schema, cfg)
        if unset is not None:
            raise ConfigError(
                f"invalid config key '{unset}': not set (its value lives in conf/; "
                "the schema has no defaults)"
            )
        root = OmegaConf.to_object(typed)
        _validate_tree(root)
        check_sections(root)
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
    "SimConfig",
    "SimulateStageConfig",
    "TrackingConfig",
    "TrainerConfig",
    "ConfigError",
    "validate_config",
]
