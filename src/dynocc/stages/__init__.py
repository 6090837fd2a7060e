"""One ``run(cfg)`` per DVC stage; ``pipelines/<stage>.py`` are thin Hydra apps over these."""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig

from dynocc.errors import ConfigError

if TYPE_CHECKING:
    import lightning

    from dynocc.mlflow_runs import SweepContext


def tracked_run(cfg: DictConfig, stage: str, sweep=None, params: dict | None = None):
    """The MLflow run of one stage execution, configured by ``cfg.tracking``.

    Logs the whole resolved configuration as parameters unless ``params`` is given.
    """
    from omegaconf import OmegaConf

    from dynocc.mlflow_runs import stage_run

    return stage_run(
        stage,
        OmegaConf.to_container(cfg, resolve=True) if params is None else params,
        experiment=cfg.tracking.experiment,
        uri=cfg.tracking.uri,
        sweep=sweep,
        enabled=cfg.tracking.enabled,
    )


def variant_parent(
    cfg: DictConfig,
    section: str,
    variant_keys: tuple[str, ...],
    marker: str,
    name: str,
    tags: dict[str, str],
) -> SweepContext | None:
    """The MLflow parent run shared by every variant of one pipeline run (a ``foreach``
    stage's entries): keyed by the configuration the variants share, i.e. the composed
    config less ``<section>.<key>`` for each of ``variant_keys``, so one ``dvc repro`` gives one
    parent. ``marker``: the file name prefix under ``.dvc/tmp`` that hands the parent's id
    to the other variants. None inside ``dvc exp run``: the variants nest under the
    experiment's own parent, with every other stage of that experiment."""
    from omegaconf import OmegaConf

    from dynocc import io
    from dynocc.mlflow_runs import SweepContext, dvc_sweep_context, repo_root

    if dvc_sweep_context(repo_root()) is not None:
        return None  # inside `dvc exp run`: every stage nests under the experiment's parent
    shared = OmegaConf.to_container(cfg, resolve=True)
    for key in variant_keys:
        shared[section].pop(key, None)
    digest = io.fingerprint(shared)[:12]
    return SweepContext(
        marker=repo_root() / ".dvc" / "tmp" / f"{marker}_{digest}", name=name, tags=tags
    )


def make_trainer(
    cfg: DictConfig, max_epochs: int, logger, callbacks, **overrides
) -> lightning.Trainer:
    """A Lightning Trainer from the ``trainer`` config section."""
    import lightning as L
    import torch

    from dynocc.lit.precision import resolve_precision

    torch.set_num_threads(cfg.trainer.num_threads)
    kwargs = dict(
        accelerator=cfg.trainer.accelerator,
        devices=cfg.trainer.devices,
        num_nodes=cfg.trainer.num_nodes,
        strategy=cfg.trainer.strategy,
        precision=resolve_precision(cfg.trainer.precision, cfg.trainer.accelerator),
        deterministic=cfg.trainer.deterministic,
        log_every_n_steps=cfg.trainer.log_every_n_steps,
        num_sanity_val_steps=cfg.trainer.num_sanity_val_steps,
        max_epochs=max_epochs,
        logger=logger,
        callbacks=callbacks,
        enable_model_summary=False,
    )
    kwargs.update(overrides)
    return L.Trainer(**kwargs)


def training_fingerprint(
    cfg: DictConfig, section: str, ignore: tuple[str, ...], **extra: Any
) -> str:
    """The fingerprint of what a training run of ``cfg[section]`` depends on: that section
    less ``ignore`` (where outputs go, whether to resume), the seed, the ``trainer``
    section, the grid store's identity and ``extra``. A resumable checkpoint carries it, and
    a run resumes only from a checkpoint with the same (:mod:`dynocc.lit.resume`)."""
    from omegaconf import OmegaConf

    from dynocc import io
    from dynocc.stages.preprocess import store_identity

    values = OmegaConf.to_container(cfg[section], resolve=True)
    for key in ignore:
        values.pop(key, None)
    return io.fingerprint(
        {
            section: values,
            "seed": cfg.seed,
            "trainer": OmegaConf.to_container(cfg.trainer, resolve=True),
            "store": store_identity(cfg),
            **extra,
        }
    )


TIMINGS = "timings"


def write_metrics(path: Path, metrics: dict) -> Path:
    """Write a stage's ``metrics`` to ``path`` (a declared DVC metric: the numbers people
    compare) less its ``"timings"``, which go to ``<path's folder>/timings/<path's name>``
    (a plain output: they change with the machine's load on every run). Returns the
    timings file, or ``path`` when there are none."""
    from dynocc import io

    values = dict(metrics)
    timings = values.pop(TIMINGS, None)
    io.write_json(path, values)
    if timings is None:
        return path
    timings_path = path.parent / TIMINGS / path.name
    io.write_json(timings_path, timings)
    return timings_path


def mlflow_logger(tracker, cfg: DictConfig, prefix: str = ""):
    """Lightning's MLFlowLogger attached to the stage's own run (same tags, same parent);
    ``prefix`` is prepended to every metric and hyper-parameter key (``<prefix>-<key>``)."""
    if tracker.client is None:
        return False
    from dynocc.lit.artifacts import StageMLFlowLogger

    return StageMLFlowLogger(
        experiment_name=cfg.tracking.experiment,
        tracking_uri=tracker.uri,
        run_id=tracker.run_id,
        log_model=False,
        prefix=prefix,
    )


