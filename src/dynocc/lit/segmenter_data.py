"""Segmenter data: frames of the grid store as network inputs, labels and scored cells.

Inputs and labels (one item = one frame of one segment of the preprocessed store)
    * input ``(C, H, W)`` float32, ``C = 4 + K`` (:func:`segmenter_in_channels`): the SGM
      one-hot in ``Cell`` order (occluded, free, occupied, ego), then one RGM channel (0/1)
      per requested offset, in the order requested. Frames where any requested RGM is
      invalid (``rgm_valid`` False: the first ``k`` frames of a segment) are skipped.
    * target ``(H, W)`` int64: ``dynamic_mask`` (1 dynamic, 0 static).
    * valid ``(H, W)`` bool: the OCCUPIED cells (the only cells the losses and the
      occupied-cell metrics score; see :mod:`dynocc.lit.segmenter`).

Augmentation (training only)
    A random rotation by a multiple of 90 degrees and a random left/right mirror (flip of the
    columns), the same for every channel, the target and the mask. Together they draw
    uniformly from the 8 symmetries of the square. A mirror turns the scene into its mirror
    image (left-hand traffic); that is harmless for a per-cell static/dynamic decision.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from dynocc.grids import Cell
from dynocc.lit.data import SplitDataModule
from dynocc.lit.losses import inverse_frequency_weights
from dynocc.store.datasets import (
    SegmentCache,
    frames_with_valid_rgm,
    offset_indices,
    split_segments,
)
from dynocc.store.grids import SegmentGrids, read_segment_grids

NUM_SGM_CLASSES = len(Cell)


def segmenter_in_channels(rgm_offsets) -> int:
    """Input channels of the segmenter: the SGM one-hot, then one channel per RGM offset."""
    return NUM_SGM_CLASSES + len(rgm_offsets)


def encode_input(sgm: np.ndarray, rgm: np.ndarray) -> np.ndarray:
    """Network input from ``sgm (..., H, W)`` uint8 and ``rgm (..., K, H, W)``:
    ``(..., 4 + K, H, W)`` float32, the SGM one-hot (``Cell`` order) then the RGM channels."""
    sgm = np.asarray(sgm)
    one_hot = sgm[..., None, :, :] == np.arange(NUM_SGM_CLASSES, dtype=sgm.dtype)[:, None, None]
    return np.concatenate((one_hot.astype(np.float32), np.asarray(rgm, dtype=np.float32)), axis=-3)


def select_offsets(grids: SegmentGrids, rgm_offsets: list[int]) -> list[int]:
    """Indices into ``grids.rgm_offsets`` of the requested offsets; StoreError if missing."""
    stored = [int(k) for k in np.asarray(grids.rgm_offsets)]
    return offset_indices(stored, rgm_offsets, grids.name)


def segment_inputs(grids: SegmentGrids, rgm_offsets: list[int]) -> np.ndarray:
    """Inputs ``(T, 4 + K, H, W)`` float32 for every frame of a segment, for prediction.

    Frames whose RGM is invalid get the stored (all-zero) RGM: the network then sees "no
    change", the same as the threshold baseline.
    """
    idx = select_offsets(grids, rgm_offsets)
    return encode_input(grids.sgm, grids.rgm[:, idx])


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
        _, self.files, self.names = split_segments(self.store_dir, split)
        self.offset_indices, self.index = frames_with_valid_rgm(
            self.files, self.rgm_offsets, max_frames, seed
        )
        self._segments = SegmentCache(self._load_segment)

    @property
    def in_channels(self) -> int:
        return segmenter_in_channels(self.rgm_offsets)

    def __len__(self) -> int:
        return len(self.index)

    def _load_segment(self, segment: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        grids = read_segment_grids(self.files[segment])
        rgm = np.ascontiguousarray(grids.rgm[:, self.offset_indices[segment]])
        return grids.sgm, rgm, grids.dynamic_mask

    def frame_arrays(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Raw ``sgm (H, W)`` uint8, ``rgm (K, H, W)`` uint8, ``dynamic (H, W)`` bool."""
        segment, frame = self.index[index]
        sgm, rgm, dynamic = self._segments[segment]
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
        return segmenter_in_channels(self.rgm_offsets)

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


__all__ = [
    "NUM_SGM_CLASSES",
    "SegmentationDataset",
    "SegmenterDataModule",
    "encode_input",
    "random_square_symmetry",
    "segment_inputs",
    "segmenter_in_channels",
    "select_offsets",
    "square_symmetry",
]
