"""Checkpoint and figure plumbing shared by the Lightning modules and the stages."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.loggers import MLFlowLogger


class StageMLFlowLogger(MLFlowLogger):
    """Lightning's MLFlowLogger that prefixes hyper-parameter names too (``<prefix>-<key>``):
    several Lightning fits share one stage's MLflow run, and MLflow refuses to change a logged
    parameter."""

    def log_hyperparams(self, params) -> None:
        if self._prefix:
            params = {
                f"{self._prefix}{self.LOGGER_JOIN_CHAR}{k}": v for k, v in dict(params).items()
            }
        super().log_hyperparams(params)

    def finalize(self, status: str = "success") -> None:
        """Leave the run's status alone: the stage's run outlives each fit and its end
        (FINISHED, FAILED, or KILLED after an interrupt) is set by
        :func:`dynocc.mlflow_runs.stage_run`."""


def update_hyperparameters(checkpoint: Path | str, **values: Any) -> None:
    """Set ``values`` in a Lightning checkpoint's ``hyper_parameters``, atomically (temp file,
    then rename), so that ``load_from_checkpoint`` builds the module with them."""
    checkpoint = Path(checkpoint)
    from dynocc.lit.checkpoints import read_checkpoint, write_checkpoint

    state = read_checkpoint(checkpoint)
    state["hyper_parameters"].update(values)
    write_checkpoint(checkpoint, state)


def mlflow_figure_logger(module: L.LightningModule):
    """The module's ``MLFlowLogger`` when it should log figures now (``hparams.log_figures``,
    rank zero), else None."""
    from lightning.pytorch.loggers import MLFlowLogger

    logger = module.logger
    if not (module.hparams.get("log_figures", True) and isinstance(logger, MLFlowLogger)):
        return None
    return logger if module.trainer.is_global_zero else None


def log_figure(logger, figure, artifact_file: str) -> None:
    """Log a matplotlib figure to the logger's MLflow run and close it."""
    import matplotlib.pyplot as plt

    try:
        logger.experiment.log_figure(logger.run_id, figure, artifact_file)
    finally:
        plt.close(figure)
