"""The ``evaluate`` stage: every trained predictor and the trivial baselines on the test split.

Runs each model of ``evaluate.models`` (``<checkpoint_root>/<name>/mode2.ckpt``) and each
baseline of ``evaluate.baselines`` through ``Trainer.test`` on the non-overlapping test
windows (``predictor.window`` frames, ``predictor.observed`` observed), with
:class:`dynocc.metrics.OccupancyPredictionMetrics`. A double prong is fed the mask source
it was trained with (recorded in its checkpoint); a model that reads no mask, and each
baseline, gets none. A model trained with ``ego_motion: compensated`` is evaluated twice
without retraining: with constant-velocity future poses as ``<name>`` and with the recorded
ones as ``<name>_planned``. ``evaluate.models`` defaults to every entry of ``predictors``.
The windows carry the store's motion labels (``sgm``, ``flow``, ``object_id``,
``motion_labels``; :class:`dynocc.lit.predictor_data.SequenceDataset` with ``motion=True``),
from which the motion metrics are computed. ``constant_velocity_objects`` and
``constant_velocity_objects_registered`` move the objects of the predicted masks, so they
read the ``predicted`` masks; ``constant_velocity_objects_labelled``
moves the labelled objects and is skipped (logged, and said in the report) when the store
has no motion labels (:func:`dynocc.store.grids.store_has_motion_labels`).
Every registered prediction metric is computed (:func:`dynocc.metrics.prediction_metrics`,
in its order: ``mse``, ``dynamic_mse``, ``image_similarity``, then any plug-in), with the
options of ``evaluate.metrics`` (e.g. the Image Similarity's ``missing_rule``, default
``reference``, the paper's code; see :mod:`dynocc.metrics.similarity`). Writes:

    metrics/eval.json              model -> params_m, then <metric>, <metric>_se for each
                                   metric (mse, mse_se, dynamic_mse, dynamic_mse_se,
                                   image_similarity, image_similarity_se, then the motion
                                   metrics moving_soft_iou, moving_soft_iou_1s, moving_mse,
                                   occupancy_auc, occupancy_soft_iou, flow_epe; null where a
                                   metric does not apply), latency_ms, test_windows
    metrics/headline.json          the few numbers of ``evaluate.headline`` ({metric:
                                   {column: value}}) and the segmenter's test dynamic IoU
                                   (``seg_iou_dyn``): what ``dvc exp show`` keeps
    plots/eval_by_horizon.json     rows: model, step, seconds and each metric with a value
                                   per step (``per_horizon``; not moving_soft_iou_1s)
    plots/eval_by_horizon/<metric>.json   the same per metric, one column per model (DVC plots)
    plots/eval_by_horizon.png      the curves of the occupancy metrics
    plots/eval_by_horizon_motion.png   the curves of the motion metrics
    reports/results.md             the paper-style table beside the paper's, the motion
                                   table, segmentation IoU, the RGM ablation, curves and
                                   qualitative figures
    reports/figures/*.png          the figures the report shows

``latency_ms``: mean wall time of one 15-step prediction of one window (batch 1,
``torch.inference_mode``, ``trainer.num_threads`` threads, this machine) over
``evaluate.latency_repeats`` runs after one warm-up. The ``*_border_vacated`` baselines
estimate their vacated-footprint masses from at most 256 training windows of
``predictor.store_dir`` (:func:`vacated_baseline_masses`; logged as the MLflow param
``baselines.vacated_masses``). Standard errors are over test windows
(null when there is a single window). Everything is logged to one MLflow run.
The figures and the report are drawn by :mod:`dynocc.report`.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from dynocc import io
from dynocc.baselines import BASELINE_KINDS, OBJECT_BASELINES, baseline_settings
from dynocc.config import validate_config
from dynocc.config.sections_models import headline_metrics
from dynocc.ego_motion import PLANNED_SUFFIX
from dynocc.errors import ConfigError
from dynocc.lit.checkpoints import module_from_checkpoint
from dynocc.lit.evaluation import BaselineModule, ForecastModule
from dynocc.lit.families import check_families
from dynocc.lit.precision import EVALUATION_PRECISION
from dynocc.lit.predictor import PredictorModule
from dynocc.lit.predictor_data import PredictorDataModule
from dynocc.metrics import horizon_seconds, prediction_metrics
from dynocc.mlflow_runs import SweepContext
from dynocc.report import draw_figures, render_report
from dynocc.stages import make_trainer, tracked_run
from dynocc.stages.train_predictor import check_inputs, predictor_datamodule
from dynocc.store.grids import read_manifest, store_has_motion_labels

log = logging.getLogger(__name__)


def _datamodule(
    cfg: DictConfig, mask_source: str | None, verify_files: bool = True
) -> PredictorDataModule:
    pred, ev = cfg.predictor, cfg.evaluate
    check_inputs(cfg, ev.store_dir, ev.masks_dir, mask_source, verify_files)
    return PredictorDataModule(
        ev.store_dir,
        window=pred.window,
        batch_size=ev.batch_size,
        mask_source=mask_source,
        masks_dir=ev.masks_dir,
        require_dynamic=False,
        max_eval_windows=ev.max_test_windows,
        seed=cfg.seed,
        motion=True,
    )


def vacated_baseline_masses(cfg: DictConfig) -> tuple[float, float]:
    """``(m_O, m_F)`` the ``*_border_vacated`` baselines put on the cells the ego leaves:
    the mean of the training windows there, read as ``train_predictor`` reads them for a
    compensated model with ``predictor.footprint: learned`` (the same windows of the
    ``predictor`` section, :meth:`dynocc.lit.predictor_data.SequenceDataset.vacated_footprint_masses`),
    so that the baseline starts where such a model starts and learns nothing more."""
    pred = cfg.predictor
    datamodule = predictor_datamodule(cfg, "none", int(pred.observed) - 1, cache_windows=False)
    dataset = datamodule.dataset("train")
    if len(dataset) == 0:
        raise ConfigError(
            f"the *_border_vacated baselines estimate the vacated footprint from training "
            f"windows, and {pred.store_dir} has no training window of {pred.window} frames"
        )
    masses = dataset.vacated_footprint_masses(int(pred.observed))
    log.info("baselines: the cells the ego leaves take (m_O, m_F) = %s", masses)
    return masses


def check_vacated_start(name: str, module: PredictorModule, vacated: tuple[float, float]) -> bool:
    """Whether a compensated model with ``footprint: learned`` started from the masses the
    ``*_border_vacated`` baselines use; a warning naming both when it did not (a model
    trained on other windows is then compared with another constant)."""
    if not module.compensated or module.hparams.get("footprint", "vacuous") != "learned":
        return True
    start = module.hparams.get("vacated_masses")
    if start is not None and np.allclose(start, vacated, atol=1e-6):
        return True
    log.warning(
        "%s started its vacated footprint from %s, the *_border_vacated baselines use %s "
        "(estimated from other training windows): the comparison is not of one constant",
        name,
        start,
        vacated,
    )
    return False


def _load_model(cfg: DictConfig, name: str) -> tuple[PredictorModule, str | None]:
    checkpoint = Path(cfg.evaluate.checkpoint_root) / name / "mode2.ckpt"
    if not checkpoint.exists():
        raise ConfigError(
            f"evaluate.models lists {name!r} but {checkpoint} does not exist: run train_predictor first"
        )
    module = module_from_checkpoint(PredictorModule, checkpoint)
    if int(module.hparams.observed) != cfg.predictor.observed:
        raise ConfigError(
            f"{checkpoint} observes {module.hparams.observed} frames, predictor.observed is {cfg.predictor.observed}"
        )
    return module, module.hparams.get("mask_source")


def baseline_module(
    cfg: DictConfig, name: str, vacated: tuple[float, float] | None = None
) -> BaselineModule:
    """The rule ``name`` of ``evaluate.baselines`` as evaluate scores it; ``vacated``: the
    masses of the cells a vacated baseline leaves (:func:`vacated_baseline_masses`, needed
    by those baselines only)."""
    if baseline_settings(name)[2] and vacated is None:
        vacated = vacated_baseline_masses(cfg)
    return BaselineModule(
        name,
        observed=cfg.predictor.observed,
        resolution_m=cfg.grid.resolution_m,
        ego_x_m=tuple(cfg.grid.ego_footprint_x_m),
        ego_y_m=tuple(cfg.grid.ego_footprint_y_m),
        vacated_masses=vacated if baseline_settings(name)[2] else None,
        # the cells a moving object leaves: a free cell's masses
        free_masses=(0.0, float(cfg.preprocess.free_mass)) if name in OBJECT_BASELINES else None,
    )


def _latency_ms(module: ForecastModule, batch: dict, repeats: int) -> float:
    module.eval()
    with torch.inference_mode():
        module.predict_future(batch)  # warm-up
        started = time.perf_counter()
        for _ in range(repeats):
            module.predict_future(batch)
    return (time.perf_counter() - started) * 1e3 / repeats


def _first_item(datamodule: PredictorDataModule, index: int = 0) -> dict:
    item = datamodule.dataset("test")[index]
    return {k: (v[None] if torch.is_tensor(v) else [v]) for k, v in item.items()}


def _finite(value: float) -> float | None:
    return None if value is None or not math.isfinite(float(value)) else float(value)


def _summary_row(module: ForecastModule, params: int, latency: float) -> dict:
    s = module.test_summary
    row = {"params_m": round(params / 1e6, 4)}
    for name in module.test_metrics.names:
        row[name] = _finite(round(float(s[name]), 7))
        row[f"{name}_se"] = _finite(round(float(s[f"{name}_se"]), 7))
    row["latency_ms"] = round(latency, 2)
    row["test_windows"] = int(s["num_sequences"])
    return row


def headline_rows(cfg: DictConfig) -> set[str]:
    """Every row a run of this configuration's ``predictors`` table can have."""
    names = set(cfg.predictors) | set(BASELINE_KINDS)
    return names | {n + PLANNED_SUFFIX for n in cfg.predictors}


