"""Predictor data: windows of consecutive eOGM frames of the grid store.

Items (one item = one window of ``T`` consecutive frames of one segment)
    * ``masses (T, 2, H, W)`` float32: the stored eOGM ``(m_O, m_F)``.
    * ``mask (T, 1, H, W)`` float32: the mask that splits static / dynamic inputs of the
      double-prong model: the ground-truth ``dynamic_mask`` (``mask_source="gt"``), the
      segmenter's predicted masks (``"predicted"``, read from ``masks_dir`` in the format of
      :mod:`dynocc.store.masks`), or zeros (``"none"``: everything static).
    * ``true_mask (T, 1, H, W)`` float32: always the ground-truth dynamic mask (dynamic loss
      of mode 2, dynamic metrics).
    * ``poses (T, 4, 4)`` float64: world-from-vehicle poses of the frames (the ego-motion
      compensated baseline uses them).
    * ``segment`` (str, the segment name) and ``start`` (int, first frame of the window).
    * With ``reference_frame`` set (compensated ego motion): ``fixed_masses``,
      ``fixed_mask``, ``fixed_true_mask``, the same warped into the vehicle frame of the
      window's frame ``reference_frame`` (:func:`dynocc.lit.ego_frame.to_reference_frame`,
      recorded poses), computed on the whole grid before any crop, ``fixed_footprint
      (T, 1, H, W)`` bool, each frame's ego footprint there
      (:func:`dynocc.lit.ego_frame.reference_footprints`), and ``fixed_valid (T, 1, H, W)``
      bool, the cells of that frame each frame's grid covers, less its footprint
      (:func:`dynocc.lit.ego_frame.reference_coverage`).
    * With ``motion=True`` (evaluation), the stored ground truth of motion, cropped like the
      rest: ``sgm (T, H, W)`` uint8 (``dynocc.grids.Cell``), ``flow (T, 2, H, W)`` float32
      backward flow (dx, dy) in metres along each frame's vehicle x and y (0 off objects,
      NaN where unknown), ``object_id (T, H, W)`` int32 (-1 for none), and
      ``motion_labels``, a bool tensor of shape ``()``: whether the segment has them (see
      :class:`dynocc.store.grids.SegmentGrids`).

Windows start every ``stride`` frames (default 1 for ``train``, ``window`` for ``val`` /
``test``: non-overlapping evaluation windows, as the paper's metrics).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from dynocc.grids import EGO_FOOTPRINT_X_M, EGO_FOOTPRINT_Y_M, GridSpec
from dynocc.grids.raytrace import ego_footprint_mask
from dynocc.lit.data import SplitDataModule
from dynocc.lit.ego_frame import window_in_reference_frame
from dynocc.store.datasets import SegmentCache, frames_with_dynamic, seeded_subset, split_segments
from dynocc.store.grids import read_segment_grids
from dynocc.store.masks import MASK_SOURCES, read_segment_masks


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
        reference_frame: add the ``fixed_*`` tensors in the vehicle frame of this frame of
            the window (``observed - 1``); None: do not.
        resolution_m: grid resolution of those warps, metres per cell.
        ego_x_m, ego_y_m: the ego footprint (vehicle frame, metres) of ``fixed_footprint``.
        motion: add ``sgm``, ``flow``, ``object_id`` and ``motion_labels`` to every item.
        cache_windows: keep the segments in memory (least recently used evicted beyond
            ``cache_bytes``) and each window's ``fixed_*`` tensors after their first warp
            (masks as bool, exact), up to ``cache_bytes`` more: a model that trains for many
            epochs on few windows then reads and warps each once. The items are the same as
            without the cache.
        cache_bytes: each of the two caches' limit, bytes (segments beyond it are read
            again, windows beyond it warped again, on every read).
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
        reference_frame: int | None = None,
        resolution_m: float = 1.0 / 3.0,
        ego_x_m: tuple[float, float] = EGO_FOOTPRINT_X_M,
        ego_y_m: tuple[float, float] = EGO_FOOTPRINT_Y_M,
        motion: bool = False,
        cache_windows: bool = False,
        cache_bytes: int = 1024**3,
    ):
        mask_source = mask_source or "none"  # None: the model reads no mask
        if mask_source not in MASK_SOURCES:
            raise ValueError(f"mask_source must be one of {MASK_SOURCES}, got {mask_source!r}")
        if mask_source == "predicted" and masks_dir is None:
            raise ValueError("mask_source='predicted' needs masks_dir")
        if window < 2:
            raise ValueError(f"window must be >= 2, got {window}")
        self.store_dir = Path(store_dir)
        self.split = split
        self.window = int(window)
        self.stride = (
            int(stride) if stride is not None else (1 if split == "train" else self.window)
        )
        if self.stride < 1:
            raise ValueError(f"stride must be >= 1, got {self.stride}")
        self.mask_source = mask_source
        self.masks_dir = None if masks_dir is None else Path(masks_dir)
        self.crop_cells = None if crop_cells is None else int(crop_cells)
        if reference_frame is not None and not 0 <= reference_frame < self.window:
            raise ValueError(
                f"reference_frame must be in [0, {self.window}), got {reference_frame}"
            )
        self.reference_frame = reference_frame
        self.resolution_m = float(resolution_m)
        self.ego_x_m, self.ego_y_m = tuple(ego_x_m), tuple(ego_y_m)
        self.motion = bool(motion)
        self._vacated: dict[int, tuple[float, float]] = {}
        entries, self.files, self.names = split_segments(self.store_dir, split)
        index: list[tuple[int, int]] = []
        for segment, (entry, path) in enumerate(zip(entries, self.files)):
            frames = int(entry["frames"])
            starts = range(0, frames - self.window + 1, self.stride)
            if require_dynamic:
                dynamic = np.concatenate([[0], np.cumsum(frames_with_dynamic(path))])
                starts = [s for s in starts if dynamic[s + self.window] > dynamic[s]]
            index.extend((segment, int(s)) for s in starts)
        self.index = seeded_subset(index, max_windows, seed)
        self.cache_windows = bool(cache_windows)
        self.cache_bytes = int(cache_bytes)
        self._fixed_cache: dict[int, dict[str, torch.Tensor]] = {}
        self._fixed_cache_bytes = 0
        self._segments = SegmentCache(
            self._load_segment,
            capacity=None if self.cache_windows else cache_size,
            max_bytes=self.cache_bytes if self.cache_windows else None,
        )

    def __len__(self) -> int:
        return len(self.index)

    def _load_segment(self, segment: int) -> dict[str, Any]:
        """The arrays of one segment: ``eogm (T, 2, H, W)`` float16, ``true_mask (T, H, W)``
        bool, the input ``mask (T, H, W)``, ``poses (T, 4, 4)``; with ``motion`` also
        ``sgm``, ``flow`` (float16), ``object_id`` and ``motion_labels``."""
        grids = read_segment_grids(self.files[segment])
        true_mask = grids.dynamic_mask
        if self.mask_source == "gt":
            mask = true_mask
        elif self.mask_source == "none":
            mask = np.zeros_like(true_mask)
        else:
            mask = read_segment_masks(self.masks_dir, self.names[segment], true_mask.shape)
        arrays = {"eogm": grids.eogm, "true_mask": true_mask, "mask": mask, "poses": grids.poses}
        if self.motion:
            arrays.update(
                sgm=grids.sgm,
                flow=grids.flow,
                object_id=grids.object_id,
                motion_labels=grids.motion_labels,
            )
        return arrays

    def _ego_mask(self, size: int) -> torch.Tensor:
        spec = GridSpec(size=size, resolution_m=self.resolution_m)
        return torch.from_numpy(ego_footprint_mask(spec, self.ego_x_m, self.ego_y_m))

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.item(index)

    def vacated_footprint_masses(
        self, observed: int, max_windows: int = 256
    ) -> tuple[float, float]:
        """``(m_O, m_F)``, the mean masses the windows' frames ``observed ..`` hold on the
        cells of frame ``observed - 1``'s ego footprint that they cover and their own
        footprint does not (the cells the ego has left), in the fixed frame of
        ``reference_frame = observed - 1`` over whole grids; ``(0, 0)`` (vacuous) when the
        ego never leaves its footprint. What a compensated model with
        ``footprint="learned"`` starts from there. At most ``max_windows`` windows are read,
        evenly spaced, so that a large training set costs one pass over a sample."""
        if self.reference_frame != observed - 1:
            raise ValueError(
                f"vacated_footprint_masses needs reference_frame {observed - 1}, "
                f"got {self.reference_frame}"
            )
        if observed in self._vacated:
            return self._vacated[observed]
        total, cells = np.zeros(2), 0
        count = min(len(self), int(max_windows))
        for index in np.unique(np.linspace(0, len(self) - 1, count).round().astype(int)):
            item = self.item(int(index), crop=False)
            ego = self._ego_mask(item["masses"].shape[-1])
            vacated = item["fixed_valid"][observed:, 0] & ego  # (T - k, H, W)
            masses = item["fixed_masses"][observed:].permute(1, 0, 2, 3)[:, vacated]
            total += masses.to(torch.float64).sum(dim=1).numpy()
            cells += int(vacated.sum())
        mean = total / max(cells, 1)
        self._vacated[observed] = (round(float(mean[0]), 6), round(float(mean[1]), 6))
        return self._vacated[observed]

    def _fixed_tensors(
        self, index: int, window: dict[str, torch.Tensor], poses: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Window ``index``'s tensors in the fixed frame (whole grid; see the class doc),
        from the cache with ``cache_windows``: the masks (0/1 after the nearest warp) are
        kept as bool and restored to float32, so the values are the warp's exactly."""
        cached = self._fixed_cache.get(index)
        if cached is not None:
            return {
                key: value.to(torch.float32) if key in ("mask", "true_mask") else value.clone()
                for key, value in cached.items()
            }
        fixed = window_in_reference_frame(
            window["masses"][None],
            {"mask": window["mask"][None], "true_mask": window["true_mask"][None]},
            poses[None],
            self.reference_frame,
            self.resolution_m,
            self._ego_mask(window["masses"].shape[-1]),
        )
        fixed = {key: value[0] for key, value in fixed.items()}
        if self.cache_windows:
            compact = {}
            for key, value in fixed.items():
                binary = key in ("mask", "true_mask") and bool(((value == 0) | (value == 1)).all())
                compact[key] = value.to(torch.bool) if binary else value.contiguous().clone()
            size = sum(value.numel() * value.element_size() for value in compact.values())
            if all(compact[key].dtype == torch.bool for key in ("mask", "true_mask")) and (
                self._fixed_cache_bytes + size <= self.cache_bytes
            ):
                self._fixed_cache[index] = compact
                self._fixed_cache_bytes += size
        return fixed

    def item(self, index: int, crop: bool = True) -> dict[str, Any]:
        """Window ``index`` (see the class doc); ``crop=False``: the whole grid even with
        ``crop_cells`` set."""
        segment, start = self.index[index]
        arrays = self._segments[segment]
        eogm, true_mask, mask, poses = (
            arrays[key] for key in ("eogm", "true_mask", "mask", "poses")
        )
        frames = slice(start, start + self.window)
        rows = cols = slice(None)
        if self.crop_cells is not None and crop:
            height, width = eogm.shape[-2:]
            if self.crop_cells > min(height, width):
                raise ValueError(
                    f"crop_cells {self.crop_cells} exceeds the {height} x {width} grid"
                )
            top = int(torch.randint(0, height - self.crop_cells + 1, ()))
            left = int(torch.randint(0, width - self.crop_cells + 1, ()))
            rows, cols = slice(top, top + self.crop_cells), slice(left, left + self.crop_cells)
        window = {
            "masses": torch.from_numpy(eogm[frames].astype(np.float32)),
            "mask": torch.from_numpy(mask[frames, None].astype(np.float32)),
            "true_mask": torch.from_numpy(true_mask[frames, None].astype(np.float32)),
        }
        window_poses = torch.from_numpy(np.ascontiguousarray(poses[frames], dtype=np.float64))
        if self.reference_frame is not None:
            fixed = self._fixed_tensors(index, window, window_poses)
            window.update({f"fixed_{key}": value for key, value in fixed.items()})
        extra: dict[str, Any] = {}
        if self.motion:
            window["sgm"] = torch.from_numpy(np.ascontiguousarray(arrays["sgm"][frames]))
            window["flow"] = torch.from_numpy(arrays["flow"][frames].astype(np.float32))
            window["object_id"] = torch.from_numpy(
                np.ascontiguousarray(arrays["object_id"][frames], dtype=np.int32)
            )
            extra["motion_labels"] = torch.tensor(bool(arrays["motion_labels"]))
        return {
            **{key: value[..., rows, cols].contiguous() for key, value in window.items()},
            "poses": window_poses,
            "segment": self.names[segment],
            "start": start,
            **extra,
        }


