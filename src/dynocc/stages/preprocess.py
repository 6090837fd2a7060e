"""The ``preprocess`` stage: frames of the configured source -> grid store + splits.

Outputs (under ``preprocess.out_dir``, default ``data/grids``):
    segments/<name>.npz   every grid of one segment (``dynocc.store.grids.SegmentGrids``)
    manifest.json         segments, frame counts, train / val / test assignment
and ``metrics/preprocess.json`` and one figure per split, ``plots/preprocess/<split>.png``
(SGM, RGM, eOGM and dynamic mask in the paper's colours), also logged to MLflow. The metrics
and ``plots/preprocess/free_space.png`` also compare the three ``preprocess.free_space``
options (cell fractions over the test split's figure segment, and one frame of it). The
metrics hold the ground-removal precision and recall, by surface where the source labels
it, and the world statistics (:mod:`dynocc.world_statistics`), which
``plots/preprocess/world_statistics.png`` shows beside a real downtown log's.

Parallel over segments (``preprocess.num_workers`` processes) and resumable: a segment
file is written atomically, carries the fingerprint of the configuration that made it,
and is skipped when it is already there. A segment whose frames break the record contract
(wrong point shape, missing or non-rigid pose, timestamps going backwards) or whose files
cannot be read (a corrupt or missing parquet file or field, a malformed scan or label file)
is reported by name with the error under ``skipped_segments`` in the metrics and skipped;
the others continue. If every segment fails the stage fails. Once the manifest is written,
segment files it does not list (an earlier configuration's) are deleted.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from dynocc import io, world_statistics
from dynocc.config import validate_config
from dynocc.data.frame import Segment
from dynocc.data.sources import (
    has_dynamic_labels,
    has_motion_labels,
    open_segments,
    source_fingerprint,
)
from dynocc.errors import FrameError, SourceError
from dynocc.grids import GridSpec
from dynocc.grids.ground.scoring import precision_recall_by_surface
from dynocc.mlflow_runs import SweepContext
from dynocc.representations import (
    STEPS,
    RepresentationParams,
    free_space_comparison,
    segment_representations,
)
from dynocc.stages import tracked_run, write_metrics
from dynocc.stages.pool import run_segments
from dynocc.store import grids as store

log = logging.getLogger(__name__)


def representation_params(cfg: DictConfig) -> RepresentationParams:
    pre = cfg.preprocess
    return RepresentationParams(
        spec=GridSpec(size=cfg.grid.size_cells, resolution_m=cfg.grid.resolution_m),
        max_point_height_m=cfg.grid.max_point_height_m,
        ego_x_m=tuple(cfg.grid.ego_footprint_x_m),
        ego_y_m=tuple(cfg.grid.ego_footprint_y_m),
        ground_method=pre.ground_method,
        free_space=pre.free_space,
        rgm_offsets=list(pre.rgm_offsets),
        rgm_tolerance_cells=pre.rgm_tolerance_cells,
        alpha=pre.alpha,
        occupied_mass=pre.occupied_mass,
        free_mass=pre.free_mass,
        dynamic_source=pre.dynamic_source,
        dynamic_vehicle_mps=pre.dynamic_vehicle_mps,
        dynamic_other_mps=pre.dynamic_other_mps,
        box_enlarge_m=pre.box_enlarge_m,
    )


def store_identity(cfg: DictConfig) -> dict:
    """What makes a grid store, as JSON values: the source, its reader's options (real
    data), the representation parameters and the store's layout
    (:data:`dynocc.store.grids.STORE_FORMAT`). ``preprocess`` records it in the manifest and
    every stage that reads the store checks it (:func:`dynocc.store.grids.check_store`)."""
    identity: dict = {
        "source": cfg.data.source,
        "params": asdict(representation_params(cfg)),
        "format": store.STORE_FORMAT,
    }
    # real data: the reader's options (lidars, returns, ...) shape the frames; the
    # simulator's segments carry their own fingerprint instead
    options = cfg.data.get(cfg.data.source) if cfg.data.source != "sim" else None
    if options is not None:
        identity["reader"] = OmegaConf.to_container(options, resolve=True)
    return json.loads(json.dumps(identity, default=str))


def checked_store(cfg: DictConfig, store_dir: str | Path, verify_files: bool = True) -> dict:
    """The manifest of ``store_dir`` after :func:`dynocc.store.grids.check_store` against
    this configuration's :func:`store_identity`."""
    return store.check_store(store_dir, store_identity(cfg), verify_files=verify_files)