def check_headline(spec: dict, rows: set[str]) -> None:
    """ConfigError for a row of ``evaluate.headline`` that no run can have (a misspelling)."""
    unknown = sorted({row for columns in spec.values() for row in columns.values()} - rows)
    if unknown:
        raise ConfigError(
            f"evaluate.headline names rows {unknown} that are neither predictors nor "
            f"baselines: {sorted(rows)}"
        )


def headline(spec: dict, results: dict, segmenter_metrics: Path) -> dict:
    """``metrics/headline.json`` from ``evaluate.headline`` ({metric short name: {column:
    row of results}}) and the results rows; a row this run did not evaluate, or whose value
    is null (a metric that does not apply, e.g. the moving soft-IoU at 1 s of windows that
    predict less than 1 s), is left out.
    ``seg_iou_dyn`` is the segmenter's test dynamic IoU (occupied cells) when its metrics
    file exists."""
    out: dict = {}
    fields = headline_metrics()
    for short, columns in spec.items():
        field_name = fields[short]
        values = {
            column: results[row][field_name]
            for column, row in columns.items()
            if row in results and results[row].get(field_name) is not None
        }
        if values:
            out[short] = values
    try:
        out["seg_iou_dyn"] = json.loads(segmenter_metrics.read_text())["iou_dynamic"]
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return out


