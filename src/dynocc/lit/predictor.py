"""Occupancy prediction: sequence windows of eOGMs, the Lightning module and its data module.

Items (one item = one window of ``T`` consecutive frames of one segment)
    * ``masses (T, 2, H, W)`` float32: the stored eOGM ``(m_O, m_F)``.
    * ``mask (T, 1, H, W)`` float32: the mask that splits static / dynamic inputs of the
      double-prong model: the ground-truth ``dynamic_mask`` (``mask_source="gt"``), the
      segmenter's predicted masks (``"predicted"``, read from ``masks_dir``, see
      ``dynocc.stages.generate_masks``), or zeros (``"none"``: everything static).
    * ``true_mask (T, 1, H, W)`` float32: always the ground-truth dynamic mask (dynamic loss
      of mode 2, dynamic metrics).
    * ``poses (T, 4, 4)`` float64: world-from-vehicle poses of the frames (the ego-motion
      compensated baseline uses them).
    * ``segment`` (str, the segment name) and ``start`` (int, first frame of the window).

Windows start every ``stride`` frames (default 1 for ``train``, ``window`` for ``val`` /
``test``: non-overlapping evaluation windows, as the paper's metrics).

Training modes (see ``shared/reference/method.md``, "Double-prong prediction")
    * Mode 1 (t+1): teacher forcing over all ``T`` frames.
        - ``double_prong``: Lotter's layer-0 error loss, time weights ``w_0 = 0``,
          ``w_t = 1 / (T - 1)``: ``loss = sum_t w_t E0_static(t) + dynamic_weight * sum_t w_t
          E0_dynamic(t)`` (batch mean), ``E0`` the mean layer-0 error of
          :class:`dynocc.models.prednet.PredNet` (the "MAE" of the prong's error units).
        - ``prednet``: one prong on all masses, the same layer-0 loss.
        - ``predrnnpp`` / ``mim``: next-frame MSE with full teacher forcing
          (``observed = T - 1``).
    * Mode 2 (recursive fine-tune from mode 1): ``observed`` frames, then the model's own
      predictions are fed back.
        - ``double_prong``: ``loss = full_weight * full + 1 * dynamic``; ``full`` = MAE of the
          fused masses against the target masses over frames ``1 .. T-1``, ``dynamic`` = MAE of
          the dynamic prong output against ``masses * true_mask`` over the same frames.
        - ``prednet``: MAE of its predictions against the targets over frames ``1 .. T-1``.
        - ``predrnnpp`` / ``mim``: the baselines' own protocol under the same two-mode budget:
          free-running after ``observed`` with scheduled sampling during training (the
          probability of feeding the ground-truth frame decays linearly from ``ss_start`` to 0
          over ``ss_steps`` optimiser steps; PredRNN++'s public code decays by 2e-5 per
          iteration, i.e. ``ss_steps = 50000`` from 1.0), MSE loss on frames ``1 .. T-1``.
          Validation / test never teacher-force.

Evaluation (``val`` / ``test``): :meth:`PredictorModule.predict_future` runs free after
``observed`` frames; logged ``{stage}/loss`` (the mode's loss), ``{stage}/mse`` (MSE of the
occupancy probability ``p = 0.5 m_O + 0.5 (1 - m_F)`` over the predicted frames, every cell)
and ``{stage}/dynamic_mse`` (the same with the ground-truth mask applied to both sides).

Non-finite losses raise ``FloatingPointError`` so that a run stops with a clear message (a
checkpoint callback keeps the last good checkpoint).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import Dataset

from dynocc.lit.data import SplitDataModule
from dynocc.models import build
from dynocc.store.grids import StoreError, read_manifest, read_segment_grids

MODELS = ("double_prong", "prednet", "predrnnpp", "mim")
MASK_SOURCES = ("gt", "predicted", "none")
RNN_MODELS = ("predrnnpp", "mim")


# ----------------------------------------------------------------------------- data


def _frame_has_dynamic(path: Path) -> np.ndarray:
    """``(T,)`` bool: frames of a segment file with at least one ground-truth dynamic cell
    (reads only the bit-packed mask)."""
    if not path.exists():
        raise StoreError(f"store file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            packed = data["dynamic_mask"]
    except (OSError, ValueError, KeyError, EOFError) as error:
        raise StoreError(f"store file {path} is incomplete or corrupt: {error}") from error
    return packed.reshape(packed.shape[0], -1).any(axis=1)


def masks_path(masks_dir: Path | str, name: str) -> Path:
    """Predicted-mask file of segment ``name``: ``<masks_dir>/segments/<name>.npz`` (the
    ``generate_masks`` layout), or ``<masks_dir>/<name>.npz`` when given the segments folder."""
    masks_dir = Path(masks_dir)
    nested = masks_dir / "segments" / f"{name}.npz"
    return nested if nested.exists() or not (masks_dir / f"{name}.npz").exists() else masks_dir / f"{name}.npz"


class SequenceDataset(Dataset):
    """Windows of ``window`` frames of the segments of one split (see the module doc).

    Args:
        store_dir: folder holding ``manifest.json`` and the segment files.
        split: ``"train"``, ``"val"`` or ``"test"``.
        window: frames per item ``T``.
        stride: frames between window starts; None: 1 for ``train``, ``window`` otherwise.
        mask_source: ``"gt"``, ``"predicted"`` or ``"none"``.
        masks_dir: the ``generate_masks`` output folder (needed for ``"predicted"``).
        require_dynamic: keep only windows with at least one ground-truth dynamic cell (the
            predecessors' training data).
        max_windows: keep at most this many windows, a seeded random subset (kept in order).
        seed: seed of that subset.
        cache_size: segments kept in memory (least recently used evicted).
        crop_cells: return a random ``crop_cells x crop_cells`` crop of each window (the same
            crop for every frame and channel; drawn from torch's global generator, so seeded
            runs repeat). None: the whole grid. The networks are convolutional, so a model
            trained on crops runs on the whole grid.
    """

    def __init__(
        self,
        store_dir: Path | str,
        split: str,
        window: int = 20,
        stride: int | None = None,
        mask_source: str = "gt",
        masks_dir: Path | str | None = None,
        require_dynamic: bool = False,
        max_windows: int | None = None,
        seed: int = 0,
        cache_size: int = 4,
        crop_cells: int | None = None,
    ):
        if mask_source not in MASK_SOURCES:
            raise ValueError(f"mask_source must be one of {MASK_SOURCES}, got {mask_source!r}")
        if mask_source == "predicted" and masks_dir is None:
            raise ValueError("mask_source='predicted' needs masks_dir")
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self.store_dir = Path(store_dir)
        self.split = split
        self.window = int(window)
        self.stride = int(stride) if stride is not None else (1 if split == "train" else self.window)
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        self.mask_source = mask_source
        self.masks_dir = None if masks_dir is None else Path(masks_dir)
        self.cache_size = max(1, int(cache_size))
        self.crop_cells = None if crop_cells is None else int(crop_cells)
        manifest = read_manifest(self.store_dir / "manifest.json")
        entries = [e for e in manifest["segments"] if e["split"] == split]
        self.files = [self.store_dir / e["file"] for e in entries]
        self.names = [e["name"] for e in entries]
        index: list[tuple[int, int]] = []
        for segment, (entry, path) in enumerate(zip(entries, self.files)):
            frames = int(entry["frames"])
            starts = range(0, frames - self.window + 1, self.stride)
            if require_dynamic:
                dynamic = np.concatenate([[0], np.cumsum(_frame_has_dynamic(path))])
                starts = [s for s in starts if dynamic[s + self.window] > dynamic[s]]
            index.extend((segment, int(s)) for s in starts)
        if max_windows is not None and max_windows < len(index):
            keep = np.sort(np.random.default_rng(seed).choice(len(index), max_windows, replace=False))
            index = [index[i] for i in keep]
        self.index = index
        self._cache: OrderedDict[int, tuple[np.ndarray, ...]] = OrderedDict()

    def __len__(self) -> int:
        return len(self.index)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_cache"] = OrderedDict()
        return state

    def _segment(self, segment: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(eogm (T, 2, H, W) float16, true mask (T, H, W) bool, input mask (T, H, W),
        poses (T, 4, 4))``."""
        if segment in self._cache:
            self._cache.move_to_end(segment)
            return self._cache[segment]
        grids = read_segment_grids(self.files[segment])
        true_mask = grids.dynamic_mask
        if self.mask_source == "gt":
            mask = true_mask
        elif self.mask_source == "none":
            mask = np.zeros_like(true_mask)
        else:
            from dynocc.stages.generate_masks import read_masks

            path = masks_path(self.masks_dir, self.names[segment])
            if not path.exists():
                raise StoreError(f"predicted masks {path} do not exist: run generate_masks first")
            mask, _ = read_masks(path)
            if mask.shape != true_mask.shape:
                raise StoreError(
                    f"predicted masks {path} have shape {mask.shape}, the store {true_mask.shape}"
                )
        self._cache[segment] = (grids.eogm, true_mask, mask, grids.poses)
        while len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return self._cache[segment]

    def __getitem__(self, index: int) -> dict[str, Any]:
        segment, start = self.index[index]
        eogm, true_mask, mask, poses = self._segment(segment)
        frames = slice(start, start + self.window)
        rows = cols = slice(None)
        if self.crop_cells is not None:
            height, width = eogm.shape[-2:]
            if self.crop_cells > min(height, width):
                raise ValueError(f"crop_cells {self.crop_cells} exceeds the {height} x {width} grid")
            top = int(torch.randint(0, height - self.crop_cells + 1, ()))
            left = int(torch.randint(0, width - self.crop_cells + 1, ()))
            rows, cols = slice(top, top + self.crop_cells), slice(left, left + self.crop_cells)
        return {
            "masses": torch.from_numpy(eogm[frames, :, rows, cols].astype(np.float32)),
            "mask": torch.from_numpy(mask[frames, None, rows, cols].astype(np.float32)),
            "true_mask": torch.from_numpy(true_mask[frames, None, rows, cols].astype(np.float32)),
            "poses": torch.from_numpy(np.ascontiguousarray(poses[frames], dtype=np.float64)),
            "segment": self.names[segment],
            "start": start,
        }


class PredictorDataModule(SplitDataModule):
    """Train / val / test :class:`SequenceDataset` s of one store (``predict``: test).

    ``require_dynamic``, ``max_windows`` and ``train_crop_cells`` apply to the training split
    only (evaluation uses whole grids of every non-overlapping window, or a seeded subset of
    ``max_eval_windows``); ``train_stride`` None gives 1 for train.
    """

    def __init__(
        self,
        store_dir: Path | str,
        window: int = 20,
        batch_size: int = 16,
        mask_source: str = "gt",
        masks_dir: Path | str | None = None,
        require_dynamic: bool = True,
        train_stride: int | None = None,
        max_windows: int | None = None,
        max_eval_windows: int | None = None,
        train_crop_cells: int | None = None,
        num_workers: int = 0,
        seed: int = 0,
    ):
        super().__init__()
        self.train_crop_cells = train_crop_cells
        self.store_dir = Path(store_dir)
        self.window = window
        self.batch_size = batch_size
        self.mask_source = mask_source
        self.masks_dir = masks_dir
        self.require_dynamic = require_dynamic
        self.train_stride = train_stride
        self.max_windows = max_windows
        self.max_eval_windows = max_eval_windows
        self.num_workers = num_workers
        self.seed = seed
        self.datasets: dict[str, SequenceDataset] = {}

    def dataset(self, split: str) -> SequenceDataset:
        if split not in self.datasets:
            train = split == "train"
            self.datasets[split] = SequenceDataset(
                self.store_dir,
                split,
                window=self.window,
                stride=self.train_stride if train else None,
                mask_source=self.mask_source,
                masks_dir=self.masks_dir,
                require_dynamic=self.require_dynamic and train,
                max_windows=self.max_windows if train else self.max_eval_windows,
                seed=self.seed,
                crop_cells=self.train_crop_cells if train else None,
            )
        return self.datasets[split]


# ----------------------------------------------------------------------------- losses


def time_weights(length: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """``(T,)`` Lotter's layer-0 time weights: 0 at ``t = 0``, ``1 / (T - 1)`` after."""
    weights = torch.full((length,), 1.0 / (length - 1), device=device, dtype=dtype)
    weights[0] = 0.0
    return weights


def weighted_layer0_loss(errors: torch.Tensor) -> torch.Tensor:
    """Batch mean of ``sum_t w_t E0(t)`` from PredNet ``errors (B, T, L)``."""
    layer0 = errors[..., 0]
    return (layer0 * time_weights(layer0.shape[1], layer0.device, layer0.dtype)).sum(dim=1).mean()


def occupancy_probability(masses: torch.Tensor) -> torch.Tensor:
    """Pignistic ``p = 0.5 m_O + 0.5 (1 - m_F)`` of ``(..., 2, H, W)`` -> ``(..., H, W)``."""
    return 0.5 * masses[..., 0, :, :] + 0.5 * (1.0 - masses[..., 1, :, :])


def count_parameters(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


# ----------------------------------------------------------------------------- module


class OccupancyForecaster(L.LightningModule):
    """Evaluation shared by the learned predictors and the trivial baselines.

    Subclasses implement :meth:`predict_future` and set ``hparams.observed``. ``test_step``
    feeds :class:`dynocc.metrics.OccupancyPredictionMetrics` (MSE, dynamic MSE, Image
    Similarity per window and step); after ``Trainer.test``, :attr:`test_summary` holds its
    ``compute()`` as numpy arrays and :attr:`test_per_sequence` the ``(N, S)`` values.
    """

    def __init__(self) -> None:
        super().__init__()
        from dynocc.metrics import OccupancyPredictionMetrics

        self.test_metrics = OccupancyPredictionMetrics()
        self.test_summary: dict[str, np.ndarray] | None = None
        self.test_per_sequence: dict[str, np.ndarray] | None = None

    def predict_future(self, batch: dict) -> torch.Tensor:
        raise NotImplementedError

    def _forecast_metrics(self, batch: dict, future: torch.Tensor, stage: str, extra: dict | None = None) -> dict:
        k = int(self.hparams.observed)
        predicted = occupancy_probability(future)
        truth = occupancy_probability(batch["masses"][:, k:])
        true_mask = batch["true_mask"][:, k:, 0]
        values = {
            **(extra or {}),
            "mse": (predicted - truth).pow(2).mean(),
            "dynamic_mse": ((predicted - truth) * true_mask).pow(2).mean(),
        }
        if stage == "test":
            self.test_metrics.update(future, batch["masses"][:, k:], true_mask)
        size = batch["masses"].shape[0]
        for key, value in values.items():
            self.log(f"{stage}/{key}", value, batch_size=size, sync_dist=True, prog_bar=key == "mse")
        return values

    def test_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        return self._forecast_metrics(batch, self.predict_future(batch), "test")

    def on_test_epoch_start(self) -> None:
        self.test_metrics.reset()

    def on_test_epoch_end(self) -> None:
        self.test_summary = {k: v.detach().cpu().numpy() for k, v in self.test_metrics.compute().items()}
        self.test_per_sequence = {k: v.detach().cpu().numpy() for k, v in self.test_metrics.per_sequence().items()}
        self.log("test/image_similarity", float(self.test_summary["image_similarity"]), sync_dist=False)


class TrivialForecaster(OccupancyForecaster):
    """The trivial baselines of every table (:mod:`dynocc.metrics.baselines`), as modules
    that ``Trainer.test`` runs like a trained predictor.

    Args:
        kind: ``"last_frame"`` (the last observed eOGM repeated) or
            ``"ego_compensated_last_frame"`` (moved by the known future ego motion).
        observed: observed frames.
        resolution_m: grid resolution, metres.
        ego_x_m, ego_y_m: the ego footprint (vehicle frame, metres) kept in place by the
            ego-compensated baseline.
    """

    KINDS = ("last_frame", "ego_compensated_last_frame")

    def __init__(
        self,
        kind: str,
        observed: int = 5,
        resolution_m: float = 1.0 / 3.0,
        ego_x_m: tuple[float, float] = (-0.8, 4.371),
        ego_y_m: tuple[float, float] = (-1.0, 1.0),
    ):
        super().__init__()
        if kind not in self.KINDS:
            raise ValueError(f"kind must be one of {self.KINDS}, got {kind!r}")
        self.save_hyperparameters()

    def predict_future(self, batch: dict) -> torch.Tensor:
        from dynocc.metrics import ego_compensated_last_frame, last_frame

        masses, k = batch["masses"], int(self.hparams.observed)
        if self.hparams.kind == "last_frame":
            return last_frame(masses, k)
        from dynocc.grids import GridSpec
        from dynocc.grids.raytrace import ego_footprint_mask

        spec = GridSpec(size=masses.shape[-1], resolution_m=self.hparams.resolution_m)
        ego = ego_footprint_mask(spec, tuple(self.hparams.ego_x_m), tuple(self.hparams.ego_y_m))
        return ego_compensated_last_frame(
            masses, batch["poses"], k, self.hparams.resolution_m, ego_mask=ego
        )


class PredictorModule(OccupancyForecaster):
    """Occupancy predictor (double-prong PredNet or a baseline) with the two training modes
    of the module doc. Batches are :class:`SequenceDataset` dicts.

    Args:
        model_name: ``"double_prong"``, ``"prednet"``, ``"predrnnpp"`` or ``"mim"``
            (``dynocc.models.build("predictor", ...)``).
        model_kwargs: keyword arguments of the network.
        mode: 1 (t+1, teacher forcing) or 2 (recursive after ``observed``).
        observed: observed frames (paper: 5 of 20).
        lr: Adam learning rate (paper: 1e-4 in mode 1, 1e-5 in mode 2; chosen by the stage).
        dynamic_weight: weight of the dynamic prong's layer-0 error in mode 1 (paper 10).
        full_weight: weight of the fused-mass MAE in mode 2 (paper 10; the dynamic MAE has 1).
        ss_start, ss_steps: scheduled sampling of the RNN baselines in mode 2 (``ss_steps``
            None: decay to 0 over the whole mode-2 run, ``Trainer.estimated_stepping_batches``).
        num_parameters: ignored (recomputed; stored in ``hparams`` so checkpoints record it).
        mask_source: the mask source the model was trained with (``gt``, ``predicted``,
            ``none``; None for the baselines): recorded so that evaluation feeds the same.
        log_figures: log an example prediction figure (last observed frame, truth and
            prediction at 0.1 / 0.5 / 1.0 / 1.5 s ahead) per validation epoch to an
            ``MLFlowLogger`` (rank zero only).

    Gradient clipping is the Trainer's (``gradient_clip_val``).
    """

    def __init__(
        self,
        model_name: str = "double_prong",
        model_kwargs: dict | None = None,
        mode: int = 1,
        observed: int = 5,
        lr: float = 1e-4,
        dynamic_weight: float = 10.0,
        full_weight: float = 10.0,
        ss_start: float = 1.0,
        ss_steps: int | None = 50000,
        seed: int = 0,
        num_parameters: int | None = None,
        log_figures: bool = True,
        mask_source: str | None = None,
    ):
        super().__init__()
        if model_name not in MODELS:
            raise ValueError(f"model_name must be one of {MODELS}, got {model_name!r}")
        if mode not in (1, 2):
            raise ValueError(f"mode must be 1 or 2, got {mode}")
        if observed < 1:
            raise ValueError(f"observed must be >= 1, got {observed}")
        model_kwargs = dict(model_kwargs or {})
        self.save_hyperparameters()
        self.model = build("predictor", model_name, **model_kwargs)
        self.hparams["model_kwargs"] = model_kwargs
        self.hparams["num_parameters"] = count_parameters(self.model)
        self._ss_generator = torch.Generator().manual_seed(seed)
        self._example: dict[str, np.ndarray] | None = None

    @property
    def is_rnn(self) -> bool:
        return self.hparams.model_name in RNN_MODELS

    def load_model_weights(self, source: dict | Path | str) -> None:
        """Initialise the network from a state dict of the network, or from a
        ``PredictorModule`` checkpoint (e.g. mode 2 from mode 1)."""
        if not isinstance(source, dict):
            checkpoint = torch.load(source, map_location="cpu", weights_only=False)
            source = {
                k.removeprefix("model."): v
                for k, v in checkpoint["state_dict"].items()
                if k.startswith("model.")
            }
        self.model.load_state_dict(source)

    # -- forward

    def teacher_forcing_probability(self) -> float:
        """Scheduled-sampling probability at the current optimiser step (RNN mode 2)."""
        steps = self.hparams.ss_steps
        if steps is None:
            trainer = getattr(self, "_trainer", None)
            total = trainer.estimated_stepping_batches if trainer is not None else float("inf")
            steps = total if math.isfinite(total) else 50000
        steps = max(1, int(steps))
        fraction = max(0.0, 1.0 - self.global_step / steps)
        return float(self.hparams.ss_start) * fraction

    def predict_future(self, batch: dict) -> torch.Tensor:
        """``(B, T - observed, 2, H, W)`` predicted masses of frames ``observed .. T-1``,
        free-running after ``observed`` frames (frames ``>= observed`` are never read)."""
        masses, k = batch["masses"], int(self.hparams.observed)
        name = self.hparams.model_name
        if name == "double_prong":
            return self.model(masses, batch["mask"], observed=k)["fused"][:, k:]
        if name == "prednet":
            return self.model(masses, observed=k)["predictions"][:, k:]
        return self.model(masses, k, None)[:, k - 1 :]

    def compute_loss(self, batch: dict, training: bool = False) -> tuple[torch.Tensor, dict]:
        """``(loss, parts)`` of the mode (see the module doc). ``training``: RNN mode 2 uses
        scheduled sampling; otherwise it never teacher-forces."""
        masses, hp = batch["masses"], self.hparams
        name, k = hp.model_name, int(hp.observed)
        target = masses[:, 1:]
        parts: dict[str, torch.Tensor] = {}
        if name == "double_prong":
            if hp.mode == 1:
                out = self.model(masses, batch["mask"], observed=None)
                parts["static"] = weighted_layer0_loss(out["errors_static"])
                parts["dynamic"] = weighted_layer0_loss(out["errors_dynamic"])
                loss = parts["static"] + hp.dynamic_weight * parts["dynamic"]
            else:
                out = self.model(masses, batch["mask"], observed=k)
                parts["full"] = (out["fused"][:, 1:] - target).abs().mean()
                dynamic_target = target * batch["true_mask"][:, 1:]
                parts["dynamic"] = (out["dynamic"][:, 1:] - dynamic_target).abs().mean()
                loss = hp.full_weight * parts["full"] + parts["dynamic"]
        elif name == "prednet":
            if hp.mode == 1:
                loss = weighted_layer0_loss(self.model(masses, observed=None)["errors"])
            else:
                predictions = self.model(masses, observed=k)["predictions"]
                loss = (predictions[:, 1:] - target).abs().mean()
        else:
            length = masses.shape[1]
            if hp.mode == 1:
                predictions = self.model(masses, length - 1, None)
            else:
                mask = None
                if training:
                    mask = torch.rand(
                        (masses.shape[0], length - 1 - k), generator=self._ss_generator
                    ) < self.teacher_forcing_probability()
                predictions = self.model(masses, k, mask)
            loss = (predictions - target).pow(2).mean()
        return loss, parts

    def _check_finite(self, loss: torch.Tensor, batch: dict, where: str) -> None:
        if not torch.isfinite(loss).all():
            segments = batch.get("segment")
            starts = batch.get("start")
            raise FloatingPointError(
                f"non-finite loss at step {self.global_step} ({where}, loss {loss.item()}, "
                f"segments {segments}, starts {starts.tolist() if torch.is_tensor(starts) else starts}); "
                "stopping: the last good checkpoint is kept"
            )

    # -- steps

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        loss, parts = self.compute_loss(batch, training=True)
        self._check_finite(loss, batch, f"train batch {batch_idx}")
        size = batch["masses"].shape[0]
        self.log("train/loss", loss, prog_bar=True, on_step=True, on_epoch=True, batch_size=size)
        for key, value in parts.items():
            self.log(f"train/{key}", value, on_step=False, on_epoch=True, batch_size=size)
        if self.is_rnn and self.hparams.mode == 2:
            self.log("train/teacher_forcing", self.teacher_forcing_probability(), batch_size=size)
        return loss

    def _evaluate(self, batch: dict, stage: str) -> dict[str, torch.Tensor]:
        loss, _ = self.compute_loss(batch, training=False)
        k = int(self.hparams.observed)
        future = self.predict_future(batch)
        if stage == "val" and self._example is None:
            self._example = {
                "observed": batch["masses"][0, k - 1].detach().cpu().numpy(),
                "truth": batch["masses"][0, k:].detach().cpu().numpy(),
                "predicted": future[0].detach().cpu().numpy(),
            }
        return self._forecast_metrics(batch, future, stage, extra={"loss": loss})

    def validation_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        return self._evaluate(batch, "val")

    def test_step(self, batch: dict, batch_idx: int) -> dict[str, torch.Tensor]:
        return self._evaluate(batch, "test")

    def on_validation_epoch_end(self) -> None:
        if not self.trainer.sanity_checking:
            self._log_figure()
        self._example = None

    def _log_figure(self, frame_seconds: float = 0.1) -> None:
        from dynocc.lit.artifacts import log_figure, mlflow_figure_logger
        from dynocc.viz.grids import eogm_rgb, grid_table

        logger = mlflow_figure_logger(self)
        if logger is None or self._example is None:
            return

        example = self._example
        steps = [s for s in (1, 5, 10, 15) if s <= len(example["truth"])]
        titles = ["last observed"] + [f"+{s * frame_seconds:.1f} s" for s in steps]
        rows = [
            ("ground truth", [eogm_rgb(example["observed"])] + [eogm_rgb(example["truth"][s - 1]) for s in steps]),
            (self.hparams.model_name, [None] + [eogm_rgb(example["predicted"][s - 1]) for s in steps]),
        ]
        figure = grid_table(rows, titles, title=f"mode {self.hparams.mode}, validation epoch {self.current_epoch}")
        log_figure(logger, figure, f"prediction/mode{self.hparams.mode}_val_epoch_{self.current_epoch:03d}.png")

    def predict_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> torch.Tensor:
        return self.predict_future(batch)

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.hparams.lr)


__all__ = [
    "MASK_SOURCES",
    "MODELS",
    "PredictorDataModule",
    "OccupancyForecaster",
    "PredictorModule",
    "SequenceDataset",
    "TrivialForecaster",
    "count_parameters",
    "masks_path",
    "occupancy_probability",
    "time_weights",
    "weighted_layer0_loss",
]