def _process_one(
    segment: Segment, params: RepresentationParams, path: str, fingerprint: str
) -> dict:
    """Worker: grids of one segment, written atomically; returns stats or the error."""
    import numba

    numba.set_num_threads(1)
    started = time.perf_counter()
    try:
        grids, stats = segment_representations(
            segment, params, motion_labels=has_motion_labels(segment)
        )
    except (FrameError, SourceError) as error:
        return {"name": segment.name, "error": str(error)}
    stats_dict = asdict(stats)
    timings = {"seconds": stats_dict.pop("seconds"), "wall_seconds": time.perf_counter() - started}
    # Timings stay out of the store file, so that its bytes repeat; they go to the metrics.
    store.write_segment_grids(path, grids, attrs={"fingerprint": fingerprint, "stats": stats_dict})
    return {"name": segment.name, "stats": stats_dict, "timings": timings}


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    """Preprocess every segment of ``cfg.data`` not yet in the store; return the metrics.

    Reads ``cfg.data`` relative to the working directory; writes under ``output_dir`` (the
    checkout, or a multirun job's folder).
    """
    cfg = validate_config(cfg)
    params = representation_params(cfg)
    out_dir = output_dir / cfg.preprocess.out_dir
    metrics_path = output_dir / cfg.paths.metrics / "preprocess.json"
    figure_dir = output_dir / cfg.paths.plots / "preprocess"
    segments = open_segments(cfg.data)
    if not segments:
        raise FrameError(f"data source {cfg.data.source} at {cfg.data.root} has no segments")
    made_with = store_identity(cfg)
    # The simulator's fingerprint too: new archives under the same parameters are new input.
    fingerprint = io.fingerprint({**made_with, "input": source_fingerprint(cfg.data)})
    paths = {s.name: out_dir / "segments" / f"{s.name}.npz" for s in segments}
    todo = [s for s in segments if not store.is_complete(paths[s.name], fingerprint)]
    manifest_path = out_dir / "manifest.json"
    if todo and manifest_path.exists():
        # Never leave a manifest that lists segments of two configurations: it comes back
        # when every segment is written.
        manifest_path.unlink()
    log.info("preprocess: %d segments, %d to process", len(segments), len(todo))

    with tracked_run(cfg, "preprocess", sweep=sweep) as tracker:
        started = time.perf_counter()
        results = run_segments(
            _process_one,
            [(segment, params, str(paths[segment.name]), fingerprint) for segment in todo],
            [segment.num_frames for segment in todo],
            cfg.preprocess.num_workers,
            "preprocess",
        )
        wall_s = time.perf_counter() - started
        failed = {r["name"]: r["error"] for r in results if "error" in r}
        for name, error in failed.items():
            log.error("preprocess: skipped segment %s: %s", name, error)
        good = [s for s in segments if s.name not in failed and paths[s.name].exists()]
        if not good:
            raise FrameError(
                f"preprocess: every segment of {cfg.data.source} at {cfg.data.root} failed "
                f"({len(failed)}), first: {next(iter(failed.values()), 'no output')}"
            )

        splits = store.assign_splits(
            [s.name for s in good], dict(cfg.preprocess.split_ratios), cfg.seed
        )
        entries = [
            {
                "name": s.name,
                "file": str(paths[s.name].relative_to(out_dir)),
                "frames": s.num_frames,
                "split": splits[s.name],
                "dynamic_labels": has_dynamic_labels(s),
                "motion_labels": has_motion_labels(s),
            }
            for s in good
        ]
        store.write_manifest(
            manifest_path,
            entries,
            extra={
                "fingerprint": fingerprint,
                "made_with": made_with,
                "source": cfg.data.source,
                "grid": {"size_cells": params.spec.size, "resolution_m": params.spec.resolution_m},
                "rgm_offsets": list(params.rgm_offsets),
            },
        )
        listed = [paths[s.name] for s in good]
        for stale in io.remove_unlisted(out_dir / "segments", listed):
            log.info("preprocess: removed %s (not in the manifest)", stale)
        all_stats = [store.read_attrs(paths[s.name])["stats"] for s in good]
        timings = [
            r["timings"] | {"frames": r["stats"]["frames"]} for r in results if "timings" in r
        ]
        metrics = summarise(all_stats, timings, wall_s, failed)
        metrics["free_space"] = params.free_space
        shown = _free_space_segment(entries, good)
        fractions, sgms = free_space_comparison(shown, params, cfg.preprocess.figure_frame)
        metrics["free_space_comparison"] = {
            "segment": shown.name,
            "frames": shown.num_frames,
            "cell_fraction": fractions,
        }
        timings_path = write_metrics(metrics_path, metrics)
        tracker.log_metrics(_flat_numbers(metrics))
        tracker.log_artifact(metrics_path)
        tracker.log_artifact(timings_path)
        for split in store.SPLITS:
            names = [e["name"] for e in entries if e["split"] == split]
            if not names:
                continue
            figure_path = figure_dir / f"{split}.png"
            _write_split_figure(
                paths[names[0]], split, cfg.preprocess.figure_frame, figure_path, params
            )
            tracker.log_artifact(figure_path, "figures")
        figure_path = figure_dir / "free_space.png"
        _write_free_space_figure(
            sgms, fractions, shown.name, cfg.preprocess.figure_frame, figure_path, params
        )
        tracker.log_artifact(figure_path, "figures")
        figure_path = figure_dir / "world_statistics.png"
        world_statistics.write_figure(
            metrics["world_statistics"],
            [s["world"] for s in all_stats],
            figure_path,
            cfg.data.source,
        )
        tracker.log_artifact(figure_path, "figures")
    return metrics