def hydra_entry(run: Callable[..., Any], cfg: DictConfig) -> Any:
    """Run a stage from a Hydra app: bad config exits with status 2, bad input data (missing
    or corrupt files, broken frame records) with status 3, a diverged training run (non-finite
    loss; the last good checkpoint is kept) with status 4, an output that cannot be written
    (read-only folder, full disk, a path through a file) with status 5, an MLflow tracking
    server that cannot be reached with status 6, each with a one-line message; Ctrl-C exits
    with status 130 and SIGTERM with 143, the MLflow run (and its parent) marked KILLED.

    In a multirun every job writes its outputs (data, models, metrics, plots) under its own
    Hydra job folder (``outputs/multirun/<date>/<time>/<job>/``), so the jobs of a sweep
    never overwrite each other or the pipeline's DVC outputs; inputs are still read from
    the working directory (the checkout).
    """
    from dynocc.mlflow_runs import OPENED_RUNS, hydra_sweep_context

    OPENED_RUNS.clear()  # a multirun's jobs may share this process
    sweep = hydra_sweep_context()
    output_dir = Path(cfg.paths.output_root)
    if sweep is not None:
        from hydra.core.hydra_config import HydraConfig

        output_dir = Path(HydraConfig.get().runtime.output_dir)
    from dynocc.errors import INPUT_ERRORS, OUTPUT_EXIT_CODE, OutputError, TrackingError
    from dynocc.io import OUTPUT_ERRNOS, WRITE_ONLY_ERRNOS

    try:
        _check_tracking_server(cfg)
        return run(cfg, sweep=sweep, output_dir=output_dir)
    except BaseException as error:
        _after_failure()
        _record_failure(run, cfg, error)
        if isinstance(error, ConfigError):
            print(f"dynocc: configuration error: {error}", file=sys.stderr)
            sys.exit(2)
        if isinstance(error, INPUT_ERRORS):
            print(f"dynocc: input error: {error}", file=sys.stderr)
            sys.exit(3)
        if isinstance(error, FloatingPointError):
            print(f"dynocc: training diverged: {error}", file=sys.stderr)
            sys.exit(4)
        if isinstance(error, OutputError):  # nothing half-written: the old file stays
            print(f"dynocc: output error: {error.strerror}", file=sys.stderr)
            sys.exit(OUTPUT_EXIT_CODE)
        if isinstance(error, OSError) and error.errno in WRITE_ONLY_ERRNOS:
            # a full or read-only disk met by a library's own write (MLflow, Lightning)
            where = f"{error.filename}: " if error.filename else ""
            print(f"dynocc: output error: {where}{OUTPUT_ERRNOS[error.errno]}", file=sys.stderr)
            sys.exit(OUTPUT_EXIT_CODE)
        if isinstance(error, TrackingError):
            print(f"dynocc: tracking error: {error}", file=sys.stderr)
            sys.exit(6)
        if isinstance(error, KeyboardInterrupt):
            print("dynocc: interrupted (SIGINT); the MLflow run is marked KILLED", file=sys.stderr)
            sys.exit(130)
        raise


def _check_tracking_server(cfg: DictConfig) -> None:
    """Fail before the stage does any work when its tracking server cannot be reached."""
    from omegaconf import OmegaConf

    from dynocc.mlflow_runs import check_reachable

    uri = OmegaConf.select(cfg, "tracking.uri", default=None)
    if uri and OmegaConf.select(cfg, "tracking.enabled", default=False):
        check_reachable(str(uri))


def _record_failure(run: Callable[..., Any], cfg: DictConfig, error: BaseException) -> None:
    """A stage that failed before it opened its MLflow run still gets one, FAILED (KILLED
    for an interrupt): :func:`dynocc.mlflow_runs.record_failed_stage`."""
    from dynocc.errors import TrackingError

    if isinstance(error, TrackingError) or (
        isinstance(error, SystemExit) and error.code in (None, 0)
    ):
        return
    try:
        if not cfg.tracking.enabled:
            return
        from dynocc.mlflow_runs import record_failed_stage

        stage = run.__module__.rsplit(".", 1)[-1]
        record_failed_stage(stage, error, cfg.tracking.experiment, cfg.tracking.uri)
    except BaseException as failure:  # never hide the stage's own error
        print(f"dynocc: could not record the failed run in MLflow: {failure}", file=sys.stderr)


def _after_failure() -> None:
    """A stage of ``dvc exp run`` that fails puts ``params.yaml`` back to the composition of
    ``conf/``, so that a later plain ``dvc repro`` never runs the failed experiment's
    parameters (``make restore`` restores the deleted outputs too)."""
    from dynocc.workspace import in_dvc_experiment, restore_params

    if not in_dvc_experiment():
        return
    from dynocc.mlflow_runs import repo_root

    try:
        restore_params(repo_root())
        print(
            "dynocc: params.yaml is the composition of conf/ again; `make restore` restores "
            "the outputs this failed run deleted",
            file=sys.stderr,
        )
    except Exception as failure:  # never hide the stage's own error
        print(f"dynocc: could not restore params.yaml: {failure}", file=sys.stderr)
