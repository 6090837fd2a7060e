"""The trained modules a stream runs, loaded from their checkpoints or from a pipeline's model
folder, with the representation they were trained on (:class:`RepresentationParams`)."""

from __future__ import annotations

from pathlib import Path

from dynocc.errors import ConfigError
from dynocc.lit.checkpoints import CheckpointError, module_from_checkpoint
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.segmenter import SegmenterModule
from dynocc.representations import RepresentationParams


def _representation_of(module, path: Path) -> RepresentationParams:
    recorded = module.hparams.get("representation")
    if not recorded:
        raise CheckpointError(
            f"checkpoint {path} does not record the representation it was trained on "
            "(written before dynocc.runtime): re-run its training stage, or pass "
            "representation= to StreamingForecaster"
        )
    return RepresentationParams.from_dict(recorded)


def load_stream_modules(
    segmenter_checkpoint: Path | str | None,
    predictor_checkpoint: Path | str | None,
    representation: RepresentationParams | None = None,
) -> tuple[RepresentationParams, SegmenterModule | None, PredictorModule | None]:
    """``(representation, segmenter, predictor)``: both checkpoints loaded safely
    (:func:`dynocc.lit.checkpoints.module_from_checkpoint`; None: that module is None), and
    the representation they record (they must agree) unless ``representation`` is given."""
    segmenter = predictor = None
    recorded: dict[str, RepresentationParams] = {}
    if segmenter_checkpoint is not None:
        segmenter = module_from_checkpoint(SegmenterModule, segmenter_checkpoint)
        if representation is None:
            recorded[str(segmenter_checkpoint)] = _representation_of(
                segmenter, Path(segmenter_checkpoint)
            )
    if predictor_checkpoint is not None:
        predictor = module_from_checkpoint(PredictorModule, predictor_checkpoint)
        if representation is None:
            recorded[str(predictor_checkpoint)] = _representation_of(
                predictor, Path(predictor_checkpoint)
            )
    if representation is None:
        if not recorded:
            raise ConfigError("no checkpoint given and no representation")
        (first_path, representation), *others = recorded.items()
        for path, other in others:
            if other != representation:
                differing = [
                    key
                    for key in representation.__dataclass_fields__
                    if getattr(other, key) != getattr(representation, key)
                ]
                raise CheckpointError(
                    f"{path} and {first_path} were trained on different representations "
                    f"(differing: {', '.join(differing)})"
                )
    return representation, segmenter, predictor


def run_checkpoints(
    models_dir: Path | str = "models",
    predictor: str | None = "double_prong_predicted_ego",
) -> tuple[Path | None, Path | None]:
    """``(segmenter checkpoint, predictor checkpoint)`` of a pipeline's model folder:
    ``<models_dir>/segmenter/best.ckpt`` and ``<models_dir>/predictor/<predictor>/mode2.ckpt``
    (``predictor`` None: None). The segmenter's is None when it is missing and a predictor is
    asked for (a predictor that reads no mask runs without it); ConfigError for a missing
    checkpoint otherwise."""
    models_dir = Path(models_dir)
    segmenter_path: Path | None = models_dir / "segmenter" / "best.ckpt"
    predictor_path = None
    if predictor is not None:
        predictor_path = models_dir / "predictor" / predictor / "mode2.ckpt"
        if not predictor_path.exists():
            available = sorted(
                p.parent.name for p in (models_dir / "predictor").glob("*/mode2.ckpt")
            )
            raise ConfigError(
                f"{predictor_path} does not exist (trained predictors under "
                f"{models_dir}: {available or 'none'}): run `dvc repro` first"
            )
    if not segmenter_path.exists():
        if predictor is None:
            raise ConfigError(f"{segmenter_path} does not exist: run `dvc repro` first")
        segmenter_path = None  # the constructor refuses a mask-reading predictor
    return segmenter_path, predictor_path


__all__ = ["load_stream_modules", "run_checkpoints"]
