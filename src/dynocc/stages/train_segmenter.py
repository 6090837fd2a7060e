"""The ``train_segmenter`` stage: SalsaNext on SGM + RGM, and the RGM-threshold baseline.

Outputs: ``<segmenter.checkpoint_dir>/best.ckpt`` (best validation ``segmenter.select_on``:
dynamic IoU by default, or the mean of static and dynamic IoU) and
``last.ckpt`` (written every epoch with the optimiser, scheduler and random states and
the configuration's fingerprint: ``segmenter.resume=true`` continues from it exactly, see
:mod:`dynocc.lit.resume`), ``<segmenter.metrics_path>`` with the test-split keys
``iou_static, iou_dynamic, iou_mean, precision_dynamic, recall_dynamic`` (over occupied
cells; ``*_all_cells`` over every cell) for the network and, under ``rgm_threshold``, for
the non-learned baseline. Everything is logged to one MLflow run through Lightning's
``MLFlowLogger`` (metrics per epoch, the best checkpoint, example figures).

The RGM time-offset ablation runs this stage once per variant (``dvc.yaml`` foreach stage
``train_segmenter_ablation``, or a Hydra multirun); variants with the same
``segmenter.ablation_group`` share one MLflow parent run. The budget is what
``segmenter.max_epochs`` and ``segmenter.max_frames_per_split`` say: ``dvc.yaml`` passes the
ablation's equal budget (``segmenter_ablation.*``) to each variant as those keys, and a hand
multirun gives them on its command line (nothing is implied by ``ablation_group``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
from omegaconf import DictConfig

from dynocc import io
from dynocc.config import validate_config
from dynocc.lit.artifacts import update_hyperparameters
from dynocc.lit.checkpoints import module_from_checkpoint, read_checkpoint
from dynocc.lit.precision import EVALUATION_PRECISION, resolve_precision
from dynocc.lit.resume import check_resumable, resume_callbacks
from dynocc.lit.segmenter import SegmenterModule, calibrate_threshold
from dynocc.lit.segmenter_data import SegmenterDataModule
from dynocc.metrics.segmentation import ALL_CELLS_SUFFIX, METRIC_NAMES, threshold_baseline_metrics
from dynocc.mlflow_runs import SweepContext
from dynocc.models import count_parameters
from dynocc.stages import (
    make_trainer,
    mlflow_logger,
    tracked_run,
    training_fingerprint,
    variant_parent,
)
from dynocc.stages.preprocess import checked_store, store_identity

log = logging.getLogger(__name__)

# Keys set per ablation variant (dvc.yaml's train_segmenter_ablation), left out of the key of
# the MLflow parent the variants and the summary share: what it trains on and where it
# writes, and the ablation budget (the same for every variant, but not the main run's).
ABLATION_VARIANT_KEYS = (
    "rgm_offsets",
    "variant",
    "checkpoint_dir",
    "metrics_path",
    "max_epochs",
    "max_frames_per_split",
    "width",
    "lr",
    "select_on",
)


def ablation_sweep(cfg: DictConfig) -> SweepContext | None:
    """Parent-run context shared by the variants of one ablation of one pipeline run.

    The key is the group name and the configuration every variant shares (the composed
    config without the variant's own keys), so one ``dvc repro`` gives one parent.
    """
    group = cfg.segmenter.ablation_group
    if not group:
        return None
    return variant_parent(
        cfg,
        "segmenter",
        ABLATION_VARIANT_KEYS,
        marker=f"mlflow_parent_{group}",
        name=f"ablation:{group}",
        tags={"dynocc.sweep": "ablation", "dynocc.ablation": group},
    )


def _test(trainer: L.Trainer, module: SegmenterModule, datamodule: SegmenterDataModule) -> dict:
    """Test-split metrics of ``module`` (rounded), occupied cells and ``*_all_cells``."""
    (tested,) = trainer.test(module, datamodule=datamodule, verbose=False)
    metrics = {name: round(float(tested[f"test/{name}"]), 5) for name in METRIC_NAMES}
    metrics.update(
        {
            f"{name}{ALL_CELLS_SUFFIX}": round(float(tested[f"test/{name}{ALL_CELLS_SUFFIX}"]), 5)
            for name in METRIC_NAMES
        }
    )
    return metrics


# The resumable checkpoint, written at the end of every epoch (dynocc.lit.resume); its
# fingerprint leaves out where outputs go and whether to resume.
RESUME_NAME = "last"
RESUME_IGNORED = ("resume", "checkpoint_dir", "metrics_path", "variant", "ablation_group")


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    """Train, select on validation dynamic IoU, test; return the metrics written."""
    from dynocc.lit.checkpoints import PortableCheckpoint

    cfg = validate_config(cfg)
    seg = cfg.segmenter
    max_epochs, max_frames = seg.max_epochs, seg.max_frames_per_split
    L.seed_everything(cfg.seed, workers=True)
    checkpoint_dir = output_dir / seg.checkpoint_dir
    metrics_path = output_dir / seg.metrics_path
    offsets = [int(k) for k in seg.rgm_offsets]
    fingerprint = training_fingerprint(cfg, "segmenter", RESUME_IGNORED)
    resume = checkpoint_dir / f"{RESUME_NAME}.ckpt"
    resuming = seg.resume and resume.exists()
    if resuming:  # refuse a crafted, corrupt or foreign file before Lightning reads it
        check_resumable(resume, fingerprint, "segmenter.resume")

    checked_store(cfg, seg.store_dir)  # a stale or damaged store stops here, before training
    datamodule = SegmenterDataModule(
        seg.store_dir,
        offsets,
        batch_size=seg.batch_size,
        augment=seg.augment,
        max_frames_per_split=max_frames,
        seed=cfg.seed,
    )
    module = SegmenterModule(
        in_channels=datamodule.in_channels,
        width=seg.width,
        dropout=seg.dropout,
        class_weights=datamodule.class_weights(seg.class_weight_power),
        lr=seg.lr,
        momentum=seg.momentum,
        weight_decay=seg.weight_decay,
        warmup_epochs=seg.warmup_epochs,
        decay_per_epoch=seg.decay_per_epoch,
        rgm_offsets=[int(k) for k in seg.rgm_offsets],
        representation=store_identity(cfg)["params"],
    )
    with tracked_run(
        cfg, f"train_segmenter[{seg.variant}]", sweep=sweep or ablation_sweep(cfg)
    ) as tracker:
        tracker.set_tag("dynocc.variant", seg.variant)
        tracker.log_params({"model.parameters": count_parameters(module)})
        best = PortableCheckpoint(
            dirpath=checkpoint_dir,
            filename="best",
            monitor=f"val/{seg.select_on}",
            mode="max",
            enable_version_counter=False,
        )
        callbacks = [best, *resume_callbacks(checkpoint_dir, RESUME_NAME, fingerprint)]
        trainer = make_trainer(
            cfg,
            max_epochs,
            mlflow_logger(tracker, cfg),
            callbacks,
            precision=resolve_precision(
                seg.precision or cfg.trainer.precision, cfg.trainer.accelerator
            ),
        )
        trainer.fit(
            module,
            datamodule=datamodule,
            ckpt_path=str(resume) if resuming else None,
            weights_only=True,
        )
        best_path = Path(best.best_model_path or resume)
        module = module_from_checkpoint(SegmenterModule, best_path)
        # tested and calibrated in the precision generate_masks infers in
        evaluator = (
            trainer
            if trainer.precision == EVALUATION_PRECISION
            else make_trainer(
                cfg,
                1,
                trainer.logger,
                [],
                enable_progress_bar=False,
                precision=EVALUATION_PRECISION,
            )
        )
        argmax_metrics = _test(evaluator, module, datamodule)
        threshold, val_iou = 0.5, None
        if seg.calibrate_threshold:
            threshold, val_iou = calibrate_threshold(evaluator, module, datamodule.val_dataloader())
            log.info("decision threshold %.3f (validation dynamic IoU %.4f)", threshold, val_iou)
        module.hparams.decision_threshold = threshold
        metrics = _test(evaluator, module, datamodule) if threshold != 0.5 else argmax_metrics
        # recorded in the checkpoint, so generate_masks applies the same threshold
        update_hyperparameters(best_path, decision_threshold=float(threshold))
        baseline = (
            threshold_baseline_metrics(
                seg.store_dir,
                "test",
                offsets,
                dilation=seg.threshold_dilation,
                max_frames=max_frames,
                seed=cfg.seed,
            )
            if offsets
            else {}
        )
        result = {
            **metrics,
            "variant": seg.variant,
            "rgm_offsets": offsets,
            "decision_threshold": round(threshold, 4),
            "val_iou_dynamic_calibrated": None if val_iou is None else round(val_iou, 5),
            "argmax": argmax_metrics,
            "best_epoch": int(read_checkpoint(best_path)["epoch"]),
            "select_on": seg.select_on,
            "parameters": count_parameters(module),
            "rgm_threshold": {k: round(float(v), 5) for k, v in baseline.items()},
        }
        io.write_json(metrics_path, result)
        tracker.log_metrics({f"rgm_threshold.{k}": v for k, v in result["rgm_threshold"].items()})
        tracker.log_metrics(
            {
                "decision_threshold": threshold,
                **{f"argmax.{k}": v for k, v in argmax_metrics.items()},
            }
        )
        tracker.log_artifact(metrics_path)
        tracker.log_artifact(best_path, "checkpoints")
        if best_path.name != "best.ckpt":
            io.atomic_copy(best_path, checkpoint_dir / "best.ckpt")
    log.info(
        "segmenter %s: test %s; threshold baseline %s",
        seg.variant,
        metrics,
        result["rgm_threshold"],
    )
    return result