def _free_space_segment(entries: list[dict], good: list[Segment]) -> Segment:
    """The segment of the free-space comparison: the test split's figure segment."""
    by_name = {s.name: s for s in good}
    test = [e["name"] for e in entries if e["split"] == "test"]
    return by_name[test[0]] if test else good[0]


def _write_free_space_figure(
    sgms: dict[str, np.ndarray],
    fractions: dict[str, dict[str, float]],
    segment: str,
    frame: int,
    out: Path,
    params: RepresentationParams,
) -> None:
    """``plots/preprocess/free_space.png``: one frame's SGM under every free-space option."""
    import matplotlib.pyplot as plt

    from dynocc.viz.grids import grid_panels, sgm_rgb

    panels = [
        (
            f"{option}: {100 * fractions[option]['free']:.0f} % free, "
            f"{100 * fractions[option]['occluded']:.0f} % occluded",
            sgm_rgb(sgm),
        )
        for option, sgm in sgms.items()
    ]
    figure = grid_panels(
        panels,
        title=f"preprocess.free_space on {segment}, frame {frame} (fractions: whole segment)",
        extent_m=params.spec.half_extent_m,
    )
    io.save_figure(out, figure)
    plt.close(figure)


def summarise(
    all_stats: list[dict], timings: list[dict], wall_s: float, failed: dict[str, str]
) -> dict:
    """``metrics/preprocess.json``: counts, ground quality and cell fractions over every
    segment of the store; per-step timings over the segments processed now (``timings``:
    per segment ``seconds`` by step and ``frames``; None when every segment was resumed)."""
    frames = sum(s["frames"] for s in all_stats)
    tp = sum(s["ground_tp"] for s in all_stats)
    fp = sum(s["ground_fp"] for s in all_stats)
    fn = sum(s["ground_fn"] for s in all_stats)
    cells = {name: sum(s["cells"][name] for s in all_stats) for name in all_stats[0]["cells"]}
    total_cells = max(sum(cells.values()), 1)
    frames_now = sum(t["frames"] for t in timings)
    step_ms = (
        {step: 1000 * sum(t["seconds"][step] for t in timings) / frames_now for step in STEPS}
        if frames_now
        else None
    )
    metrics = {
        "segments": len(all_stats),
        "segments_processed_now": len(timings),
        "frames": frames,
        "points_per_frame": round(sum(s["points"] for s in all_stats) / max(frames, 1), 1),
        "dropped_nonfinite_points": sum(s["dropped_nonfinite"] for s in all_stats),
        "timings": {
            "seconds_per_frame": round(sum(step_ms.values()) / 1000, 5) if step_ms else None,
            "ms_per_frame": {step: round(ms, 3) for step, ms in step_ms.items()}
            if step_ms
            else None,
            "wall_seconds": round(wall_s, 2),
        },
        "ground_precision": round(tp / (tp + fp), 5) if tp + fp else None,
        "ground_recall": round(tp / (tp + fn), 5) if tp + fn else None,
        "cell_fraction": {name: round(count / total_cells, 5) for name, count in cells.items()},
        "dynamic_cell_fraction": round(sum(s["dynamic_cells"] for s in all_stats) / total_cells, 6),
        "ground_by_surface": _ground_by_surface(all_stats),
        "world_statistics": world_statistics.summarise([s["world"] for s in all_stats], cells),
        "failed_segments": failed,
        "skipped_segments": [
            {"name": name, "error": error} for name, error in sorted(failed.items())
        ],
    }
    return metrics


