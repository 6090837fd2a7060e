"""Replay a recorded segment of any source through the streaming forecaster.

``python pipelines/stream.py`` (a Hydra app, not a DVC stage) opens ``data.source`` as the
stages do, builds :class:`~dynocc.runtime.StreamingForecaster` from the pipeline's models
(``stream.models_dir``, ``stream.predictor``) and feeds it one segment sweep by sweep, at the
sensor's 10 Hz (``stream.realtime=true``) or as fast as it goes, printing a latency line
every ``stream.summary_every`` sweeps. Optional outputs: a live rerun viewer, a rerun
recording, an animated GIF in the report's colours with a legend
(:class:`dynocc.viz.stream_gif.GifWriter`), and the latency summary as JSON; the summary is also logged to
one MLflow run (``stream``).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from dynocc import io
from dynocc.config import validate_config
from dynocc.data.frame import Segment
from dynocc.data.sources import open_segments
from dynocc.errors import ConfigError
from dynocc.mlflow_runs import SweepContext
from dynocc.runtime.records import STEPS, ForecastRecord
from dynocc.runtime.stream import StreamingForecaster

log = logging.getLogger(__name__)


def latency_summary(records: list[ForecastRecord], warmup: int = 0) -> dict:
    """p50 / p99 per step of :data:`STEPS` and ``total`` (milliseconds) over the accepted
    sweeps after the first ``warmup`` (the first calls compile and fill caches), and the
    counts of sweeps (all, accepted, forecasting)."""
    timed = [r for r in records[warmup:] if r.flags.accepted]
    summary: dict = {
        "sweeps": len(records),
        "accepted": sum(r.flags.accepted for r in records),
        "forecasts": sum(r.future_poses is not None for r in records),
        "timed_sweeps": len(timed),
    }
    for step in (*STEPS, "total"):
        values = np.array([r.timings_ms.get(step, 0.0) for r in timed])
        if values.size:
            summary[f"{step}_ms_p50"] = round(float(np.percentile(values, 50)), 3)
            summary[f"{step}_ms_p99"] = round(float(np.percentile(values, 99)), 3)
    return summary


def _summary_line(done: int, total: int, summary: dict) -> str:
    parts = ", ".join(
        f"{step} {summary[f'{step}_ms_p50']:.1f}" for step in STEPS if f"{step}_ms_p50" in summary
    )
    return (
        f"sweep {done}/{total}: total p50 {summary.get('total_ms_p50', 0):.1f} ms, "
        f"p99 {summary.get('total_ms_p99', 0):.1f} ms ({parts} ms p50)"
    )


def pick_segment(segments: list[Segment], choice: int | str) -> Segment:
    """The segment named ``choice``, or at index ``choice``; ConfigError naming the options."""
    names = [s.name for s in segments]
    if isinstance(choice, str) and not choice.lstrip("-").isdigit():
        if choice not in names:
            raise ConfigError(f"stream.segment={choice!r} is not a segment of the source: {names}")
        return segments[names.index(choice)]
    index = int(choice)
    if not -len(segments) <= index < len(segments):
        raise ConfigError(f"stream.segment={index}: the source has {len(segments)} segments")
    return segments[index]


def replay(
    forecaster: StreamingForecaster,
    segment: Segment,
    max_frames: int | None = None,
    realtime: bool = False,
    sinks: list | None = None,
    summary_every: int = 0,
    warmup: int | None = None,
    echo=print,
) -> tuple[list[ForecastRecord], dict]:
    """Feed ``segment`` to ``forecaster`` sweep by sweep (``realtime``: each at its own
    timestamp after the first); each record also goes to every sink's ``log(record,
    points)``. Returns the records (their grids dropped after the sinks saw them, to keep
    memory flat) and :func:`latency_summary` over the sweeps after ``warmup`` (default: the
    first forecast's, so that every timed sweep runs every step)."""
    sinks = sinks or []
    if warmup is None:
        warmup = max(forecaster.observed, 2)
    total = segment.num_frames if max_frames is None else min(segment.num_frames, max_frames)
    records: list[ForecastRecord] = []
    started = time.perf_counter()
    first_us = None
    for index, frame in enumerate(segment):
        if index >= total:
            break
        if realtime:  # the sweep arrives at its own time after the first one
            first_us = frame.timestamp_us if first_us is None else first_us
            due = started + (frame.timestamp_us - first_us) / 1e6
            time.sleep(max(0.0, due - time.perf_counter()))
        record = forecaster.update(
            frame.points, frame.pose, frame.timestamp_us, sensor_origin=frame.sensor_origin
        )
        for sink in sinks:
            sink.log(record, frame.points)
        records.append(_light(record))
        if summary_every and (index + 1) % summary_every == 0:
            echo(_summary_line(index + 1, total, latency_summary(records, warmup)))
    summary = latency_summary(records, warmup)
    return records, summary


def _light(record: ForecastRecord) -> ForecastRecord:
    """The record without its grids (flags, timings and poses kept; ``future_poses`` tells
    whether it forecast)."""
    return ForecastRecord(
        timestamp_us=record.timestamp_us,
        pose=record.pose,
        rgm_offsets=record.rgm_offsets,
        future_poses=record.future_poses,
        future_pose_source=record.future_pose_source,
        timings_ms=record.timings_ms,
        flags=record.flags,
    )


def run(
    cfg: DictConfig | dict, sweep: SweepContext | None = None, output_dir: Path = Path(".")
) -> dict:
    """The replay of ``cfg.stream`` (see the module doc); returns the latency summary."""
    from dynocc.runtime.viewer import RerunViewer
    from dynocc.stages import tracked_run
    from dynocc.viz.stream_gif import GifWriter

    cfg = validate_config(cfg)
    st = cfg.stream
    torch.set_num_threads(int(cfg.trainer.num_threads))
    forecaster = StreamingForecaster.from_run(
        st.models_dir,
        predictor=st.predictor,
        precision=str(st.precision),
        backend=st.backend,
        observed_frames=st.observed_frames,
    )
    segment = pick_segment(open_segments(cfg.data), st.segment)
    sinks: list = []
    if st.viewer or st.recording:
        sinks.append(
            RerunViewer(
                recording=output_dir / st.recording if st.recording else None, spawn=st.viewer
            )
        )
    if st.gif:
        sinks.append(GifWriter(output_dir / st.gif))
    with tracked_run(cfg, "stream", sweep=sweep) as tracker:
        print(
            f"stream: segment {segment.name} ({segment.num_frames} sweeps) through "
            f"{st.predictor or 'no predictor'}, {forecaster.backend} in "
            f"{'bf16' if forecaster.precision == 'bf16' else '32 bits'}, "
            f"{torch.get_num_threads()} threads, {'real time' if st.realtime else 'as fast as possible'}"
        )
        _, summary = replay(
            forecaster,
            segment,
            max_frames=st.max_frames,
            realtime=st.realtime,
            sinks=sinks,
            summary_every=st.summary_every,
        )
        for sink in sinks:
            sink.close()
        summary = {
            "segment": segment.name,
            "predictor": st.predictor,
            "precision": forecaster.precision,
            "backend": forecaster.backend,
            "threads": torch.get_num_threads(),
            "observed_frames": forecaster.observed,
            **summary,
        }
        print("replayed " + _summary_line(summary["sweeps"], summary["sweeps"], summary))
        tracker.log_metrics({k: v for k, v in summary.items() if isinstance(v, int | float)})
        if st.summary_path:
            path = output_dir / st.summary_path
            io.write_json(path, summary)
            tracker.log_artifact(path)
    return summary


__all__ = ["latency_summary", "pick_segment", "replay", "run"]