#: The baseline that needs the store's motion labels (labelled boxes and their flow).
LABELLED_BASELINE = "constant_velocity_objects_labelled"


def runnable_baselines(baselines, motion_labels: bool) -> tuple[list[str], list[str]]:
    """``(run, skipped)``: the baselines of ``baselines`` in their order, without the
    labelled object baseline when the store has no motion labels (``motion_labels``
    False), which goes to ``skipped``."""
    skipped = [b for b in baselines if b == LABELLED_BASELINE and not motion_labels]
    return [b for b in baselines if b not in skipped], skipped


def _most_dynamic_window(datamodule: PredictorDataModule, observed: int) -> int:
    dataset = datamodule.dataset("test")
    counts = [float(dataset[i]["true_mask"][observed:].sum()) for i in range(len(dataset))]
    return int(np.argmax(counts))


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    cfg = validate_config(cfg)
    check_families(cfg)
    ev, pred = cfg.evaluate, cfg.predictor
    check_headline(ev.headline, headline_rows(cfg))
    metric_options = OmegaConf.to_container(ev.metrics, resolve=True)
    # the metrics with a value per step ahead (the curves; not moving_soft_iou_1s)
    metric_names = [m.name for m in prediction_metrics(metric_options) if m.per_horizon]
    torch.manual_seed(cfg.seed)
    observed = pred.observed
    steps = pred.window - observed
    seconds = horizon_seconds(steps).tolist()
    results: dict[str, dict] = {}
    curves: list[dict] = []
    examples: dict[str, np.ndarray] = {}
    trainer = make_trainer(
        cfg, 1, False, [], enable_progress_bar=False, precision=EVALUATION_PRECISION
    )

    datamodules: dict[str, PredictorDataModule] = {}

    def datamodule_for(mask_source: str | None) -> PredictorDataModule:
        mask_source = mask_source or "none"  # a model that reads no mask gets the all-static one
        if mask_source not in datamodules:  # the store's files are verified once
            datamodules[mask_source] = _datamodule(cfg, mask_source, not datamodules)
            if len(datamodules[mask_source].dataset("test")) == 0:
                raise ConfigError(f"no test windows of {pred.window} frames in {ev.store_dir}")
        return datamodules[mask_source]

    reference = datamodule_for("gt")
    example_index = _most_dynamic_window(reference, observed)
    example = _first_item(reference, example_index)
    examples["ground truth"] = example["masses"][0].numpy()
    examples["true moving"] = example["true_mask"][0][:, 0].numpy() > 0.5  # (T, H, W)
    motion_labels = store_has_motion_labels(read_manifest(Path(ev.store_dir) / "manifest.json"))
    baselines, skipped = runnable_baselines(ev.baselines, motion_labels)
    for name in skipped:
        log.info(
            "evaluate: %s skipped: the store %s has no motion labels (labelled boxes)",
            name,
            ev.store_dir,
        )

    # (name, module, mask source, parameters, future pose source of a compensated model)
    entries: list[tuple[str, ForecastModule, str | None, int, str | None]] = []
    families: dict[str, str] = {}  # learned row -> its family, for the figures
    for name in ev.models:
        module, mask_source = _load_model(cfg, name)
        families[name] = families[name + PLANNED_SUFFIX] = module.hparams.family_name
        if module.compensated:  # the same weights under both pose sources
            entries.append((name, module, mask_source, module.parameter_count, "constant_velocity"))
            entries.append(
                (name + PLANNED_SUFFIX, module, mask_source, module.parameter_count, "recorded")
            )
        else:
            entries.append((name, module, mask_source, module.parameter_count, None))
    vacated = None
    for name in baselines:
        if baseline_settings(name)[2] and vacated is None:
            vacated = vacated_baseline_masses(cfg)
        module = baseline_module(cfg, name, vacated)
        entries.append((name, module, module.mask_source, 0, None))
    if vacated is not None:
        for name, module, *_ in entries:
            if isinstance(module, PredictorModule):
                check_vacated_start(name, module, vacated)

    with tracked_run(cfg, "evaluate", sweep=sweep) as tracker:  # the whole configuration
        if vacated is not None:
            tracker.log_params({"baselines.vacated_masses": list(vacated)})
        for name, module, mask_source, params, pose_source in entries:
            if pose_source is not None:
                module.future_pose_source = pose_source
            module.use_metrics(metric_options)
            if isinstance(module, PredictorModule):
                module.score_training_loss = False  # the forecast's metrics only
            datamodule = datamodule_for(mask_source)
            trainer.test(module, datamodule=datamodule, verbose=False)
            latency = _latency_ms(module, _first_item(datamodule), ev.latency_repeats)
            results[name] = _summary_row(module, params, latency)
            summary = module.test_summary
            for step in range(steps):
                curves.append(
                    {
                        "model": name,
                        "step": step + 1,
                        "seconds": round(seconds[step], 2),
                        **{
                            m: _finite(round(float(summary[f"{m}_per_step"][step]), 7))
                            for m in metric_names
                        },
                    }
                )
            with torch.inference_mode():
                examples[name] = module.predict_future(_first_item(datamodule, example_index))[
                    0
                ].numpy()
            log.info("evaluate %s: %s", name, results[name])
            tracker.log_metrics(
                {f"{name}.{k}": v for k, v in results[name].items() if v is not None}
            )

        metrics_path = output_dir / cfg.paths.metrics / "eval.json"
        plots_dir = output_dir / cfg.paths.plots
        io.write_json(metrics_path, results)
        io.write_json(
            output_dir / cfg.paths.metrics / "headline.json",
            headline(ev.headline, results, Path(cfg.paths.metrics) / "segmenter.json"),
        )
        io.write_json(plots_dir / "eval_by_horizon.json", curves)
        for metric in metric_names:
            wide = [
                {
                    "step": s + 1,
                    "seconds": round(seconds[s], 2),
                    **{r["model"]: r[metric] for r in curves if r["step"] == s + 1},
                }
                for s in range(steps)
            ]
            io.write_json(plots_dir / "eval_by_horizon" / f"{metric}.json", wide)
        report = output_dir / ev.report_path
        figures = draw_figures(
            plots_dir, report.parent / "figures", results, curves, examples, observed, families
        )
        # The other stages' metrics are inputs: read from the checkout.
        page = render_report(
            cfg, results, figures, report.parent, Path("."), curves, motion_labels, skipped
        )
        io.write_text(report, page)
        for path in (metrics_path, plots_dir / "eval_by_horizon.json", report):
            tracker.log_artifact(path)
        for path in figures.values():
            tracker.log_artifact(path, "figures")
    return results