class PredictorDataModule(SplitDataModule):
    """Train / val / test :class:`SequenceDataset` s of one store (``predict``: test).

    ``require_dynamic``, ``max_windows`` and ``train_crop_cells`` apply to the training split
    only (evaluation uses whole grids of every non-overlapping window, or a seeded subset of
    ``max_eval_windows``); ``train_stride`` None gives 1 for train. ``reference_frame``:
    the ``fixed_*`` tensors of a compensated model (see :class:`SequenceDataset`).
    ``motion``: every split's items also carry the motion ground truth (evaluation).
    ``cache_windows``: every split caches its windows' warps (:class:`SequenceDataset`).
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
        reference_frame: int | None = None,
        resolution_m: float = 1.0 / 3.0,
        ego_x_m: tuple[float, float] = EGO_FOOTPRINT_X_M,
        ego_y_m: tuple[float, float] = EGO_FOOTPRINT_Y_M,
        motion: bool = False,
        cache_windows: bool = False,
    ):
        super().__init__()
        self.motion = bool(motion)
        self.cache_windows = bool(cache_windows)
        self.ego_x_m, self.ego_y_m = tuple(ego_x_m), tuple(ego_y_m)
        self.train_crop_cells = train_crop_cells
        self.reference_frame = reference_frame
        self.resolution_m = resolution_m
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
                reference_frame=self.reference_frame,
                resolution_m=self.resolution_m,
                ego_x_m=self.ego_x_m,
                ego_y_m=self.ego_y_m,
                motion=self.motion,
                cache_windows=self.cache_windows,
            )
        return self.datasets[split]


__all__ = ["MASK_SOURCES", "PredictorDataModule", "SequenceDataset"]
