"""The ``train_predictor`` stage: one occupancy predictor, trained in two modes.

``predictor.family`` picks the family (:mod:`dynocc.lit.families`: ``double_prong``,
``prednet``, ``predrnnpp``, ``mim`` or a plug-in; network sizes under
``predictor.networks.<model>``), ``predictor.mask_source`` the mask that splits the inputs of
a family that reads masks (``gt``, ``predicted`` = the ``generate_masks`` output, ``none``);
for the others it does not apply (recorded as null). ``predictor.ego_motion`` is ``implicit``
(the paper's) or ``compensated`` (:mod:`dynocc.lit.ego_frame`; the training losses are then
in the vehicle frame of the last observed frame, with recorded poses; the validation and
test MSE in the future vehicle frames with ``predictor.future_poses``).
``predictor.name`` names the outputs:

    <checkpoint_root>/<name>/mode1.ckpt   best mode-1 (t+1, teacher forcing) weights
    <checkpoint_root>/<name>/mode2.ckpt   best mode-2 (recursive) weights, from mode 1
    <checkpoint_root>/<name>/resume_mode<m>.ckpt   per mode, the state at the end of the
                                          last epoch (optimiser, scheduler, random states,
                                          the configuration's fingerprint): with
                                          ``predictor.resume=true`` a killed run continues
                                          from it exactly (:mod:`dynocc.lit.resume`)
    <metrics_dir>/<name>.json             validation / test loss, MSE, dynamic MSE per mode,
                                          parameters
    <metrics_dir>/timings/<name>.json     training seconds per mode (not a declared metric)

Both modes select on validation MSE of the occupancy probability over the predicted frames
(free-running after ``observed`` frames in both modes). Mode 2 with ``max_epochs: 0`` keeps
the mode-1 weights as ``mode2.ckpt`` (documented in the metrics as ``mode2_epochs: 0``)
and mode 1's test metrics (the same weights, one test pass).

Every model of one pipeline run is one MLflow child run under one parent
(``predictor:<digest>``, keyed by the configuration the models share), through Lightning's
``MLFlowLogger``: losses, learning rate, parameter count, checkpoints and an example
prediction figure. A non-finite loss stops the run with ``FloatingPointError`` (the stage
script exits with status 4, the last good checkpoint stays).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import lightning as L
from omegaconf import DictConfig, OmegaConf

from dynocc import io
from dynocc.config import validate_config
from dynocc.errors import ConfigError
from dynocc.lit.artifacts import update_hyperparameters
from dynocc.lit.checkpoints import module_from_checkpoint
from dynocc.lit.families import check_families, family_class, reads_masks
from dynocc.lit.precision import EVALUATION_PRECISION
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.predictor_data import PredictorDataModule
from dynocc.lit.resume import check_resumable, resume_callbacks
from dynocc.mlflow_runs import SweepContext
from dynocc.stages import (
    make_trainer,
    mlflow_logger,
    tracked_run,
    training_fingerprint,
    variant_parent,
    write_metrics,
)
from dynocc.stages.preprocess import checked_store, store_identity
from dynocc.store.masks import MANIFEST as MASKS_MANIFEST
from dynocc.store.masks import check_masks

log = logging.getLogger(__name__)

# Keys that differ between the models of one pipeline run (not part of the parent key).
VARIANT_KEYS = ("family", "mask_source", "ego_motion", "name")


def predictor_sweep(cfg: DictConfig) -> SweepContext | None:
    """The MLflow parent run shared by every model trained under the same configuration."""
    return variant_parent(
        cfg,
        "predictor",
        VARIANT_KEYS,
        marker="mlflow_parent_predictor",
        name="predictors",
        tags={"dynocc.sweep": "predictors"},
    )


def with_family_training(cfg: DictConfig) -> DictConfig:
    """The configuration ``predictor.family`` trains with: ``predictor.training.<family>``
    merged over the ``predictor`` section (``mode1`` / ``mode2`` key by key; its
    ``precision`` over ``trainer.precision``), and ``predictor.training`` removed, so that a
    family without overrides sees exactly the section it saw before there were any. Read-only;
    the merged values are validated (ConfigError)."""
    values = OmegaConf.to_container(cfg, resolve=True)
    overrides = dict(values["predictor"].pop("training", {}).get(cfg.predictor.family) or {})
    precision = overrides.pop("precision", None)
    merged = OmegaConf.merge(OmegaConf.create(values), {"predictor": overrides})
    if precision is not None:
        merged.trainer.precision = precision
    checked = OmegaConf.to_container(merged)
    checked["predictor"]["training"] = {}
    validate_config(checked)
    OmegaConf.set_readonly(merged, True)
    return merged


def network_kwargs(cfg: DictConfig) -> dict:
    """Constructor arguments of the configured network (``predictor.networks.<model>``)."""
    networks = OmegaConf.to_container(cfg.predictor.networks, resolve=True)
    return dict(networks.get(cfg.predictor.family) or {})


def mask_source(cfg: DictConfig) -> str | None:
    """The mask source the configured family reads; None when it reads no mask (then
    ``predictor.mask_source`` does not apply)."""
    pred = cfg.predictor
    return pred.mask_source if reads_masks(pred.family) else None


def check_inputs(
    cfg: DictConfig,
    store_dir: str,
    masks_dir: str,
    source: str | None,
    verify_files: bool = True,
) -> None:
    """Refuse a grid store that does not fit the configuration or is damaged (every file's
    CRC unless ``verify_files`` is False: already checked), and masks made from another
    store (:class:`dynocc.errors.StoreError`), before any training."""
    manifest = checked_store(cfg, store_dir, verify_files=verify_files)
    if source == "predicted":
        check_masks(masks_dir, manifest)


def build_datamodule(cfg: DictConfig) -> PredictorDataModule:
    pred = cfg.predictor
    source = mask_source(cfg)
    if source == "predicted" and not (Path(pred.masks_dir) / MASKS_MANIFEST).exists():
        raise ConfigError(
            f"predictor.mask_source=predicted needs the generate_masks output in "
            f"predictor.masks_dir={pred.masks_dir}: run `dvc repro generate_masks` first"
        )
    check_inputs(cfg, pred.store_dir, pred.masks_dir, source)
    return predictor_datamodule(
        cfg, source, pred.observed - 1 if pred.ego_motion == "compensated" else None
    )


def predictor_datamodule(
    cfg: DictConfig,
    source: str | None,
    reference_frame: int | None,
    cache_windows: bool = True,
) -> PredictorDataModule:
    """The windows of the ``predictor`` section (store, split, seeded subset, crops), with
    the masks of ``source`` and the ``fixed_*`` tensors in the vehicle frame of window
    frame ``reference_frame`` (None: none); no input checks (:func:`build_datamodule`
    does them). ``evaluate`` reads the same training windows for its vacated baselines,
    once, so without ``cache_windows`` (the cache pays off over epochs)."""
    pred = cfg.predictor
    return PredictorDataModule(
        pred.store_dir,
        window=pred.window,
        batch_size=pred.batch_size,
        mask_source=source,
        masks_dir=pred.masks_dir,
        require_dynamic=pred.require_dynamic,
        train_stride=pred.train_stride,
        max_windows=pred.max_windows,
        max_eval_windows=pred.max_eval_windows,
        train_crop_cells=pred.train_crop_cells,
        num_workers=pred.num_workers,
        seed=cfg.seed,
        reference_frame=reference_frame,
        resolution_m=cfg.grid.resolution_m,
        ego_x_m=tuple(cfg.grid.ego_footprint_x_m),
        ego_y_m=tuple(cfg.grid.ego_footprint_y_m),
        motion=bool(getattr(family_class(pred.family), "needs_motion", False)),
        cache_windows=cache_windows,
    )


def vacated_masses(cfg: DictConfig, datamodule: PredictorDataModule | None):
    """The masses a compensated model with ``predictor.footprint: learned`` starts from on
    the cells the ego leaves: their mean over the training windows (None otherwise)."""
    pred = cfg.predictor
    if datamodule is None or pred.ego_motion != "compensated" or pred.footprint != "learned":
        return None
    masses = datamodule.dataset("train").vacated_footprint_masses(int(pred.observed))
    log.info("predictor %s: the cells the ego leaves start at (m_O, m_F) = %s", pred.name, masses)
    return masses


def build_module(
    cfg: DictConfig, mode: int, datamodule: PredictorDataModule | None = None
) -> PredictorModule:
    """The module of ``cfg.predictor`` for ``mode``; with the training ``datamodule``, the
    data-derived starting masses of the vacated footprint (:func:`vacated_masses`)."""
    pred = cfg.predictor
    settings = pred.mode1 if mode == 1 else pred.mode2
    return PredictorModule(
        family_name=pred.family,
        network_kwargs=network_kwargs(cfg),
        mode=mode,
        observed=pred.observed,
        lr=settings.lr,
        dynamic_weight=pred.dynamic_weight,
        full_weight=pred.full_weight if settings.full_weight is None else settings.full_weight,
        prediction_error=pred.prediction_error,
        occupied_weight=pred.occupied_weight,
        ss_start=pred.ss_start,
        ss_steps=pred.ss_steps,
        seed=cfg.seed,
        mask_source=mask_source(cfg),
        ego_motion=pred.ego_motion,
        output=pred.output,
        future_poses=pred.future_poses,
        outside_fill=pred.outside_fill,
        loss_cells=pred.loss_cells,
        footprint=pred.footprint,
        vacated_masses=vacated_masses(cfg, datamodule),
        resolution_m=cfg.grid.resolution_m,
        ego_x_m=tuple(cfg.grid.ego_footprint_x_m),
        ego_y_m=tuple(cfg.grid.ego_footprint_y_m),
        window=pred.window,
        representation=store_identity(cfg)["params"],
    )


# Per mode, <checkpoint_dir>/resume_mode<m>.ckpt is written at the end of every epoch
# (dynocc.lit.resume); its fingerprint leaves out where outputs go and whether to resume.
RESUME_IGNORED = ("resume", "name", "checkpoint_root", "metrics_dir", "store_dir", "masks_dir")


def _train_mode(
    cfg: DictConfig,
    mode: int,
    datamodule: PredictorDataModule,
    checkpoint_dir: Path,
    logger,
    init: Path | None,
) -> tuple[Path, dict, float]:
    """Fit one mode; return (best checkpoint, its validation metrics, seconds)."""
    from lightning.pytorch.callbacks import LearningRateMonitor

    from dynocc.lit.checkpoints import PortableCheckpoint

    pred = cfg.predictor
    settings = pred.mode1 if mode == 1 else pred.mode2
    fingerprint = training_fingerprint(cfg, "predictor", RESUME_IGNORED, mode=mode)
    resume = checkpoint_dir / f"resume_mode{mode}.ckpt"
    resuming = pred.resume and resume.exists()
    if resuming:  # refuse a crafted, corrupt or foreign file before Lightning reads it
        check_resumable(resume, fingerprint, "predictor.resume")
    module = build_module(cfg, mode, datamodule)
    if init is not None and not resuming:
        module.load_model_weights(init)
    best = PortableCheckpoint(
        dirpath=checkpoint_dir,
        filename=f"mode{mode}",
        monitor="val/mse",
        mode="min",
        enable_version_counter=False,
    )
    callbacks = [best, *resume_callbacks(checkpoint_dir, resume.stem, fingerprint)]
    if logger:
        callbacks.append(LearningRateMonitor(logging_interval="epoch"))
    trainer = make_trainer(
        cfg,
        settings.max_epochs,
        logger,
        callbacks,
        gradient_clip_val=pred.gradient_clip_val or None,
    )
    started = time.perf_counter()
    trainer.fit(
        module,
        datamodule=datamodule,
        ckpt_path=str(resume) if resuming else None,
        weights_only=True,
    )
    seconds = time.perf_counter() - started
    best_path = Path(best.best_model_path)
    if best_path.name != f"mode{mode}.ckpt":  # defensive: keep the fixed output name
        io.atomic_copy(best_path, checkpoint_dir / f"mode{mode}.ckpt")
        best_path = checkpoint_dir / f"mode{mode}.ckpt"
    score = float(best.best_model_score) if best.best_model_score is not None else float("nan")
    return best_path, {"val_mse": score, "steps": int(trainer.global_step)}, seconds


def _evaluate(cfg: DictConfig, checkpoint: Path, datamodule: PredictorDataModule) -> dict:
    """Test-split loss, MSE and dynamic MSE of a checkpoint (free-running after ``observed``)."""
    module = module_from_checkpoint(PredictorModule, checkpoint)
    trainer = make_trainer(
        cfg, 1, False, [], enable_progress_bar=False, precision=EVALUATION_PRECISION
    )
    (tested,) = trainer.test(module, datamodule=datamodule, verbose=False)
    return {f"test_{k.removeprefix('test/')}": round(float(v), 6) for k, v in tested.items()}


def _copy_as_mode2(mode1: Path, mode2: Path) -> None:
    """Mode 2 with no epochs: the mode-1 weights, re-labelled mode 2 (recursive evaluation)."""
    io.atomic_copy(mode1, mode2)
    update_hyperparameters(mode2, mode=2)


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    """Train ``predictor.family`` in mode 1 then mode 2; write checkpoints and metrics."""
    cfg = validate_config(cfg)
    check_families(cfg)
    sweep = sweep or predictor_sweep(cfg)  # shared by every family, overrides or not
    cfg = with_family_training(cfg)
    pred = cfg.predictor
    L.seed_everything(cfg.seed, workers=True)
    checkpoint_dir = output_dir / pred.checkpoint_root / pred.name
    metrics_path = output_dir / pred.metrics_dir / f"{pred.name}.json"
    datamodule = build_datamodule(cfg)
    if len(datamodule.dataset("train")) == 0:
        raise ConfigError(
            f"no training windows of {pred.window} frames in {pred.store_dir} "
            f"(predictor.require_dynamic={pred.require_dynamic}): segments are too short or static"
        )

    with tracked_run(cfg, f"train_predictor[{pred.name}]", sweep=sweep) as tracker:
        tracker.set_tag("dynocc.variant", pred.name)
        tracker.set_tag("dynocc.family", pred.family)
        source = mask_source(cfg)
        if source is not None:
            tracker.set_tag("dynocc.mask_source", source)
        tracker.set_tag("dynocc.ego_motion", pred.ego_motion)
        parameters = build_module(cfg, 1).parameter_count
        tracker.log_params({"model.parameters": parameters})
        mode1, val1, seconds1 = _train_mode(
            cfg, 1, datamodule, checkpoint_dir, mlflow_logger(tracker, cfg, "mode1"), init=None
        )
        mode2_path = checkpoint_dir / "mode2.ckpt"
        if pred.mode2.max_epochs > 0:
            mode2, val2, seconds2 = _train_mode(
                cfg, 2, datamodule, checkpoint_dir, mlflow_logger(tracker, cfg, "mode2"), init=mode1
            )
        else:
            _copy_as_mode2(mode1, mode2_path)
            mode2, val2, seconds2 = mode2_path, {"steps": 0}, 0.0
        test1 = _evaluate(cfg, mode1, datamodule)
        # a mode 2 of no epochs holds the mode-1 weights: its test pass would repeat this one
        test2 = _evaluate(cfg, mode2, datamodule) if pred.mode2.max_epochs > 0 else dict(test1)
        result = {
            "name": pred.name,
            "family": pred.family,
            "mask_source": source,
            "ego_motion": pred.ego_motion,
            "parameters": parameters,
            "params_m": round(parameters / 1e6, 4),
            "train_windows": len(datamodule.dataset("train")),
            "mode1": {
                **{k: round(v, 6) for k, v in val1.items()},
                **test1,
                "epochs": pred.mode1.max_epochs,
            },
            "mode2": {
                **{k: round(v, 6) for k, v in val2.items()},
                **test2,
                "epochs": pred.mode2.max_epochs,
            },
            "timings": {"mode1_seconds": round(seconds1, 1), "mode2_seconds": round(seconds2, 1)},
        }
        timings_path = write_metrics(metrics_path, result)
        tracker.log_metrics(
            {
                f"{mode}.{k}": v
                for mode in ("mode1", "mode2")
                for k, v in result[mode].items()
                if isinstance(v, (int, float))
            }
        )
        tracker.log_metrics({f"timings.{k}": v for k, v in result["timings"].items()})
        tracker.log_artifact(metrics_path)
        tracker.log_artifact(timings_path)
        tracker.log_artifact(mode1, "checkpoints")
        tracker.log_artifact(mode2, "checkpoints")
    log.info("predictor %s: mode 1 %s; mode 2 %s", pred.name, result["mode1"], result["mode2"])
    return result