def _ground_by_surface(all_stats: list[dict]) -> dict | None:
    """Ground precision and recall by surface over the segments that label surfaces
    (:func:`dynocc.grids.ground.scoring.precision_recall_by_surface`); None when none does."""
    counts = [np.asarray(s["ground_by_surface"]) for s in all_stats if s.get("ground_by_surface")]
    return precision_recall_by_surface(np.sum(counts, axis=0)) if counts else None


def _flat_numbers(metrics: dict, prefix: str = "") -> dict[str, float]:
    flat = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            flat.update(_flat_numbers(value, f"{prefix}{key}."))
        elif isinstance(value, int | float) and not isinstance(value, bool):
            flat[f"{prefix}{key}"] = float(value)
    return flat


def _write_split_figure(
    path: Path, split: str, frame: int, out: Path, params: RepresentationParams
) -> None:
    from dynocc.viz.grids import eogm_rgb, grid_panels, mask_rgb, rgm_rgb, sgm_rgb

    grids = store.read_segment_grids(path)
    t = int(np.clip(frame, 0, grids.num_frames - 1))
    k = (
        int(np.argmax(grids.rgm_offsets))
        if 5 not in grids.rgm_offsets
        else list(grids.rgm_offsets).index(5)
    )
    panels = [
        ("SGM", sgm_rgb(grids.sgm[t])),
        (f"RGM (t-{int(grids.rgm_offsets[k])})", rgm_rgb(grids.rgm[t, k])),
        ("eOGM", eogm_rgb(grids.eogm[t])),
        ("dynamic mask (ground truth)", mask_rgb(grids.dynamic_mask[t])),
    ]
    figure = grid_panels(
        panels, title=f"{split}: {grids.name}, frame {t}", extent_m=params.spec.half_extent_m
    )
    io.save_figure(out, figure)
    import matplotlib.pyplot as plt

    plt.close(figure)
