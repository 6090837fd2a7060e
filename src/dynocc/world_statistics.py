"""How busy the streets of a data set are: cell shares, returns per sweep, objects around the
ego and their speeds, counted while ``preprocess`` builds the grids, and their figure.

Per frame (:func:`add_frame`): the returns of the sweep, the occupied and dynamic cells of
its ``(H, W)`` SGM and dynamic mask, and its labelled boxes: by class (the lower-case names
of :class:`dynocc.data.frame.ObjectClass`), how many have their centre within each of
:data:`OBJECT_RANGES_M` of the vehicle-frame origin (horizontal distance, metres), and
within the largest range a histogram of their speed over ground (horizontal norm of
``Boxes.velocity``, m/s, bins :data:`SPEED_EDGES_MPS`, the last one open; a box whose
velocity is unknown counts under ``unknown_speed``).

The counts of a segment are a JSON-ready dict (:func:`empty_counts`), summed over segments by
:func:`summarise`, which gives the ``world_statistics`` block of ``metrics/preprocess.json``;
:func:`write_figure` draws ``plots/preprocess/world_statistics.png`` beside
:data:`REAL_DOWNTOWN_LOG`, the same statistics of a real downtown LiDAR log.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynocc.data.frame import Boxes, ObjectClass
from dynocc.grids import Cell

#: Horizontal distances from the ego within which objects are counted, metres.
OBJECT_RANGES_M = (20.0, 40.0)
#: Lower edges of the object-speed bins, m/s (the last bin has no upper edge).
SPEED_EDGES_MPS = (0.0, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 12.5, 15.0, 20.0)
CLASS_NAMES = tuple(c.name.lower() for c in ObjectClass)
#: A real downtown log (SemanticKITTI layout, two roof LiDARs) through dynocc's preprocess:
#: cell shares of the 128 x 128 grid, returns per sweep, ground precision and recall.
REAL_DOWNTOWN_LOG = {
    "occupied": 0.094,
    "dynamic": 0.0048,
    "points_per_sweep": 99_000,
    "ground_precision": 0.985,
    "ground_recall": 0.926,
}


def empty_counts() -> dict:
    """The counts of no frame: per-frame lists ``points``, ``occupied_cells``,
    ``dynamic_cells``; ``grid_cells`` (cells of one grid); ``objects_within`` range (str,
    metres) -> class -> boxes summed over frames; ``speed_counts`` class -> per-bin boxes;
    ``unknown_speed`` class -> boxes."""
    return {
        "points": [],
        "occupied_cells": [],
        "dynamic_cells": [],
        "grid_cells": 0,
        "objects_within": {f"{r:g}": {name: 0 for name in CLASS_NAMES} for r in OBJECT_RANGES_M},
        "speed_counts": {name: [0] * len(SPEED_EDGES_MPS) for name in CLASS_NAMES},
        "unknown_speed": {name: 0 for name in CLASS_NAMES},
    }


def add_frame(
    counts: dict, num_points: int, sgm: np.ndarray, dynamic_mask: np.ndarray, boxes: Boxes
) -> None:
    """Add one frame to ``counts`` (from :func:`empty_counts`) in place: its number of
    returns, ``(H, W)`` SGM (:class:`dynocc.grids.Cell` values), ``(H, W)`` bool dynamic mask
    and vehicle-frame boxes."""
    counts["points"].append(int(num_points))
    counts["occupied_cells"].append(int(np.count_nonzero(sgm == Cell.OCCUPIED)))
    counts["dynamic_cells"].append(int(np.count_nonzero(dynamic_mask)))
    counts["grid_cells"] = int(sgm.size)
    if not len(boxes):
        return
    distance = np.hypot(boxes.center[:, 0], boxes.center[:, 1])
    class_index = np.clip(boxes.class_id.astype(np.int64), 0, len(CLASS_NAMES) - 1)
    for r in OBJECT_RANGES_M:
        per_class = np.bincount(class_index[distance <= r], minlength=len(CLASS_NAMES))
        within = counts["objects_within"][f"{r:g}"]
        for k, name in enumerate(CLASS_NAMES):
            within[name] += int(per_class[k])
    near = distance <= max(OBJECT_RANGES_M)
    speed = np.hypot(boxes.velocity[near, 0], boxes.velocity[near, 1])
    known = np.isfinite(speed)
    speed_bin = np.searchsorted(SPEED_EDGES_MPS, speed[known], side="right") - 1
    pairs = np.bincount(
        class_index[near][known] * len(SPEED_EDGES_MPS) + speed_bin,
        minlength=len(CLASS_NAMES) * len(SPEED_EDGES_MPS),
    ).reshape(len(CLASS_NAMES), len(SPEED_EDGES_MPS))
    unknown = np.bincount(class_index[near][~known], minlength=len(CLASS_NAMES))
    for k, name in enumerate(CLASS_NAMES):
        counts["speed_counts"][name] = [
            int(a + b) for a, b in zip(counts["speed_counts"][name], pairs[k], strict=True)
        ]
        counts["unknown_speed"][name] += int(unknown[k])


def summarise(segment_counts: list[dict], cell_counts: dict[str, int]) -> dict:
    """The ``world_statistics`` metrics over segments' counts (:func:`empty_counts`) and the
    summed SGM class counts ``cell_counts`` (lower-case :class:`Cell` names).

    ``cell_share``: occupied, free, occluded, ego and dynamic cells as shares of every cell
    of every frame (the mean over frames); ``points_per_sweep``: mean, min, median, max;
    ``objects_within_m``: range -> class -> mean boxes per frame; ``object_speed_histogram``:
    bin edges (m/s) and per class the boxes (summed over frames) in each bin."""
    points = np.concatenate([np.asarray(c["points"], np.int64) for c in segment_counts])
    frames = max(len(points), 1)
    total_cells = max(sum(cell_counts.values()), 1)
    dynamic = sum(sum(c["dynamic_cells"]) for c in segment_counts)
    share = {name: round(n / total_cells, 5) for name, n in cell_counts.items()}
    share["dynamic"] = round(dynamic / total_cells, 6)
    within = {
        f"{r:g}": {
            name: round(
                sum(c["objects_within"][f"{r:g}"][name] for c in segment_counts) / frames, 3
            )
            for name in CLASS_NAMES
        }
        for r in OBJECT_RANGES_M
    }
    speeds = {
        name: [int(v) for v in np.sum([c["speed_counts"][name] for c in segment_counts], axis=0)]
        for name in CLASS_NAMES
    }
    return {
        "frames": int(len(points)),
        "cell_share": share,
        "points_per_sweep": {
            "mean": round(float(points.mean()), 1) if len(points) else None,
            "min": int(points.min()) if len(points) else None,
            "median": float(np.median(points)) if len(points) else None,
            "max": int(points.max()) if len(points) else None,
        },
        "objects_within_m": within,
        "object_speed_histogram": {
            "range_m": max(OBJECT_RANGES_M),
            "edges_mps": list(SPEED_EDGES_MPS),
            "counts": speeds,
            "unknown_speed": {
                name: sum(c["unknown_speed"][name] for c in segment_counts) for name in CLASS_NAMES
            },
        },
    }


def per_frame_shares(segment_counts: list[dict]) -> dict[str, np.ndarray]:
    """Per frame of every segment: ``occupied`` and ``dynamic`` cell shares and ``points``."""
    cells = np.concatenate(
        [np.full(len(c["points"]), max(c["grid_cells"], 1)) for c in segment_counts]
    )
    return {
        "occupied": np.concatenate([c["occupied_cells"] for c in segment_counts]) / cells,
        "dynamic": np.concatenate([c["dynamic_cells"] for c in segment_counts]) / cells,
        "points": np.concatenate([c["points"] for c in segment_counts]).astype(np.float64),
    }


def write_figure(summary: dict, segment_counts: list[dict], out: Path, source: str) -> None:
    """``out`` (PNG): per-frame occupied and dynamic shares and returns per sweep against
    :data:`REAL_DOWNTOWN_LOG`, objects within each range by class and the object speeds."""
    import matplotlib.pyplot as plt

    from dynocc import io

    frames = per_frame_shares(segment_counts)
    real = REAL_DOWNTOWN_LOG
    figure, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    panels = (
        ("occupied", 100 * frames["occupied"], 100 * real["occupied"], "occupied cells, % of grid"),
        ("dynamic", 100 * frames["dynamic"], 100 * real["dynamic"], "dynamic cells, % of grid"),
        (
            "points",
            frames["points"] / 1000,
            real["points_per_sweep"] / 1000,
            "returns per sweep, k",
        ),
    )
    for ax, (_, values, reference, label) in zip(axes[0], panels, strict=True):
        ax.hist(values, bins=30, color="tab:blue", alpha=0.8, label=f"{source}, per frame")
        ax.axvline(
            float(np.mean(values)), color="tab:blue", ls="--", label=f"mean {np.mean(values):.3g}"
        )
        ax.axvline(reference, color="tab:red", lw=2, label=f"real downtown log {reference:.3g}")
        ax.set_xlabel(label)
        ax.set_ylabel("frames")
        ax.legend(fontsize=8)
    ax = axes[1, 0]
    shown = [name for name in CLASS_NAMES if name != "unknown"]
    width = 0.8 / len(OBJECT_RANGES_M)
    for k, (rng, per_class) in enumerate(summary["objects_within_m"].items()):
        ax.bar(
            np.arange(len(shown)) + (k - 0.5 * (len(OBJECT_RANGES_M) - 1)) * width,
            [per_class[name] for name in shown],
            width,
            label=f"within {rng} m",
        )
    ax.set_xticks(np.arange(len(shown)), shown)
    ax.set_ylabel("objects per frame (mean)")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    histogram = summary["object_speed_histogram"]
    edges = histogram["edges_mps"]
    labels = [f"{lo:g}-{hi:g}" for lo, hi in zip(edges[:-1], edges[1:], strict=True)]
    labels.append(f">{edges[-1]:g}")
    bottom = np.zeros(len(edges))
    for name in shown:
        values = np.asarray(histogram["counts"][name], np.float64) / max(summary["frames"], 1)
        ax.bar(np.arange(len(edges)), values, 0.8, bottom=bottom, label=name)
        bottom += values
    ax.set_xticks(np.arange(len(edges)), labels, rotation=60, fontsize=7)
    ax.set_xlabel("speed over ground, m/s")
    ax.set_ylabel(f"objects within {histogram['range_m']:g} m per frame")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.legend(fontsize=8)
    ax = axes[1, 2]
    ax.axis("off")
    share = summary["cell_share"]
    lines = [
        f"{source}: {summary['frames']} frames",
        f"occupied {100 * share.get('occupied', 0):.2f} %  (real log {100 * real['occupied']:.1f} %)",
        f"dynamic {100 * share['dynamic']:.2f} %  (real log {100 * real['dynamic']:.2f} %)",
        f"free {100 * share.get('free', 0):.1f} %, occluded {100 * share.get('occluded', 0):.1f} %",
        f"returns per sweep {summary['points_per_sweep']['mean'] / 1000:.0f}k"
        f"  (real log {real['points_per_sweep'] / 1000:.0f}k)",
    ]
    ax.text(0.0, 0.95, "\n".join(lines), va="top", family="monospace", fontsize=10)
    figure.suptitle("How busy the streets are: the data set against a real downtown log")
    figure.tight_layout()
    io.save_figure(out, figure)
    plt.close(figure)
