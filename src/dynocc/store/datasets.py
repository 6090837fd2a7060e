"""Dataset logic shared by every reader of the grid store (segmenter and predictor data).

* :func:`split_segments`: the manifest entries of one split, with their files.
* :func:`seeded_subset`: a seeded random subset of an item index, kept in order.
* :func:`read_arrays`: only some arrays of a store file (no decompression of the rest).
* :func:`frames_with_dynamic`: which frames of a store file hold a ground-truth dynamic cell.
* :func:`offset_indices` / :func:`frames_with_valid_rgm`: the stored RGM channels of some
  offsets, and the frames of a split where all of them are valid (the segmenter's frames).
* :class:`SegmentCache`: segments kept in memory per process, never pickled to workers.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from dynocc import io
from dynocc.errors import StoreError
from dynocc.store.grids import read_manifest

Item = TypeVar("Item")
Value = TypeVar("Value")


def split_segments(store_dir: Path | str, split: str) -> tuple[list[dict], list[Path], list[str]]:
    """``(entries, files, names)`` of the segments of ``split`` in the store's manifest, in
    manifest order."""
    store_dir = Path(store_dir)
    manifest = read_manifest(store_dir / "manifest.json")
    entries = [e for e in manifest["segments"] if e["split"] == split]
    return entries, [store_dir / e["file"] for e in entries], [e["name"] for e in entries]


def seeded_subset(index: Sequence[Item], max_items: int | None, seed: int) -> list[Item]:
    """At most ``max_items`` of ``index``, drawn without replacement with ``seed`` (numpy
    ``default_rng``) and kept in their original order; all of them when None or enough."""
    if max_items is None or max_items >= len(index):
        return list(index)
    keep = np.sort(np.random.default_rng(seed).choice(len(index), max_items, replace=False))
    return [index[i] for i in keep]


def read_arrays(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read only ``keys`` from a segment file (the store keeps one array per
    ``SegmentGrids`` field), without decompressing the large grids."""
    return io.read_npz(path, StoreError, "store file", keys=keys)


def frames_with_dynamic(path: Path) -> np.ndarray:
    """``(T,)`` bool: frames of a store file with at least one ground-truth dynamic cell
    (reads only the bit-packed mask)."""
    packed = read_arrays(path, ("dynamic_mask",))["dynamic_mask"]
    return packed.reshape(packed.shape[0], -1).any(axis=1)


def offset_indices(stored: list[int], requested: list[int], where: str) -> list[int]:
    """Indices into ``stored`` (a store file's RGM offsets) of the ``requested`` offsets;
    StoreError naming ``where`` when one is missing."""
    missing = [k for k in requested if k not in stored]
    if missing:
        raise StoreError(f"{where}: RGM offsets {missing} not in the store (it holds {stored})")
    return [stored.index(k) for k in requested]


def frames_with_valid_rgm(
    files: Sequence[Path], rgm_offsets: list[int], max_frames: int | None = None, seed: int = 0
) -> tuple[list[list[int]], list[tuple[int, int]]]:
    """``(channels, index)``: per file the RGM channel indices of ``rgm_offsets``, and the
    ``(file, frame)`` pairs where every requested RGM is valid (``rgm_valid``), at most
    ``max_frames`` of them (:func:`seeded_subset`), in file and frame order."""
    channels: list[list[int]] = []
    index: list[tuple[int, int]] = []
    for segment, path in enumerate(files):
        arrays = read_arrays(path, ("rgm_offsets", "rgm_valid"))
        stored = [int(k) for k in arrays["rgm_offsets"]]
        idx = offset_indices(stored, rgm_offsets, str(path))
        channels.append(idx)
        usable = arrays["rgm_valid"][:, idx].all(axis=1)
        index.extend((segment, int(t)) for t in np.flatnonzero(usable))
    return channels, seeded_subset(index, max_frames, seed)


class SegmentCache(Generic[Value]):
    """Segments loaded on first use and kept per process, least recently used evicted.

    ``load(segment) -> value``; ``capacity`` None keeps every segment; ``max_bytes`` (None:
    no limit) evicts the least recently used segments while the kept ones hold more than
    that many bytes of arrays (:func:`value_nbytes`; the newest segment is always kept).
    Pickling (a DataLoader worker's copy of the dataset) drops the contents, so each worker
    reads its own.
    """

    def __init__(
        self,
        load: Callable[[int], Value],
        capacity: int | None = None,
        max_bytes: int | None = None,
    ):
        self.load = load
        self.capacity = None if capacity is None else max(1, int(capacity))
        self.max_bytes = None if max_bytes is None else int(max_bytes)
        self._values: OrderedDict[int, Value] = OrderedDict()
        self._sizes: dict[int, int] = {}

    @property
    def nbytes(self) -> int:
        """Bytes of arrays the kept segments hold."""
        return sum(self._sizes.values())

    def __getitem__(self, segment: int) -> Value:
        if segment in self._values:
            self._values.move_to_end(segment)
            return self._values[segment]
        value = self.load(segment)
        self._values[segment] = value
        self._sizes[segment] = value_nbytes(value) if self.max_bytes is not None else 0
        while len(self._values) > 1 and (
            (self.capacity is not None and len(self._values) > self.capacity)
            or (self.max_bytes is not None and self.nbytes > self.max_bytes)
        ):
            oldest, _ = self._values.popitem(last=False)
            del self._sizes[oldest]
        return value

    def __len__(self) -> int:
        return len(self._values)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_values"] = OrderedDict()
        state["_sizes"] = {}
        return state


def value_nbytes(value: Any) -> int:
    """Bytes of the numpy arrays and torch tensors in ``value`` (nested dicts, lists and
    tuples followed; anything else counts 0)."""
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if hasattr(value, "element_size") and hasattr(value, "numel"):  # a torch tensor
        return int(value.element_size() * value.numel())
    if isinstance(value, dict):
        return sum(value_nbytes(item) for item in value.values())
    if isinstance(value, (list, tuple)):
        return sum(value_nbytes(item) for item in value)
    return 0


__all__ = [
    "SegmentCache",
    "frames_with_dynamic",
    "frames_with_valid_rgm",
    "offset_indices",
    "read_arrays",
    "seeded_subset",
    "split_segments",
    "value_nbytes",
]
