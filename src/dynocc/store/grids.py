"""Preprocessed segments: one compressed ``.npz`` of grids per segment, plus a manifest.

Per segment (T frames, H x W grid, K residual offsets), see :class:`SegmentGrids`.
The manifest (``manifest.json``) lists every segment with its file, frame count, split and
whether it has dynamic and motion labels. :data:`STORE_FORMAT` is part of the store's
identity: a store of another format is refused (re-run preprocess).
Writes are atomic (temp file, then rename): a segment file that exists is complete.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from dynocc import io
from dynocc.errors import StoreError

SPLITS = ("train", "val", "test")
# The layout of a segment file; preprocess records it in the manifest's ``made_with``.
# 2: ``flow``, ``object_id`` and ``motion_labels``.
STORE_FORMAT = 2


@dataclass
class SegmentGrids:
    """All grids of one segment, in each frame's vehicle frame (see ``dynocc.grids``).

    Attributes:
        name: segment name.
        timestamps_us: ``(T,)`` int64.
        poses: ``(T, 4, 4)`` float64 world-from-vehicle.
        sgm: ``(T, H, W)`` uint8 sensor grid maps (``dynocc.grids.Cell``).
        eogm: ``(T, 2, H, W)`` float16 evidential masses (m(O), m(F)).
        dynamic_mask: ``(T, H, W)`` bool ground-truth dynamic cells.
        rgm: ``(T, K, H, W)`` uint8 residual grid maps for ``rgm_offsets``.
        rgm_offsets: ``(K,)`` int64 offsets in frames.
        rgm_valid: ``(T, K)`` bool, False where frame t has fewer than k predecessors.
        resolution_m: grid resolution, metres.
        flow: ``(T, 2, H, W)`` float16 backward flow (dx, dy) of labelled objects, metres,
            along frame t's vehicle x and y: from where a cell's point of its object is at t
            to where it was at t - 1, ego motion removed (:mod:`dynocc.grids.motion`); 0 on
            cells of no object, NaN where unknown (all NaN without ``motion_labels``).
        object_id: ``(T, H, W)`` int32 id of the labelled object owning each cell (its
            track id, :func:`dynocc.grids.motion.object_ids`), -1 for none.
        motion_labels: whether ``flow`` and ``object_id`` come from labelled boxes (False
            for sources without them: flow all NaN, ids all -1).

    ``flow`` / ``object_id`` left None are filled as for a source without boxes.
    """

    name: str
    timestamps_us: np.ndarray
    poses: np.ndarray
    sgm: np.ndarray
    eogm: np.ndarray
    dynamic_mask: np.ndarray
    rgm: np.ndarray
    rgm_offsets: np.ndarray
    rgm_valid: np.ndarray
    resolution_m: float
    flow: np.ndarray | None = None
    object_id: np.ndarray | None = None
    motion_labels: bool = False

    def __post_init__(self) -> None:
        frames, height, width = np.shape(self.sgm)
        if self.flow is None:
            self.flow = np.full((frames, 2, height, width), np.nan, np.float16)
        if self.object_id is None:
            self.object_id = np.full((frames, height, width), -1, np.int32)
        self.motion_labels = bool(self.motion_labels)

    @property
    def num_frames(self) -> int:
        return int(self.sgm.shape[0])


def masses_to_float16(masses: np.ndarray, axis: int = -3) -> np.ndarray:
    """Cast (m(O), m(F)) masses to float16 keeping every cell valid: m(O) + m(F) <= 1.

    Rounding each channel to the nearest float16 can push the sum past 1 by one ulp; where
    it does, m(F) is lowered to the largest float16 that keeps the sum at most 1.
    """
    occupied = np.take(masses, 0, axis=axis).astype(np.float16)
    free = np.take(masses, 1, axis=axis).astype(np.float16)
    over = occupied.astype(np.float64) + free.astype(np.float64) > 1.0
    if over.any():
        fixed = (1.0 - occupied[over].astype(np.float64)).astype(np.float16)
        still_over = occupied[over].astype(np.float64) + fixed.astype(np.float64) > 1.0
        fixed[still_over] = np.nextafter(fixed[still_over], np.float16(0))
        free[over] = fixed
    return np.stack([occupied, free], axis=axis)


def write_segment_grids(path: Path | str, grids: SegmentGrids, attrs: dict | None = None) -> None:
    arrays = {f.name: np.asarray(getattr(grids, f.name)) for f in fields(SegmentGrids)}
    arrays["dynamic_mask"] = np.packbits(grids.dynamic_mask, axis=-1)
    arrays["attrs_json"] = np.array(json.dumps(attrs or {}))
    io.save_npz(path, **arrays)


def read_segment_grids(path: Path | str) -> SegmentGrids:
    """The grids of one store file; :class:`StoreError` naming it when it is missing or
    corrupt."""
    path = Path(path)
    values = io.read_npz(
        path, StoreError, "store file", keys=[f.name for f in fields(SegmentGrids)]
    )
    width = values["sgm"].shape[-1]
    values["dynamic_mask"] = np.unpackbits(values["dynamic_mask"], axis=-1, count=width).astype(
        bool
    )
    values["name"] = str(values["name"])
    values["resolution_m"] = float(values["resolution_m"])
    values["motion_labels"] = bool(values["motion_labels"])
    return SegmentGrids(**values)


def read_attrs(path: Path | str) -> dict:
    """The ``attrs`` a store file was written with (empty if none)."""
    data = io.read_npz(path, StoreError, "store file", keys=("attrs_json",), required=False)
    return json.loads(str(data["attrs_json"])) if "attrs_json" in data else {}


def verify(path: Path | str) -> None:
    """:class:`StoreError` naming ``path`` unless every member passes its CRC check."""
    io.verify_npz(path, StoreError, "store file")


def is_complete(path: Path | str, fingerprint: str | None = None) -> bool:
    """True when ``path`` holds a whole, intact segment (every member passes its CRC check)
    written by a producer with ``fingerprint``."""
    if not Path(path).exists():
        return False
    try:
        verify(path)
        attrs = read_attrs(path)
    except (StoreError, ValueError, KeyError):
        return False
    return fingerprint is None or attrs.get("fingerprint") == fingerprint


def assign_splits(names: list[str], ratios: dict[str, float], seed: int) -> dict[str, str]:
    """Assign whole segments to splits with the given ratios, shuffled by ``seed``.

    Counts are rounded so they add up to ``len(names)``; with three or more segments every
    split with a positive ratio gets at least one.
    """
    order = sorted(names)
    rng = np.random.default_rng(seed)
    rng.shuffle(order)
    n = len(order)
    total = sum(ratios[s] for s in SPLITS)
    counts = {s: int(np.floor(ratios[s] / total * n)) for s in SPLITS}
    if n >= len(SPLITS):
        for s in SPLITS:
            if ratios[s] > 0 and counts[s] == 0:
                counts[s] = 1
    while sum(counts.values()) > n:
        largest = max(SPLITS, key=lambda s: counts[s])
        counts[largest] -= 1
    remainders = sorted(SPLITS, key=lambda s: ratios[s] / total * n - counts[s], reverse=True)
    for s in remainders[: n - sum(counts.values())]:
        counts[s] += 1
    assignment, start = {}, 0
    for s in SPLITS:
        for name in order[start : start + counts[s]]:
            assignment[name] = s
        start += counts[s]
    return assignment


def write_manifest(path: Path | str, entries: list[dict], extra: dict | None = None) -> None:
    """``entries``: one dict per segment with at least ``name``, ``file``, ``frames``, ``split``."""
    manifest = {**(extra or {}), "segments": entries}
    manifest["splits"] = {s: [e["name"] for e in entries if e["split"] == s] for s in SPLITS}
    io.write_json(path, manifest)


def store_has_motion_labels(manifest: dict) -> bool:
    """True when every segment of the store's ``manifest`` has motion labels (ground-truth
    flow and object ids from labelled boxes); False for an empty store or an older one."""
    segments = manifest.get("segments") or []
    return bool(segments) and all(bool(e.get("motion_labels", False)) for e in segments)


def _flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict):
        flat: dict[str, Any] = {}
        for key, item in value.items():
            flat.update(_flatten(item, f"{prefix}{key}."))
        return flat
    return {prefix.rstrip("."): value}


def check_store(store_dir: Path | str, made_with: dict, verify_files: bool = True) -> dict:
    """The manifest of the store in ``store_dir`` once it is known to fit this configuration:
    it was ``made_with`` the same source and representation parameters (``made_with`` as
    :func:`dynocc.stages.preprocess.store_identity` gives it), and every segment file is
    intact (CRC) and carries the manifest's fingerprint.

    Raises :class:`StoreError`, one line naming the first setting that differs (with both
    values) or the first bad file, so a stage refuses a stale or damaged store before it
    trains on it."""
    store_dir = Path(store_dir)
    manifest = read_manifest(store_dir / "manifest.json")
    recorded = manifest.get("made_with")
    if recorded is None:
        raise StoreError(
            f"store {store_dir} records no configuration (made by an older dynocc): "
            "re-run preprocess (dvc repro preprocess)"
        )
    if recorded != made_with:
        theirs, ours = _flatten(recorded), _flatten(made_with)
        key = next(k for k in sorted(set(theirs) | set(ours)) if theirs.get(k) != ours.get(k))
        raise StoreError(
            f"store {store_dir} was made with {key}={theirs.get(key)!r}, this configuration has "
            f"{ours.get(key)!r}: re-run preprocess (dvc repro preprocess) or point the stage "
            "at a store made with it"
        )
    if verify_files:
        for entry in manifest["segments"]:
            path = store_dir / entry["file"]
            verify(path)
            if read_attrs(path).get("fingerprint") != manifest.get("fingerprint"):
                raise StoreError(
                    f"store file {path} was made by another configuration than its manifest "
                    "(an interrupted preprocess?): re-run preprocess"
                )
    return manifest


def read_manifest(path: Path | str) -> dict:
    path = Path(path)
    if not path.exists():
        raise StoreError(f"manifest {path} does not exist: run the preprocess stage first")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise StoreError(f"manifest {path} is not valid JSON: {error}") from error
