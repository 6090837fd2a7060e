"""Can a predictor learn motion? Train one from scratch on synthetic scenes of boxes moving at
constant velocity (:mod:`dynocc.data.synthetic_motion`) and score its forecast of held-out
scenes with the project's motion metrics.

:func:`train_on_synthetic` builds a compensated :class:`dynocc.lit.predictor.PredictorModule`
of any registered family, trains it for a number of optimiser steps with its own losses
(``training_step``, i.e. :meth:`PredictorModule.compute_loss` with ``training=True``, and its
Adam optimiser) under a Lightning ``Trainer`` (so that what a family reads of the trainer,
its step count and the total, holds), each step on fresh scenes, then
:func:`score_forecaster` scores the held-out scenes: moving soft-IoU at 1.0 s
(``moving_soft_iou_1s``), over every predicted step (``moving_soft_iou``) and moving MSE
(``moving_mse``), the plug-ins of :mod:`dynocc.metrics.prediction` accumulated by
:class:`dynocc.metrics.OccupancyPredictionMetrics` over a
:func:`dynocc.metrics.context.motion_context`, exactly as the evaluation stage does.

Reference rows (:func:`reference_forecasters`): ``copy`` (the constant-velocity ego copy of
the last observed frame, :class:`dynocc.lit.evaluation.BaselineModule`
``constant_velocity_last_frame``; for a static ego it is the last frame itself) scores near
0 at 1.0 s; ``oracle`` (``constant_velocity_objects_labelled``: every labelled object of the
last observed frame moved by its true velocity) near 1.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, default_collate

from dynocc.data.synthetic_motion import SceneParams, SyntheticMotionDataset
from dynocc.lit.evaluation import BaselineModule, ForecastModule

log = logging.getLogger(__name__)

#: The metrics a learnability run reports, by registered name.
SCORED_METRICS = ("moving_soft_iou_1s", "moving_soft_iou", "moving_mse")
#: Learning-rate decays of :func:`lr_factor`.
LR_DECAYS = ("constant", "cosine")
#: First seed of the held-out scenes (training scenes use seeds below it).
EVAL_SEED = 1_000_000


@dataclass
class LearnabilityResult:
    """One trained (or reference) forecaster's row: ``family``, optimiser ``steps``, training
    ``seconds`` (wall clock, scene generation included), and ``metrics`` (each of
    :data:`SCORED_METRICS` and its standard error ``<name>_se`` over the held-out scenes).
    ``module``: the trained module (not serialised)."""

    family: str
    steps: int
    seconds: float
    metrics: dict[str, float]
    module: Any = field(default=None, repr=False)
    losses: list[float] = field(default_factory=list, repr=False)

    def row(self, **extra: Any) -> dict[str, Any]:
        """A JSON-ready dict of the row (``extra`` keys appended)."""
        values = {
            k: (None if not math.isfinite(v) else round(v, 4)) for k, v in self.metrics.items()
        }
        return {
            "family": self.family,
            "steps": self.steps,
            "seconds": round(self.seconds, 1),
            **values,
            **extra,
        }


def score_forecaster(
    forecaster: ForecastModule, scenes: SyntheticMotionDataset, batch_size: int = 8
) -> dict[str, float]:
    """The :data:`SCORED_METRICS` (and their ``_se``) of ``forecaster``'s forecasts
    (:meth:`ForecastModule.forecast_with_flow`, in eval mode without gradients) of every
    scene of ``scenes``, means over the scenes. The forecaster's ``hparams.observed`` and
    ``resolution_m`` must be the scenes'."""
    from dynocc.metrics import OccupancyPredictionMetrics, prediction_metrics

    observed = int(forecaster.hparams.observed)
    if observed != scenes.params.observed:
        raise ValueError(f"forecaster observes {observed} frames, scenes {scenes.params.observed}")
    metrics = OccupancyPredictionMetrics(
        [m for m in prediction_metrics() if m.name in SCORED_METRICS]
    )
    was_training = forecaster.training
    forecaster.eval()
    with torch.no_grad():
        for batch in DataLoader(scenes, batch_size=batch_size, collate_fn=default_collate):
            future, flow = forecaster.forecast_with_flow(batch)
            context = forecaster.metric_context(batch, flow)
            metrics.update(
                future.float(),
                batch["masses"][:, observed:],
                batch["true_mask"][:, observed:],
                context,
            )
    forecaster.train(was_training)
    summary = metrics.compute()
    out = {}
    for name in SCORED_METRICS:
        out[name] = float(summary[name])
        out[f"{name}_se"] = float(summary[f"{name}_se"])
    return out


