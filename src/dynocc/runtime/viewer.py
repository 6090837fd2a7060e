"""Showing a stream: a live rerun viewer or recording (optional extra ``viewer``), and an
animated GIF of the replay (matplotlib's Pillow, always available).

rerun (``pip install 'dynocc[viewer]'``) gets, per sweep on the ``sweep`` and ``time``
timelines: ``lidar/points`` (the returns, vehicle frame, metres; ground grey, the rest by
height), ``grid/sgm`` and ``grid/dynamic_mask`` (segmentation images with the classes
named), ``grid/occupancy`` (the eOGM's occupancy probability), ``forecast/500ms``,
``forecast/1000ms``, ``forecast/1500ms`` (time ahead; predicted occupancy probability in the current
vehicle frame; the last predicted frame too, for a shorter horizon) and ``latency/<step>`` (milliseconds). Row 0 of every image is ahead of the
vehicle, column 0 its left (:mod:`dynocc.grids`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynocc import io
from dynocc.errors import ConfigError
from dynocc.grids import Cell
from dynocc.grids.evidential import occupancy_probability
from dynocc.grids.ground import finite_rows
from dynocc.runtime.forecaster import STEPS, ForecastRecord

FORECAST_SECONDS = (0.5, 1.0, 1.5)
GIF_FRAME_MS = 100  # real time at 10 Hz
GIF_SCALE = 2


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError(
            "the live viewer needs rerun-sdk: pip install 'dynocc[viewer]' (or rerun-sdk)"
        ) from None
    return rr


def shown_horizons(steps: int) -> list[int]:
    """Indices of the forecast frames the viewer shows: those of :data:`FORECAST_SECONDS`
    that exist, and the last one."""
    wanted = {int(round(s * 10)) - 1 for s in FORECAST_SECONDS} | {steps - 1}
    return sorted(i for i in wanted if 0 <= i < steps)


def _probability(masses: np.ndarray) -> np.ndarray:
    return np.asarray(occupancy_probability(np.asarray(masses, np.float32), axis=0), np.float32)


class RerunViewer:
    """Logs every record to rerun: a live viewer (``spawn=True``, needs a display) and/or a
    recording file (``recording``, ``.rrd``: open it later with ``rerun <file>``)."""

    def __init__(self, recording: Path | str | None = None, spawn: bool = False) -> None:
        rr = _rerun()
        if recording is None and not spawn:
            raise ConfigError("the rerun viewer needs a recording path or spawn=True")
        self.rr = rr
        self.stream = rr.RecordingStream("dynocc")
        self.recording = Path(recording) if recording is not None else None
        if spawn:
            self.stream.spawn()
        if self.recording is not None:
            self.recording.parent.mkdir(parents=True, exist_ok=True)
            self._partial = self.recording.with_name(f".{self.recording.name}.tmp")
            self.stream.save(self._partial)
        classes = [(int(c), c.name.lower()) for c in Cell]
        self.stream.log("grid/sgm", rr.AnnotationContext(classes), static=True)
        self.stream.log(
            "grid/dynamic_mask", rr.AnnotationContext([(0, "static"), (1, "dynamic")]), static=True
        )
        self.sweep = 0
        self._first_us: int | None = None

    def log(self, record: ForecastRecord, points: np.ndarray | None = None) -> None:
        rr, stream = self.rr, self.stream
        stream.set_time("sweep", sequence=self.sweep)
        if record.timestamp_us is not None:  # seconds since the first sweep
            if self._first_us is None:
                self._first_us = record.timestamp_us
            stream.set_time("time", duration=(record.timestamp_us - self._first_us) / 1e6)
        self.sweep += 1
        for step in (*STEPS, "total"):
            stream.log(f"latency/{step}", rr.Scalars(float(record.timings_ms.get(step, 0.0))))
        if not record.flags.accepted:
            return
        if points is not None and len(points):
            points = np.asarray(points, np.float32)[:, :3]
            points = points[finite_rows(points)]
            height = np.clip(points[:, 2] / 3.0, 0.0, 1.0)
            colours = np.stack([height, 0.4 + 0.6 * (1 - height), 1 - height], axis=1)
            stream.log("lidar/points", rr.Points3D(points, colors=colours, radii=0.03))
        stream.log("grid/sgm", rr.SegmentationImage(record.sgm))
        stream.log("grid/occupancy", rr.Image(_probability(record.eogm)))
        if record.dynamic_mask is not None:
            stream.log(
                "grid/dynamic_mask", rr.SegmentationImage(record.dynamic_mask.astype(np.uint8))
            )
        if record.future is not None:
            for index in shown_horizons(len(record.future)):
                stream.log(
                    f"forecast/{100 * (index + 1)}ms",
                    rr.Image(_probability(record.future[index])),
                )

    def close(self) -> None:
        self.stream.flush()
        if self.recording is not None:
            self.stream.disconnect()
            self._partial.replace(self.recording)


class GifWriter:
    """An animated GIF of the replay at real time: per sweep the SGM, the predicted dynamic
    mask, the eOGM's occupancy and the forecast at +0.5 / +1.0 / +1.5 s (occupancy
    probability, current vehicle frame; grey until the window is full), side by side."""

    TITLES = ("SGM", "dynamic", "eOGM", *(f"+{s:.1f} s" for s in FORECAST_SECONDS))

    def __init__(self, path: Path | str, max_frames: int = 600) -> None:
        self.path = Path(path)
        self.max_frames = max_frames
        self.frames: list[np.ndarray] = []

    def log(self, record: ForecastRecord, points: np.ndarray | None = None) -> None:
        from dynocc.viz.grids import mask_rgb, sgm_rgb

        if not record.flags.accepted or len(self.frames) >= self.max_frames:
            return
        shape = record.sgm.shape

        def grey(p: np.ndarray) -> np.ndarray:
            return np.repeat(p[..., None], 3, axis=2)

        panels = [
            sgm_rgb(record.sgm),
            mask_rgb(
                record.dynamic_mask if record.dynamic_mask is not None else np.zeros(shape, bool)
            ),
            grey(1.0 - _probability(record.eogm)),
        ]
        for seconds in FORECAST_SECONDS:
            index = int(round(seconds * 10)) - 1
            if record.future is not None and index < len(record.future):
                panels.append(grey(1.0 - _probability(record.future[index])))
            else:
                panels.append(np.full((*shape, 3), 0.5))
        gap = np.ones((shape[0], 2, 3))
        tiles = [p for panel in panels for p in (panel, gap)][:-1]
        image = (np.concatenate(tiles, axis=1) * 255).astype(np.uint8)
        self.frames.append(image.repeat(GIF_SCALE, axis=0).repeat(GIF_SCALE, axis=1))

    def close(self) -> None:
        from PIL import Image, ImageDraw

        if not self.frames:
            return
        width = self.frames[0].shape[1] // len(self.TITLES)
        images = []
        for n, frame in enumerate(self.frames):
            canvas = Image.new("RGB", (frame.shape[1], frame.shape[0] + 14), "white")
            canvas.paste(Image.fromarray(frame), (0, 14))
            draw = ImageDraw.Draw(canvas)
            for k, title in enumerate(self.TITLES):
                draw.text((k * width + 4, 1), title if k else f"{title}  #{n}", fill="black")
            images.append(canvas.convert("P", palette=Image.Palette.ADAPTIVE))
        with io.atomic_path(self.path, suffix=".gif") as tmp:
            images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=GIF_FRAME_MS,
                loop=0,
            )


__all__ = ["FORECAST_SECONDS", "GifWriter", "RerunViewer", "shown_horizons"]
