"""Replay a recorded segment of any source through the streaming forecaster.

``python pipelines/stream.py`` (a Hydra app, not a DVC stage) opens ``data.source`` as the
stages do, builds :class:`~dynocc.runtime.StreamingForecaster` from the pipeline's models
(``stream.models_dir``, ``stream.predictor``) and feeds it one segment sweep by sweep, at the
sensor's 10 Hz (``stream.realtime=true``) or as fast as it goes, printing a latency line
every ``stream.summary_every`` sweeps. Optional outputs: a live rerun viewer, a rerun
recording, an animated GIF in the report's colours with a legend
(:class:`dynocc.viz.stream_gif.GifWriter`), and the latency summary as JSON; the summary is
also logged to one MLflow run (``stream``).

Every output path and the viewer are checked before the models load (:func:`check_outputs`,
:func:`dynocc.runtime.viewer.require_viewer`): a path that cannot be written is one
:class:`~dynocc.errors.OutputError` line (exit status 5) naming the key, the path and the
cause; a viewer that cannot be shown (no rerun-sdk, no display) one
:class:`~dynocc.errors.ConfigError` line (exit status 2). Each output appears complete under
its name or not at all: an interrupted or failed replay (Ctrl-C, SIGTERM, an exception)
removes the partial recording and writes no GIF; the summary is written before the GIF and
the recording are finished.
"""

from __future__ import annotations

import errno
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig

from dynocc import io
from dynocc.config import validate_config
from dynocc.data.frame import Segment
from dynocc.data.sources import open_segments
from dynocc.errors import ConfigError, OutputError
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
        "warmup_sweeps": warmup,
        "timed_sweeps": len(timed),
    }
    for step in (*STEPS, "total"):
        values = np.array([r.timings_ms.get(step, 0.0) for r in timed])
        if values.size:
            summary[f"{step}_ms_p50"] = round(float(np.percentile(values, 50)), 3)
            summary[f"{step}_ms_p99"] = round(float(np.percentile(values, 99)), 3)
    return summary


def _summary_line(done: int, total: int, summary: dict) -> str:
    if "total_ms_p50" not in summary:
        return (
            f"sweep {done}/{total}: no timed sweep (the first {summary['warmup_sweeps']} warm "
            "up the forecaster; only accepted sweeps after them are timed)"
        )
    parts = ", ".join(
        f"{step} {summary[f'{step}_ms_p50']:.1f}" for step in STEPS if f"{step}_ms_p50" in summary
    )
    return (
        f"sweep {done}/{total}: total p50 {summary['total_ms_p50']:.1f} ms, "
        f"p99 {summary['total_ms_p99']:.1f} ms ({parts} ms p50)"
    )


OUTPUT_KEYS = ("recording", "gif", "summary_path")  # the keys of stream that name a file


def check_output_path(key: str, path: Path) -> None:
    """:class:`~dynocc.errors.OutputError` (exit status 5) naming ``stream.<key>``, ``path``
    and the cause unless ``path`` can be written: not a folder, not under a file, its folder
    there or creatable (made now) and writable (a probe file is created and removed)."""

    def refuse(code: int, cause: str) -> None:
        raise OutputError(code, f"stream.{key}: cannot write {path}: {cause}")

    if path.is_dir():
        refuse(errno.EISDIR, "it is a folder")
    for folder in path.parents:
        if folder.exists():
            if not folder.is_dir():
                refuse(errno.ENOTDIR, f"{folder} is a file, not a folder")
            break
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(handle)
        os.unlink(probe)
    except OSError as failure:
        refuse(failure.errno or errno.EIO, (failure.strerror or type(failure).__name__).lower())


def check_outputs(stream: DictConfig, output_dir: Path) -> dict[str, Path]:
    """The output paths ``stream`` asks for (key of :data:`OUTPUT_KEYS` -> path under
    ``output_dir``), each checked by :func:`check_output_path`, no two the same."""
    outputs = {key: output_dir / stream[key] for key in OUTPUT_KEYS if stream[key]}
    for key, path in outputs.items():
        check_output_path(key, path)
    seen: dict[Path, str] = {}
    for key, path in outputs.items():
        other = seen.setdefault(path.resolve(), key)
        if other != key:
            raise ConfigError(f"stream.{key} and stream.{other} are the same file {path}")
    return outputs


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
    from dynocc.runtime.viewer import RerunViewer, require_viewer
    from dynocc.stages import tracked_run
    from dynocc.viz.stream_gif import GifWriter

    cfg = validate_config(cfg)
    st = cfg.stream
    outputs = check_outputs(st, output_dir)
    require_viewer(spawn=bool(st.viewer), recording="recording" in outputs)
    torch.set_num_threads(int(cfg.trainer.num_threads))
    forecaster = StreamingForecaster.from_run(
        st.models_dir,
        predictor=st.predictor,
        precision=str(st.precision),
        backend=st.backend,
        observed_frames=st.observed_frames,
    )
    segment = pick_segment(open_segments(cfg.data), st.segment)
    with tracked_run(cfg, "stream", sweep=sweep) as tracker:
        sinks: list = []
        try:
            if st.viewer or "recording" in outputs:
                sinks.append(
                    RerunViewer(
                        recording=outputs.get("recording"),
                        spawn=bool(st.viewer),
                        address=st.viewer_address,
                    )
                )
            if "gif" in outputs:
                sinks.append(GifWriter(outputs["gif"]))
            print(
                f"stream: segment {segment.name} ({segment.num_frames} sweeps) through "
                f"{st.predictor or 'no predictor'}, {forecaster.backend} in "
                f"{'bf16' if forecaster.precision == 'bf16' else '32 bits'}, "
                f"{torch.get_num_threads()} threads, "
                f"{'real time' if st.realtime else 'as fast as possible'}"
            )
            _, summary = replay(
                forecaster,
                segment,
                max_frames=st.max_frames,
                realtime=st.realtime,
                sinks=sinks,
                summary_every=st.summary_every,
            )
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
            if "summary_path" in outputs:
                io.write_json(outputs["summary_path"], summary)
                tracker.log_artifact(outputs["summary_path"])
            for sink in sinks:
                sink.close()
        except BaseException:  # a sink closed already keeps its output; the others drop theirs
            abort_sinks(sinks)
            raise
    return summary


def abort_sinks(sinks: list) -> None:
    """``abort()`` every sink that has one (each removes what it had half-written, a closed
    one nothing); a sink that fails to abort does not keep the others from it."""
    for sink in sinks:
        try:
            getattr(sink, "abort", lambda: None)()
        except Exception as failure:  # the replay's own error is the one to report
            log.warning("could not clean up %s: %s", type(sink).__name__, failure)


__all__ = [
    "OUTPUT_KEYS",
    "abort_sinks",
    "check_output_path",
    "check_outputs",
    "latency_summary",
    "pick_segment",
    "replay",
    "run",
]
