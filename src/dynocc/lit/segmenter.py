"""Static/dynamic segmentation of sensor grids: data, Lightning module, threshold baseline.

Inputs and labels (one item = one frame of one segment of the preprocessed store)
    * input ``(C, H, W)`` float32, ``C = 4 + K``: the SGM one-hot in ``Cell`` order
      (occluded, free, occupied, ego), then one RGM channel (0/1) per requested offset, in the
      order requested. Frames where any requested RGM is invalid (``rgm_valid`` False: the
      first ``k`` frames of a segment) are skipped.
    * target ``(H, W)`` int64: ``dynamic_mask`` (1 dynamic, 0 static).
    * valid ``(H, W)`` bool: the OCCUPIED cells.

Decision: occupied cells only
    The ground truth marks only occupied cells as dynamic (occupied cells hit by points of
    dynamic boxes), so a free, occluded or ego cell is static by construction. The losses are
    computed over occupied cells only (the other cells are ignored), and at prediction time
    every non-occupied cell is forced static. Metrics are reported over occupied cells
    (``iou_dynamic`` ...) and over all cells with that forcing (``iou_dynamic_all_cells`` ...).
    Dynamic IoU is the same in both scopes when the ground truth is occupied-only (the extra
    cells are true negatives); the static IoU and precision/recall of all cells differ.

Metric definitions (accumulated over every cell of a split, not averaged per frame)
    ``iou_c = TP_c / (TP_c + FP_c + FN_c)`` for c in {static, dynamic}, ``iou_mean`` their mean,
    ``precision_dynamic = TP / (TP + FP)``, ``recall_dynamic = TP / (TP + FN)``; 0 where the
    denominator is 0 (torchmetrics' ``zero_division=0``).

Augmentation (training only)
    A random rotation by a multiple of 90 degrees and a random left/right mirror (flip of the
    columns), the same for every channel, the target and the mask. Together they draw
    uniformly from the 8 symmetries of the square. A mirror turns the scene into its mirror
    image (left-hand traffic); that is harmless for a per-cell static/dynamic decision.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset
from torchmetrics.classification import BinaryPrecision, BinaryRecall, MulticlassJaccardIndex

from dynocc.grids import Cell
from dynocc.lit.data import SplitDataModule
from dynocc.lit.losses import inverse_frequency_weights, lovasz_softmax, masked_cross_entropy
from dynocc.models import build_segmenter
from dynocc.store.grids import SegmentGrids, StoreError, read_manifest, read_segment_grids

NUM_SGM_CLASSES = len(Cell)
METRIC_NAMES = ("iou_static", "iou_dynamic", "iou_mean", "precision_dynamic", "recall_dynamic")
ALL_CELLS_SUFFIX = "_all_cells"


# ----------------------------------------------------------------------------- metrics


def confusion_counts(pred, target, valid=None) -> np.ndarray:
    """``[TP, FP, FN, TN]`` (int64) of the dynamic class over the ``valid`` cells.

    ``pred``, ``target``, ``valid``: bool arrays of one shape (numpy or torch).
    """
    pred, target = _as_bool(pred), _as_bool(target)
    if valid is not None:
        valid = _as_bool(valid)
        pred, target = pred[valid], target[valid]
    tp = int(np.count_nonzero(pred & target))
    fp = int(np.count_nonzero(pred & ~target))
    fn = int(np.count_nonzero(~pred & target))
    tn = int(pred.size - tp - fp - fn)
    return np.array([tp, fp, fn, tn], dtype=np.int64)


def metrics_from_counts(counts) -> dict[str, float]:
    """Metric dict (``METRIC_NAMES``) from ``[TP, FP, FN, TN]`` of the dynamic class."""
    tp, fp, fn, tn = (int(v) for v in counts)

    def ratio(num: int, den: int) -> float:
        return num / den if den > 0 else 0.0

    iou_dynamic = ratio(tp, tp + fp + fn)
    iou_static = ratio(tn, tn + fn + fp)  # static TP = TN, static FP = FN, static FN = FP
    return {
        "iou_static": iou_static,
        "iou_dynamic": iou_dynamic,
        "iou_mean": (iou_static + iou_dynamic) / 2.0,
        "precision_dynamic": ratio(tp, tp + fp),
        "recall_dynamic": ratio(tp, tp + fn),
    }


def segmentation_metrics(pred, target, valid=None) -> dict[str, float]:
    """IoU (static, dynamic, mean), dynamic precision and recall over the ``valid`` cells.

    ``pred``: predicted dynamic cells, ``target``: true dynamic cells, ``valid``: cells to
    score (None: all); bool arrays of one shape, e.g. ``(N, H, W)``.
    """
    return metrics_from_counts(confusion_counts(pred, target, valid))


def best_threshold(
    probability, target, valid=None, bins: int = 200, lowest: float = 0.05, highest: float = 0.95
) -> tuple[float, float]:
    """``(threshold, iou_dynamic)``: the decision threshold on the dynamic probability that
    maximises dynamic IoU of ``probability > threshold`` against ``target`` over the ``valid``
    cells, searched on a ``bins``-step grid over ``[lowest, highest]``.

    Vectorised: with the probabilities of positives and negatives sorted, the positives
    above each candidate give TP, the negatives above it FP, the positives at or below it FN.
    Ties go to the lowest threshold. No dynamic cell: ``(0.5, 0.0)``.
    """
    probability = np.asarray(_as_numpy(probability), np.float64)
    target = _as_bool(target)
    if valid is not None:
        keep = _as_bool(valid)
        probability, target = probability[keep], target[keep]
    if not target.any():
        return 0.5, 0.0
    edges = np.linspace(lowest, highest, bins + 1)
    positives = np.sort(probability[target])
    negatives = np.sort(probability[~target])
    tp = positives.size - np.searchsorted(positives, edges, side="right")
    fp = negatives.size - np.searchsorted(negatives, edges, side="right")
    fn = positives.size - tp
    iou = tp / np.maximum(tp + fp + fn, 1)
    best = int(np.argmax(iou))
    return float(edges[best]), float(iou[best])


def calibrate_threshold(trainer: L.Trainer, module: SegmenterModule, loader) -> tuple[float, float]:
    """Run ``module`` over ``loader`` (dataset dicts, e.g. the validation split) and return
    :func:`best_threshold` over its occupied cells."""
    batches = trainer.predict(module, loader)
    probability = torch.cat([b["probability"] for b in batches]).numpy()
    target = torch.cat([b["target"] for b in batches]).numpy()
    valid = torch.cat([b["valid"] for b in batches]).numpy()
    return best_threshold(probability, target, valid)


def _as_bool(array) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    return np.asarray(array).astype(bool, copy=False)


# ----------------------------------------------------------------------------- baseline


def dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    """Binary dilation of ``(..., H, W)`` bool by a ``(2 cells + 1)`` square (Chebyshev ball)."""
    mask = np.asarray(mask, dtype=bool)
    if cells <= 0:
        return mask
    for axis in (-2, -1):  # the square structuring element is separable
        pad = [(0, 0)] * mask.ndim
        pad[axis] = (cells, cells)
        padded = np.pad(mask, pad)
        length = mask.shape[axis]
        grown = np.zeros_like(mask)
        for shift in range(2 * cells + 1):
            grown |= np.take(padded, np.arange(shift, shift + length), axis=axis)
        mask = grown
    return mask


def rgm_threshold_masks(sgm, rgm_channels, dilation: int = 0) -> np.ndarray:
    """Non-learned baseline: dynamic = OCCUPIED and any RGM channel is 1 (after dilation).

    Args:
        sgm: ``(..., H, W)`` uint8 ``Cell`` classes.
        rgm_channels: ``(..., K, H, W)`` 0/1 residual maps (K >= 1).
        dilation: grow each RGM by this many cells (square neighbourhood) first.

    Returns:
        ``(..., H, W)`` bool dynamic mask.
    """
    sgm = _as_numpy(sgm)
    changed = _as_numpy(rgm_channels) > 0
    if changed.ndim < 3 or changed.shape[-2:] != sgm.shape[-2:]:
        raise ValueError(f"rgm_channels {changed.shape} must be (..., K, H, W) for sgm {sgm.shape}")
    changed = dilate(changed, dilation).any(axis=-3)
    return changed & (sgm == Cell.OCCUPIED)


def threshold_baseline_metrics(
    store_dir: Path | str,
    split: str,
    rgm_offsets: list[int],
    dilation: int = 0,
    max_frames: int | None = None,
    seed: int = 0,
) -> dict[str, float]:
    """Metrics of :func:`rgm_threshold_masks` over the frames of ``split`` that the segmenter
    sees (same frame selection as :class:`SegmentationDataset`). Keys: ``METRIC_NAMES`` over
    occupied cells, and the same with ``_all_cells`` over all cells."""
    if not rgm_offsets:
        raise ValueError("the threshold baseline needs at least one RGM offset")
    dataset = SegmentationDataset(store_dir, split, rgm_offsets, max_frames=max_frames, seed=seed)
    occupied_counts = np.zeros(4, dtype=np.int64)
    all_counts = np.zeros(4, dtype=np.int64)
    for index in range(len(dataset)):
        sgm, rgm, dynamic = dataset.frame_arrays(index)
        pred = rgm_threshold_masks(sgm, rgm, dilation)
        occupied_counts += confusion_counts(pred, dynamic, sgm == Cell.OCCUPIED)
        all_counts += confusion_counts(pred, dynamic)
    return _merge_scopes(metrics_from_counts(occupied_counts), metrics_from_counts(all_counts))


def _merge_scopes(occupied: dict[str, float], all_cells: dict[str, float]) -> dict[str, float]:
    return {**occupied, **{f"{k}{ALL_CELLS_SUFFIX}": v for k, v in all_cells.items()}}


def _as_numpy(array) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        return array.detach().cpu().numpy()
    return np.asarray(array)


# ----------------------------------------------------------------------------- data


def encode_input(sgm: np.ndarray, rgm: np.ndarray) -> np.ndarray:
    """Network input from ``sgm (..., H, W)`` uint8 and ``rgm (..., K, H, W)``:
    ``(..., 4 + K, H, W)`` float32, the SGM one-hot (``Cell`` order) then the RGM channels."""
    sgm = np.asarray(sgm)
    one_hot = sgm[..., None, :, :] == np.arange(NUM_SGM_CLASSES, dtype=sgm.dtype)[:, None, None]
    return np.concatenate((one_hot.astype(np.float32), np.asarray(rgm, dtype=np.float32)), axis=-3)


def select_offsets(grids: SegmentGrids, rgm_offsets: list[int]) -> list[int]:
    """Indices into ``grids.rgm_offsets`` of the requested offsets; StoreError if missing."""
    stored = [int(k) for k in np.asarray(grids.rgm_offsets)]
    return _offset_indices(stored, rgm_offsets, grids.name)


def segment_inputs(grids: SegmentGrids, rgm_offsets: list[int]) -> np.ndarray:
    """Inputs ``(T, 4 + K, H, W)`` float32 for every frame of a segment, for prediction.

    Frames whose RGM is invalid get the stored (all-zero) RGM: the network then sees "no
    change", the same as the threshold baseline.
    """
    idx = select_offsets(grids, rgm_offsets)
    return encode_input(grids.sgm, grids.rgm[:, idx])


def _offset_indices(stored: list[int], requested: list[int], where: str) -> list[int]:
    missing = [k for k in requested if k not in stored]
    if missing:
        raise StoreError(f"{where}: RGM offsets {missing} not in the store (it holds {stored})")
    return [stored.index(k) for k in requested]


def _read_arrays(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read only ``keys`` from a segment file (``write_segment_grids`` stores one array per
    ``SegmentGrids`` field), without decompressing the large grids."""
    if not path.exists():
        raise StoreError(f"store file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {key: data[key] for key in keys}
    except (OSError, ValueError, KeyError, EOFError) as error:
        raise StoreError(f"store file {path} is incomplete or corrupt: {error}") from error


class SegmentationDataset(Dataset):
    """Frames of the segments of one split of a grid store, as described in the module doc.

    Items are dicts: ``input (C, H, W)`` float32, ``target (H, W)`` int64, ``valid (H, W)``
    bool (occupied), ``segment`` and ``frame`` (int, indices into the manifest's segments of
    this split and into the segment's frames).

    Segment files are read on first use and cached per process (each DataLoader worker has
    its own copy; the cache is not pickled). Only the SGM, the requested RGM channels and the
    dynamic mask are kept: ``T * H * W * (2 + K)`` bytes per segment.

    Args:
        store_dir: folder holding ``manifest.json`` and the segment files.
        split: ``"train"``, ``"val"`` or ``"test"``.
        rgm_offsets: RGM offsets (frames) to feed, each one channel; ``[]`` for none.
        augment: random 90-degree rotations and mirrors (see module doc).
        max_frames: keep at most this many frames, drawn without replacement with ``seed``.
        seed: seed of that draw.
    """

    def __init__(
        self,
        store_dir: Path | str,
        split: str,
        rgm_offsets: list[int],
        augment: bool = False,
        max_frames: int | None = None,
        seed: int = 0,
    ):
        self.store_dir = Path(store_dir)
        self.split = split
        self.rgm_offsets = [int(k) for k in rgm_offsets]
        self.augment = augment
        manifest = read_manifest(self.store_dir / "manifest.json")
        self.files = [
            self.store_dir / e["file"] for e in manifest["segments"] if e["split"] == split
        ]
        self.names = [e["name"] for e in manifest["segments"] if e["split"] == split]
        self.offset_indices: list[list[int]] = []
        index: list[tuple[int, int]] = []
        for segment, path in enumerate(self.files):
            arrays = _read_arrays(path, ("rgm_offsets", "rgm_valid"))
            stored = [int(k) for k in arrays["rgm_offsets"]]
            idx = _offset_indices(stored, self.rgm_offsets, str(path))
            self.offset_indices.append(idx)
            usable = arrays["rgm_valid"][:, idx].all(axis=1)
            index.extend((segment, int(t)) for t in np.flatnonzero(usable))
        if max_frames is not None and max_frames < len(index):
            keep = np.sort(
                np.random.default_rng(seed).choice(len(index), max_frames, replace=False)
            )
            index = [index[i] for i in keep]
        self.index = index
        self._cache: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    @property
    def in_channels(self) -> int:
        return NUM_SGM_CLASSES + len(self.rgm_offsets)

    def __len__(self) -> int:
        return len(self.index)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_cache"] = {}
        return state

    def _segment(self, segment: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if segment not in self._cache:
            grids = read_segment_grids(self.files[segment])
            rgm = np.ascontiguousarray(grids.rgm[:, self.offset_indices[segment]])
            self._cache[segment] = (grids.sgm, rgm, grids.dynamic_mask)
        return self._cache[segment]

    def frame_arrays(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw ``sgm (H, W)`` uint8, ``rgm (K, H, W)`` uint8, ``dynamic (H, W)`` bool."""
        segment, frame = self.index[index]
        sgm, rgm, dynamic = self._segment(segment)
        return sgm[frame], rgm[frame], dynamic[frame]

    def __getitem__(self, index: int) -> dict[str, Any]:
        sgm, rgm, dynamic = self.frame_arrays(index)
        inputs = encode_input(sgm, rgm)
        target = dynamic.astype(np.int64)
        valid = sgm == Cell.OCCUPIED
        if self.augment:
            inputs, target, valid = random_square_symmetry(inputs, target, valid)
        segment, frame = self.index[index]
        return {
            "input": torch.from_numpy(np.ascontiguousarray(inputs)),
            "target": torch.from_numpy(np.ascontiguousarray(target)),
            "valid": torch.from_numpy(np.ascontiguousarray(valid)),
            "segment": segment,
            "frame": frame,
        }

    def class_counts(self) -> np.ndarray:
        """``[static, dynamic]`` counts over the occupied cells of every frame."""
        counts = np.zeros(2, dtype=np.int64)
        for index in range(len(self)):
            sgm, _, dynamic = self.frame_arrays(index)
            occupied = sgm == Cell.OCCUPIED
            dyn = int(np.count_nonzero(dynamic & occupied))
            counts += (int(np.count_nonzero(occupied)) - dyn, dyn)
        return counts


def square_symmetry(arrays, quarter_turns: int, mirror: bool) -> list[np.ndarray]:
    """Rotate each ``(..., H, W)`` array by ``quarter_turns`` x 90 degrees (counter-clockwise
    in the image), then mirror its columns (left/right) when ``mirror``."""
    out = []
    for array in arrays:
        array = np.rot90(array, k=quarter_turns, axes=(-2, -1))
        out.append(array[..., ::-1] if mirror else array)
    return out


def random_square_symmetry(*arrays: np.ndarray) -> list[np.ndarray]:
    """One random :func:`square_symmetry`, the same for all ``arrays`` (torch's global RNG, so
    ``seed_everything(workers=True)`` makes it reproducible)."""
    quarter_turns = int(torch.randint(0, 4, ()).item())
    mirror = bool(torch.randint(0, 2, ()).item())
    return square_symmetry(arrays, quarter_turns, mirror)


class SegmenterDataModule(SplitDataModule):
    """Train / val / test :class:`SegmentationDataset` s of one store (``predict``: test).

    Args:
        store_dir: the preprocessed grid store.
        rgm_offsets: RGM offsets fed as channels (``[]``: SGM only).
        batch_size: frames per batch (per process under DDP).
        num_workers: DataLoader workers (0 on a 2-core CPU).
        augment: augment the training split.
        max_frames_per_split: cap on frames per split (a seeded random subset).
        seed: seed of the subsets and of the training shuffle.
    """

    def __init__(
        self,
        store_dir: Path | str,
        rgm_offsets: list[int],
        batch_size: int = 8,
        num_workers: int = 0,
        augment: bool = True,
        max_frames_per_split: int | None = None,
        seed: int = 0,
    ):
        super().__init__()
        self.store_dir = Path(store_dir)
        self.rgm_offsets = [int(k) for k in rgm_offsets]
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.augment = augment
        self.max_frames_per_split = max_frames_per_split
        self.seed = seed
        self.datasets: dict[str, SegmentationDataset] = {}

    @property
    def in_channels(self) -> int:
        return NUM_SGM_CLASSES + len(self.rgm_offsets)

    def dataset(self, split: str) -> SegmentationDataset:
        if split not in self.datasets:
            self.datasets[split] = SegmentationDataset(
                self.store_dir,
                split,
                self.rgm_offsets,
                augment=self.augment and split == "train",
                max_frames=self.max_frames_per_split,
                seed=self.seed,
            )
        return self.datasets[split]

    def class_weights(self, power: float = 1.0) -> list[float]:
        """Inverse-frequency weights ``[static, dynamic]`` over the training split's occupied
        cells, raised to ``power`` (see ``dynocc.lit.losses.inverse_frequency_weights``)."""
        return inverse_frequency_weights(self.dataset("train").class_counts(), power=power).tolist()


# ----------------------------------------------------------------------------- module


class WarmupExponential:
    """LambdaLR factor per optimiser step: linear warm-up from ``1 / warmup_steps`` to 1 over
    ``warmup_epochs`` epochs, then ``decay_per_epoch ** (epochs since warm-up)`` applied
    continuously per step."""

    def __init__(self, steps_per_epoch: float, warmup_epochs: float, decay_per_epoch: float):
        self.steps_per_epoch = float(steps_per_epoch)
        self.warmup_steps = float(warmup_epochs) * self.steps_per_epoch
        self.decay_per_epoch = float(decay_per_epoch)

    def __call__(self, step: int) -> float:
        if step < self.warmup_steps:
            return (step + 1) / self.warmup_steps
        return self.decay_per_epoch ** ((step - self.warmup_steps) / self.steps_per_epoch)


def _metric_set() -> nn.ModuleDict:
    return nn.ModuleDict(
        {
            "iou": MulticlassJaccardIndex(num_classes=2, average="none", zero_division=0),
            "precision": BinaryPrecision(),
            "recall": BinaryRecall(),
        }
    )


class SegmenterModule(L.LightningModule):
    """Static/dynamic segmenter (SalsaNext by default) with LiDAR-MOS training.

    Batches are :class:`SegmentationDataset` dicts. Loss over occupied cells (``valid``):
    ``ce_weight * weighted CE + lovasz_weight * Lovasz-softmax``. SGD with linear warm-up over
    ``warmup_epochs`` then ``x decay_per_epoch`` per epoch, stepped per optimiser step.

    Logged: ``train/loss``, ``train/ce``, ``train/lovasz``, ``{val,test}/loss`` and, per
    epoch, ``{val,test}/`` + ``METRIC_NAMES`` (occupied cells) and the same + ``_all_cells``
    (all cells, non-occupied predicted static); all with ``sync_dist=True``.

    Args:
        in_channels: 4 + number of RGM offsets.
        width, dropout: network size and dropout (see ``SalsaNext``).
        class_weights: ``[static, dynamic]`` CE weights (e.g.
            ``SegmenterDataModule.class_weights()``); None: unweighted.
        lr, momentum, weight_decay: SGD.
        warmup_epochs, decay_per_epoch: learning-rate schedule.
        ce_weight, lovasz_weight: loss mix.
        per_image_loss: average both losses per image instead of over all occupied cells of the
            batch. With per-image losses (and BatchNorm statistics shared across processes:
            ``Trainer(sync_batchnorm=True)``, GPUs only) a step of N DDP processes with batch b
            equals a step of one process with batch N*b, since DDP averages the processes'
            gradients. The default (False, as LiDAR-MOS) couples all cells of a batch (weighted
            mean CE, Lovasz over the whole batch), which DDP only approximates.
        log_figures: log an SGM / RGM / prediction / truth figure per validation epoch, when
            the logger is an ``MLFlowLogger`` (rank zero only).
        network: segmenter name in ``dynocc.models``.
        channels_last: keep weights and inputs in channels-last memory format (measured on the
            2-core CPU at 128 x 128, batch 8: about 20 % faster training steps).
        decision_threshold: an occupied cell is dynamic where its softmax probability of
            "dynamic" exceeds this (0.5: argmax). ``train_segmenter`` can calibrate it on the
            validation split (:func:`calibrate_threshold`) and stores it in the checkpoint.
    """

    def __init__(
        self,
        in_channels: int,
        width: float = 1.0,
        dropout: float = 0.2,
        class_weights: list[float] | None = None,
        lr: float = 0.01,
        momentum: float = 0.9,
        weight_decay: float = 1e-4,
        warmup_epochs: float = 1.0,
        decay_per_epoch: float = 0.99,
        ce_weight: float = 1.0,
        lovasz_weight: float = 1.0,
        per_image_loss: bool = False,
        log_figures: bool = True,
        network: str = "salsanext",
        channels_last: bool = False,
        decision_threshold: float = 0.5,
    ):
        super().__init__()
        if not 0.0 < decision_threshold < 1.0:
            raise ValueError(f"decision_threshold must be in (0, 1), got {decision_threshold}")
        if class_weights is not None:
            class_weights = [float(w) for w in class_weights]
        self.save_hyperparameters()
        self.net = build_segmenter(
            network, in_channels=in_channels, num_classes=2, width=width, dropout=dropout
        )
        if channels_last:
            self.net = self.net.to(memory_format=torch.channels_last)
        weights = torch.tensor(class_weights if class_weights is not None else [1.0, 1.0])
        self.register_buffer("class_weights", weights, persistent=False)
        self.metrics = nn.ModuleDict(
            {
                f"{stage}_{scope}": _metric_set()
                for stage in ("val", "test")
                for scope in ("occupied", "all")
            }
        )
        self.steps_per_epoch: float | None = None
        self._example: dict[str, np.ndarray] | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` -> ``(B, 2, H, W)`` logits (static, dynamic)."""
        if self.hparams.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.net(x)

    # -- losses

    def _losses(
        self, logits: torch.Tensor, batch: dict
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        target, valid = batch["target"], batch["valid"]
        per_image = self.hparams.per_image_loss
        ce = masked_cross_entropy(logits, target, valid, self.class_weights, per_image=per_image)
        lovasz = lovasz_softmax(logits, target, valid, per_image=per_image)
        loss = self.hparams.ce_weight * ce + self.hparams.lovasz_weight * lovasz
        return loss, ce, lovasz

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        logits = self(batch["input"])
        loss, ce, lovasz = self._losses(logits, batch)
        size = batch["input"].shape[0]
        self.log(
            "train/loss",
            loss,
            on_step=True,
            on_epoch=True,
            prog_bar=True,
            sync_dist=True,
            batch_size=size,
        )
        self.log("train/ce", ce, on_step=False, on_epoch=True, sync_dist=True, batch_size=size)
        self.log(
            "train/lovasz", lovasz, on_step=False, on_epoch=True, sync_dist=True, batch_size=size
        )
        self.log("train/lr", self.optimizers().param_groups[0]["lr"], on_step=True, on_epoch=False)
        return loss

    # -- evaluation

    @staticmethod
    def dynamic_probability(logits: torch.Tensor, occupied: torch.Tensor) -> torch.Tensor:
        """``(B, H, W)`` softmax probability of "dynamic", 0 on non-occupied cells."""
        return logits.softmax(dim=1)[:, 1] * occupied.to(logits.dtype)

    def _evaluate(self, batch: dict, stage: str, batch_idx: int) -> None:
        logits = self(batch["input"])
        loss, _, _ = self._losses(logits, batch)
        size = batch["input"].shape[0]
        self.log(
            f"{stage}/loss", loss, on_step=False, on_epoch=True, sync_dist=True, batch_size=size
        )
        valid = batch["valid"]
        pred = (self.dynamic_probability(logits, valid) > self.hparams.decision_threshold).long()
        target = batch["target"].long()
        self._update(self.metrics[f"{stage}_occupied"], pred[valid], target[valid])
        self._update(self.metrics[f"{stage}_all"], pred.flatten(), target.flatten())
        if stage == "val" and batch_idx == 0 and self._example is None:
            self._example = {
                "input": batch["input"][0].detach().cpu().numpy(),
                "pred": pred[0].bool().cpu().numpy(),
                "target": target[0].bool().cpu().numpy(),
            }

    @staticmethod
    def _update(metrics: nn.ModuleDict, pred: torch.Tensor, target: torch.Tensor) -> None:
        metrics["iou"].update(pred, target)
        metrics["precision"].update(pred, target)
        metrics["recall"].update(pred, target)

    def _log_metrics(self, stage: str) -> dict[str, float]:
        logged = {}
        for scope, suffix in (("occupied", ""), ("all", ALL_CELLS_SUFFIX)):
            metrics = self.metrics[f"{stage}_{scope}"]
            iou = metrics["iou"].compute()
            values = {
                "iou_static": iou[0],
                "iou_dynamic": iou[1],
                "iou_mean": iou.mean(),
                "precision_dynamic": metrics["precision"].compute(),
                "recall_dynamic": metrics["recall"].compute(),
            }
            for name, value in values.items():
                self.log(f"{stage}/{name}{suffix}", value, sync_dist=True)
                logged[f"{name}{suffix}"] = float(value)
            for metric in metrics.values():
                metric.reset()
        return logged

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate(batch, "val", batch_idx)

    def test_step(self, batch: dict, batch_idx: int) -> None:
        self._evaluate(batch, "test", batch_idx)

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val")
        if not self.trainer.sanity_checking:
            self._log_figure()
        self._example = None

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test")

    def predict_step(
        self, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> dict[str, torch.Tensor]:
        """``{"probability": (B, H, W) float, "mask": (B, H, W) bool}``; non-occupied cells
        get probability 0 and are static; ``mask`` applies ``decision_threshold``.
        ``batch``: a dataset dict (its ``target`` and ``valid`` are passed through) or an
        input tensor."""
        inputs = batch["input"] if isinstance(batch, dict) else batch
        occupied = inputs[:, int(Cell.OCCUPIED)] > 0.5
        probability = self.dynamic_probability(self(inputs), occupied)
        out = {"probability": probability, "mask": probability > self.hparams.decision_threshold}
        if isinstance(batch, dict) and "target" in batch:
            out.update(target=batch["target"], valid=batch["valid"])
        return out

    # -- figures

    def _log_figure(self) -> None:
        from dynocc.lit.artifacts import log_figure, mlflow_figure_logger
        from dynocc.viz.grids import grid_panels, mask_rgb, rgm_rgb, sgm_rgb

        logger = mlflow_figure_logger(self)
        if logger is None or self._example is None:
            return

        example = self._example
        sgm = example["input"][:NUM_SGM_CLASSES].argmax(axis=0).astype(np.uint8)
        panels = [("SGM", sgm_rgb(sgm))]
        for k, channel in zip(self._rgm_offsets_for_figure(), example["input"][NUM_SGM_CLASSES:]):
            panels.append((f"RGM k={k}" if k is not None else "RGM", rgm_rgb(channel)))
        panels += [
            ("prediction", mask_rgb(example["pred"])),
            ("ground truth", mask_rgb(example["target"])),
        ]
        figure = grid_panels(panels, title=f"validation, epoch {self.current_epoch}")
        log_figure(logger, figure, f"segmentation/val_epoch_{self.current_epoch:03d}.png")

    def _rgm_offsets_for_figure(self) -> list[int | None]:
        datamodule = getattr(self.trainer, "datamodule", None)
        offsets = getattr(datamodule, "rgm_offsets", None)
        count = self.hparams.in_channels - NUM_SGM_CLASSES
        return list(offsets) if offsets is not None and len(offsets) == count else [None] * count

    # -- optimisation

    def configure_optimizers(self):
        optimizer = torch.optim.SGD(
            self.parameters(),
            lr=self.hparams.lr,
            momentum=self.hparams.momentum,
            weight_decay=self.hparams.weight_decay,
        )
        self.steps_per_epoch = self._steps_per_epoch()
        schedule = WarmupExponential(
            self.steps_per_epoch, self.hparams.warmup_epochs, self.hparams.decay_per_epoch
        )
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step"},
        }

    def _steps_per_epoch(self) -> float:
        """Optimiser steps per epoch (per process under DDP).

        ``ceil(num_training_batches / accumulate_grad_batches)``, which is
        ``estimated_stepping_batches / max_epochs`` except that it stays right when
        ``max_steps`` caps the total; that ratio is the fallback for unsized datasets.
        """
        trainer = self.trainer
        total = trainer.estimated_stepping_batches  # also sets up the train dataloader
        batches = trainer.num_training_batches
        if math.isfinite(batches) and batches > 0:
            return float(math.ceil(batches / trainer.accumulate_grad_batches))
        if math.isfinite(total) and trainer.max_epochs and trainer.max_epochs > 0:
            return max(1.0, total / trainer.max_epochs)
        raise ValueError(
            "cannot derive steps per epoch: give the Trainer max_epochs and a sized dataset"
        )


__all__ = [
    "METRIC_NAMES",
    "SegmentationDataset",
    "SegmenterDataModule",
    "SegmenterModule",
    "WarmupExponential",
    "best_threshold",
    "calibrate_threshold",
    "confusion_counts",
    "dilate",
    "encode_input",
    "metrics_from_counts",
    "random_square_symmetry",
    "rgm_threshold_masks",
    "segment_inputs",
    "segmentation_metrics",
    "square_symmetry",
    "threshold_baseline_metrics",
]
