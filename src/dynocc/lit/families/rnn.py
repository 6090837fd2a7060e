"""PredRNN++ and MIM as baseline families, under the two-mode budget with their own protocol.

Mode 1: next-frame MSE with full teacher forcing (``observed = T - 1``).
Mode 2: free-running after ``observed`` with scheduled sampling during training: the
probability of feeding the ground-truth frame decays linearly from ``ss_start`` to 0 over
``ss_steps`` optimiser steps (None: the whole mode-2 run, ``Trainer.estimated_stepping_batches``;
PredRNN++'s public code decays by 2e-5 per iteration, i.e. ``ss_steps = 50000`` from 1.0);
MSE loss on frames ``1 .. T-1``. Validation and test never teacher-force.
"""

from __future__ import annotations

import math

import torch

from dynocc.lit.families._base import Batch, LossParts, PredictorFamily, loss_cells
from dynocc.registry import register

# Steps of the decay when neither ss_steps nor a trainer's step count is known.
DEFAULT_SS_STEPS = 50000


class RecurrentFamily(PredictorFamily):
    """Shared by the patch-recurrent predictors (``forward(frames, observed,
    teacher_forcing_mask) -> (B, T - 1, C, H, W)``, predictions of frames ``1 .. T-1``)."""

    def teacher_forcing_probability(self, module) -> float:
        """Scheduled-sampling probability at the module's current optimiser step."""
        steps = self.hparams.ss_steps
        if steps is None:
            trainer = getattr(module, "_trainer", None)
            total = trainer.estimated_stepping_batches if trainer is not None else float("inf")
            steps = total if math.isfinite(total) else DEFAULT_SS_STEPS
        steps = max(1, int(steps))
        fraction = max(0.0, 1.0 - module.global_step / steps)
        return float(self.hparams.ss_start) * fraction

    def predict_future(self, module, batch: Batch) -> torch.Tensor:
        k = int(self.hparams.observed)
        return module.residual_output(
            module.model(batch["masses"], k, None)[:, k - 1 :], batch, k, k
        )

    def mode1_loss(self, module, batch: Batch) -> tuple[torch.Tensor, LossParts]:
        masses = batch["masses"]
        observed = masses.shape[1] - 1
        predictions = module.model(masses, observed, None)
        predictions = module.residual_output(predictions, batch, 1, observed)
        return self.error(predictions, masses[:, 1:], "square", loss_cells(batch)), {}

    def mode2_loss(self, module, batch: Batch, training: bool) -> tuple[torch.Tensor, LossParts]:
        masses, k = batch["masses"], int(self.hparams.observed)
        mask = None
        if training:
            # Seeded by the step, so a resumed run draws what an uninterrupted one would.
            step = int(module.global_step)
            generator = torch.Generator().manual_seed(int(self.hparams.seed) * 1_000_003 + step)
            draws = torch.rand((masses.shape[0], masses.shape[1] - 1 - k), generator=generator)
            mask = draws < self.teacher_forcing_probability(module)
        predictions = module.residual_output(module.model(masses, k, mask), batch, 1, k)
        return self.error(predictions, masses[:, 1:], "square", loss_cells(batch)), {}

    def training_logs(self, module) -> dict[str, float]:
        if self.hparams.mode != 2:
            return {}
        return {"teacher_forcing": self.teacher_forcing_probability(module)}


@register("family", "predrnnpp")
class PredRNNppFamily(RecurrentFamily):
    network = "predrnnpp"


@register("family", "mim")
class MIMFamily(RecurrentFamily):
    network = "mim"


__all__ = ["DEFAULT_SS_STEPS", "MIMFamily", "PredRNNppFamily", "RecurrentFamily"]
