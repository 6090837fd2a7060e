"""The on-disk format of predicted dynamic masks (the ``generate_masks`` stage's output).

Layout, beside the grid store and mirroring it::

    <masks_dir>/segments/<name>.npz   predicted_mask (T, H, W) bool, bit-packed along W
                                      probability    (T, H, W) float16, softmax P(dynamic)
                                      width          ()        int, W (to unpack the bits)
    <masks_dir>/manifest.json         segments and splits, as the grid store's manifest,
                                      the checkpoint and the grid store's fingerprint

Writes are atomic (temp file, then rename). This module is the only code that reads or
writes the format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynocc import io
from dynocc.errors import StoreError

MANIFEST = "manifest.json"

# Where the mask that splits a predictor's inputs comes from: the ground truth, the
# segmenter's predictions (this format), or none (every cell static).
MASK_SOURCES = ("gt", "predicted", "none")


def check_masks(masks_dir: Path | str, store_manifest: dict) -> dict:
    """The masks manifest of ``masks_dir`` once it is known to come from the grid store of
    ``store_manifest`` (the store fingerprint ``generate_masks`` recorded): StoreError
    otherwise, so a predictor never reads the masks of another store."""
    import json

    path = Path(masks_dir) / MANIFEST
    if not path.exists():
        raise StoreError(f"predicted masks {path} do not exist: run generate_masks first")
    try:
        manifest = json.loads(path.read_text())
    except ValueError as error:
        raise StoreError(f"predicted masks manifest {path} is not valid JSON: {error}") from None
    if manifest.get("store_fingerprint") != store_manifest.get("fingerprint"):
        raise StoreError(
            f"predicted masks in {masks_dir} were made from another grid store than this one: "
            "re-run generate_masks (dvc repro generate_masks)"
        )
    return manifest


def masks_path(masks_dir: Path | str, name: str) -> Path:
    """Predicted-mask file of segment ``name``: ``<masks_dir>/segments/<name>.npz`` (the
    ``generate_masks`` layout), or ``<masks_dir>/<name>.npz`` when given the segments folder."""
    masks_dir = Path(masks_dir)
    nested = masks_dir / "segments" / f"{name}.npz"
    return (
        nested
        if nested.exists() or not (masks_dir / f"{name}.npz").exists()
        else masks_dir / f"{name}.npz"
    )


def write_masks(path: Path | str, predicted: np.ndarray, probability: np.ndarray) -> None:
    """Write one segment's ``predicted (T, H, W) bool`` and ``probability (T, H, W)``."""
    io.save_npz(
        path,
        predicted_mask=np.packbits(predicted, axis=-1),
        probability=probability.astype(np.float16),
        width=np.array(predicted.shape[-1]),
    )


def read_masks(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """``(predicted_mask (T, H, W) bool, probability (T, H, W) float32)`` of one segment."""
    data = io.read_npz(
        path, StoreError, "predicted masks", keys=("width", "predicted_mask", "probability")
    )
    width = int(data["width"])
    mask = np.unpackbits(data["predicted_mask"], axis=-1, count=width).astype(bool)
    return mask, data["probability"].astype(np.float32)


def read_segment_masks(
    masks_dir: Path | str, name: str, expected_shape: tuple[int, ...]
) -> np.ndarray:
    """The ``(T, H, W)`` bool predicted mask of segment ``name``; StoreError when the file is
    missing or its shape differs from ``expected_shape`` (the grid store's)."""
    path = masks_path(masks_dir, name)
    if not path.exists():
        raise StoreError(f"predicted masks {path} do not exist: run generate_masks first")
    mask, _ = read_masks(path)
    if mask.shape != tuple(expected_shape):
        raise StoreError(
            f"predicted masks {path} have shape {mask.shape}, the store {tuple(expected_shape)}"
        )
    return mask


__all__ = [
    "MANIFEST",
    "MASK_SOURCES",
    "masks_path",
    "read_masks",
    "read_segment_masks",
    "write_masks",
]