def held_out_scenes(count: int = 16, params: SceneParams | None = None) -> SyntheticMotionDataset:
    """The ``count`` held-out scenes from :data:`EVAL_SEED` (disjoint from training's)."""
    return SyntheticMotionDataset(count, seed=EVAL_SEED, params=params)


def reference_forecasters(params: SceneParams | None = None) -> dict[str, ForecastModule]:
    """``{"copy": .., "oracle": ..}`` baselines for scenes of ``params`` (module doc)."""
    params = params or SceneParams()
    common = dict(observed=params.observed, resolution_m=params.resolution_m)
    return {
        "copy": BaselineModule("constant_velocity_last_frame", **common),
        "oracle": BaselineModule(
            "constant_velocity_objects_labelled",
            vacated_masses=(0.0, 0.0),
            free_masses=(0.0, 0.95),
            **common,
        ),
    }


def synthetic_predictor(
    family: str,
    params: SceneParams | None = None,
    network_kwargs: dict | None = None,
    mode: int = 2,
    lr: float = 2e-3,
    **module_kwargs: Any,
):
    """A fresh compensated :class:`dynocc.lit.predictor.PredictorModule` of ``family`` for
    scenes of ``params``, trained with ground-truth masks (the scenes' ``mask``), the
    pipeline's compensated settings (``loss_cells="covered"``, ``footprint="learned"``,
    ``outside_fill="border"``); ``module_kwargs`` override any of its arguments."""
    from dynocc.lit.predictor import PredictorModule

    params = params or SceneParams()
    settings = dict(
        family_name=family,
        network_kwargs=dict(network_kwargs or {}),
        mode=mode,
        observed=params.observed,
        lr=lr,
        ego_motion="compensated",
        loss_cells="covered",
        footprint="learned",
        outside_fill="border",
        mask_source="gt",
        resolution_m=params.resolution_m,
        window=params.window,
        log_figures=False,
        ss_steps=None,
    )
    settings.update(module_kwargs)
    return PredictorModule(**settings)


def train_on_synthetic(
    family: str,
    steps: int,
    network_kwargs: dict | None = None,
    mode: int = 2,
    lr: float = 2e-3,
    batch_size: int = 4,
    params: SceneParams | None = None,
    seed: int = 0,
    eval_scenes: int = 16,
    precision: str = "32-true",
    gradient_clip_val: float = 1.0,
    progress_every: int = 0,
    warmup_steps: int = 0,
    decay: str = "constant",
    final_lr_fraction: float = 0.0,
    betas: tuple[float, float] = (0.9, 0.999),
    **module_kwargs: Any,
) -> LearnabilityResult:
    """Train ``family`` from scratch for ``steps`` optimiser steps of ``batch_size`` fresh
    scenes (seeds ``seed * 10**5 + i``, below :data:`EVAL_SEED` for ``seed < 10``) and score
    ``eval_scenes`` held-out scenes (:func:`held_out_scenes`).

    Args:
        family: a registered predictor family.
        steps: optimiser steps (0: score the untrained model).
        network_kwargs, mode, lr, module_kwargs: of :func:`synthetic_predictor`.
        precision: the Trainer's (``"32-true"`` or ``"bf16-mixed"``,
            :func:`dynocc.lit.precision.resolve_precision` applied).
        gradient_clip_val: gradient norm clip (0: none).
        progress_every: log the step, the elapsed seconds and the loss every this many
            steps (``logging`` INFO of this module; 0: never).
        warmup_steps, decay, final_lr_fraction: the learning-rate schedule
            (:func:`lr_factor`): a linear warm-up over ``warmup_steps``, then ``"constant"``
            or ``"cosine"`` down to ``final_lr_fraction x lr`` at the last step.
        betas: Adam's ``(beta1, beta2)``.

    The result's ``losses`` are the training loss of every optimiser step.

    Torch's global seed is set to ``seed`` first (the network's initialisation).
    """
    import lightning as L

    from dynocc.lit.precision import resolve_precision

    params = params or SceneParams()
    torch.manual_seed(seed)
    losses: list[float] = []
    module = synthetic_predictor(family, params, network_kwargs, mode, lr, **module_kwargs)
    started = time.perf_counter()
    if steps > 0:
        train = SyntheticMotionDataset(steps * batch_size, seed=seed * 100_000, params=params)
        if seed * 100_000 + len(train) > EVAL_SEED:
            raise ValueError("training scenes would overlap the held-out ones")
        trainer = L.Trainer(
            accelerator="cpu",
            devices=1,
            max_steps=steps,
            max_epochs=-1,
            precision=resolve_precision(precision),
            gradient_clip_val=gradient_clip_val or None,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            num_sanity_val_steps=0,
            callbacks=[
                _Schedule(steps, warmup_steps, decay, final_lr_fraction, betas, losses),
                *([_Progress(progress_every, started)] if progress_every else []),
            ],
        )
        loader = DataLoader(train, batch_size=batch_size, collate_fn=default_collate)
        trainer.fit(module, train_dataloaders=loader)
    seconds = time.perf_counter() - started
    metrics = score_forecaster(module, held_out_scenes(eval_scenes, params))
    return LearnabilityResult(family, int(steps), seconds, metrics, module, losses)


