"""The ``simulate`` stage: the embedded default dataset, written as frame archives.

Outputs (under ``paths.sim``, default ``data/sim``: its own folder, never the ``data.root``
of another source; the ``sim`` source reads it as its ``data.root``):
    segments/<name>.npz     one frame archive per segment (see ``dynocc.data.archive``)
    manifest.json           the segments, their frame and point counts
and ``metrics/simulate.json`` plus ``plots/simulate/sweep.png`` (also MLflow artifacts).

Resumable: a segment whose archive already exists and reads back is not simulated again;
archives are renamed into place only when complete, so an interrupted run leaves none
half-written. Once the manifest is written, archives it does not list (an earlier
configuration's segments) are deleted, so the folder holds exactly the manifest's segments.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig, OmegaConf

from dynocc import io
from dynocc.config import validate_config
from dynocc.data import archive
from dynocc.data.sim.source import object_is_moving, segment_name, simulate_segment
from dynocc.mlflow_runs import SweepContext
from dynocc.stages import tracked_run, write_metrics
from dynocc.stages.pool import run_segments

log = logging.getLogger(__name__)

# Outputs, under paths.output_root: <paths.sim>/, <paths.metrics>/simulate.json,
# <paths.plots>/simulate/sweep.png.


def fingerprint(sim_cfg: Any, seed: int) -> str:
    """Identity of the producer of a segment: configuration, seed and package version."""
    return io.fingerprint({"sim": asdict(sim_cfg), "seed": seed})


def _simulate_one(sim_cfg: Any, seed: int, index: int, path: str) -> dict[str, float]:
    """Worker: simulate segment ``index``, archive it with its label statistics; return them
    with the seconds it took (which stay out of the archive, so its bytes repeat)."""
    import numba

    numba.set_num_threads(1)
    started = time.perf_counter()
    segment = simulate_segment(sim_cfg, seed, index)
    stats = {
        "frames": 0,
        "points": 0,
        "ground_points": 0,
        "moving_points": 0,
        "boxes": 0,
        "moving_boxes": 0,
    }
    frames = []
    for frame in segment:
        frames.append(frame)
        stats["frames"] += 1
        stats["points"] += frame.num_points
        stats["ground_points"] += int(frame.ground.sum())
        stats["moving_points"] += int(frame.moving.sum())
        stats["boxes"] += len(frame.boxes)
        speed = np.linalg.norm(frame.boxes.velocity[:, :2], axis=1)
        stats["moving_boxes"] += int(object_is_moving(frame.boxes.class_id, speed, sim_cfg).sum())
    cached = type(segment)(segment.name, segment.source, len(frames), lambda: iter(frames))
    archive.write_segment(
        cached, path, attrs={"fingerprint": fingerprint(sim_cfg, seed), "stats": stats}
    )
    return {**stats, "seconds": time.perf_counter() - started}


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict[str, float]:
    """Simulate every configured segment that is not archived yet; return the metrics.

    Outputs go under ``output_dir`` (the checkout, or a multirun job's folder).
    """
    cfg = validate_config(cfg)
    sim_cfg = OmegaConf.to_object(cfg.data.sim)
    root = output_dir / cfg.paths.sim  # its own folder, whatever data.root another source uses
    metrics_path = output_dir / cfg.paths.metrics / "simulate.json"
    figure_path = output_dir / cfg.paths.plots / "simulate" / "sweep.png"
    paths = [
        root / "segments" / f"{segment_name(cfg.seed, i)}.npz" for i in range(sim_cfg.num_segments)
    ]
    expected = fingerprint(sim_cfg, cfg.seed)
    todo = [i for i, path in enumerate(paths) if not archive.is_complete(path, expected)]
    manifest_path = root / "manifest.json"
    if todo and manifest_path.exists():
        manifest_path.unlink()  # written again once every archive is there
    log.info("simulate: %d segments configured, %d to simulate", len(paths), len(todo))

    with tracked_run(cfg, "simulate", sweep=sweep) as tracker:
        started = time.perf_counter()
        simulated_now = run_segments(
            _simulate_one,
            [(sim_cfg, cfg.seed, i, str(paths[i])) for i in todo],
            [sim_cfg.frames_per_segment] * len(todo),
            cfg.simulate.num_workers,
            "simulate",
        )
        wall_s = time.perf_counter() - started
        per_segment = [archive.read_attrs(path)["stats"] for path in paths]

        manifest = {"source": "sim", "seed": cfg.seed, "fingerprint": expected, "segments": []}
        for path in paths:
            segment = archive.read_segment(path)
            manifest["segments"].append(
                {
                    "name": segment.name,
                    "file": str(path.relative_to(root)),
                    "frames": segment.num_frames,
                }
            )
        io.write_json(manifest_path, manifest)
        for stale in io.remove_unlisted(root / "segments", paths):
            log.info("simulate: removed %s (not in the manifest)", stale)

        metrics = _summarise(per_segment, wall_s, simulated_now)
        timings_path = write_metrics(metrics_path, metrics)
        tracker.log_metrics({k: v for k, v in metrics.items() if k != "timings"})
        tracker.log_metrics({f"timings.{k}": v for k, v in metrics["timings"].items()})
        tracker.log_artifact(metrics_path)
        tracker.log_artifact(timings_path)

        from dynocc.viz.sweep import render_sweep_figure

        figure_index = min(cfg.simulate.figure_segment, len(paths) - 1)
        frame = archive.read_segment(paths[figure_index]).frame(cfg.simulate.figure_frame)
        figure = render_sweep_figure(
            frame,
            title=f"{segment_name(cfg.seed, figure_index)}, frame {cfg.simulate.figure_frame}",
        )
        io.save_figure(figure_path, figure)
        tracker.log_artifact(figure_path, "figures")
    return metrics


def _summarise(
    per_segment: list[dict], wall_s: float, simulated_now: list[dict]
) -> dict[str, float | None]:
    """Dataset statistics over every archived segment (simulated now or resumed); timings
    over the segments simulated now (None when every segment was resumed)."""
    frames = sum(s["frames"] for s in per_segment)
    points = sum(s["points"] for s in per_segment)
    frames_now = sum(s["frames"] for s in simulated_now)
    return {
        "segments": len(per_segment),
        "frames": frames,
        "segments_simulated_now": len(simulated_now),
        "timings": {
            "wall_seconds": round(wall_s, 3),
            "seconds_per_frame_per_worker": (
                round(sum(s["seconds"] for s in simulated_now) / frames_now, 4)
                if frames_now
                else None
            ),
        },
        "points_per_sweep": round(points / frames, 1),
        "ground_point_fraction": round(
            sum(s["ground_points"] for s in per_segment) / max(points, 1), 4
        ),
        "moving_point_fraction": round(
            sum(s["moving_points"] for s in per_segment) / max(points, 1), 5
        ),
        "boxes_per_frame": round(sum(s["boxes"] for s in per_segment) / frames, 2),
        "moving_boxes_per_frame": round(sum(s["moving_boxes"] for s in per_segment) / frames, 2),
    }