def lr_factor(
    step: int, steps: int, warmup_steps: int = 0, decay: str = "constant", final: float = 0.0
) -> float:
    """The learning rate of optimiser step ``step`` (0-based, of ``steps``) as a fraction of
    the base: ``(step + 1) / warmup_steps`` during the warm-up, then 1 (``"constant"``) or a
    half cosine from 1 at the end of the warm-up to ``final`` at the last step
    (``"cosine"``)."""
    if decay not in LR_DECAYS:
        raise ValueError(f"decay must be one of {LR_DECAYS}, got {decay!r}")
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    if decay == "constant":
        return 1.0
    span = max(steps - 1 - warmup_steps, 1)
    progress = min((step - warmup_steps) / span, 1.0)
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * progress))


class _Schedule:
    """A Lightning callback setting every parameter group's learning rate
    (:func:`lr_factor` of the group's initial one) and Adam betas before each optimiser
    step, and appending each step's loss to ``losses``."""

    def __new__(cls, steps, warmup_steps, decay, final, betas, losses: list):
        import lightning as L

        lr_factor(0, steps, warmup_steps, decay, final)  # validates the arguments
        base: list[float] = []

        class Schedule(L.Callback):
            def on_train_batch_start(self, trainer, module, batch, batch_idx):
                groups = trainer.optimizers[0].param_groups
                if not base:
                    base.extend(group["lr"] for group in groups)
                factor = lr_factor(trainer.global_step, steps, warmup_steps, decay, final)
                for group, lr in zip(groups, base):
                    group["lr"] = lr * factor
                    if "betas" in group:
                        group["betas"] = tuple(betas)

            def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
                loss = outputs["loss"] if isinstance(outputs, dict) else outputs
                losses.append(float(loss))

        return Schedule()


class _Progress:
    """A Lightning callback logging every ``every`` optimiser steps (built lazily so that
    importing this module imports no Lightning)."""

    def __new__(cls, every: int, started: float):
        import lightning as L

        class Progress(L.Callback):
            def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx):
                step = trainer.global_step
                if step % every == 0:
                    loss = float(outputs["loss"]) if isinstance(outputs, dict) else float(outputs)
                    elapsed = time.perf_counter() - started
                    log.info("step %d, %.0f s, loss %.4f", step, elapsed, loss)

        return Progress()


def demo_settings(family: str, config: Path | str) -> tuple[dict, dict]:
    """``(network_kwargs, training)`` of ``family`` in a predictor configuration file
    (``networks.<family>`` and ``training.<family>`` of ``conf/predictor/default.yaml``, the
    demo's sizes and the family's own training keys); ``{}`` where it names none."""
    import yaml

    values = yaml.safe_load(Path(config).read_text()) or {}
    networks, training = values.get("networks") or {}, values.get("training") or {}
    return dict(networks.get(family) or {}), dict(training.get(family) or {})


def module_overrides(training: dict, mode: int) -> dict:
    """The :func:`train_on_synthetic` keyword arguments of a family's ``training`` keys
    (:func:`demo_settings`) for ``mode``: its loss weights (the mode's ``full_weight`` where
    it sets one), ``precision`` and the mode's ``lr``; the data keys (crops, window counts) do not apply to synthetic scenes."""
    keys = ("full_weight", "dynamic_weight", "prediction_error", "occupied_weight", "precision")
    out = {key: training[key] for key in keys if key in training}
    settings = training.get(f"mode{mode}") or {}
    if settings.get("lr") is not None:
        out["lr"] = float(settings["lr"])
    if settings.get("full_weight") is not None:  # the mode's own weight replaces the section's
        out["full_weight"] = float(settings["full_weight"])
    return out


__all__ = [
    "EVAL_SEED",
    "LR_DECAYS",
    "SCORED_METRICS",
    "LearnabilityResult",
    "demo_settings",
    "module_overrides",
    "held_out_scenes",
    "lr_factor",
    "reference_forecasters",
    "score_forecaster",
    "synthetic_predictor",
    "train_on_synthetic",
]
