"""Showing a stream: a live rerun viewer or recording (optional extra ``viewer``); the
animated GIF of a replay is :class:`dynocc.viz.stream_gif.GifWriter`.

rerun (``pip install 'dynocc[viewer]'``) gets, per sweep on the ``sweep`` and ``time``
timelines: ``lidar/points`` (the returns, vehicle frame, metres; ground grey, the rest by
height), ``grid/sgm`` and ``grid/dynamic_mask`` (segmentation images with the classes
named), ``grid/occupancy`` (the eOGM's occupancy probability), ``forecast/500ms``,
``forecast/1000ms``, ``forecast/1500ms`` (time ahead; predicted occupancy probability in
the current vehicle frame; the last predicted frame too, for a shorter horizon) and
``latency/<step>`` (milliseconds). Row 0 of every image is ahead of the vehicle, column 0
its left (:mod:`dynocc.grids`).
"""

from __future__ import annotations

import ipaddress
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from dynocc.errors import ConfigError
from dynocc.grids import Cell
from dynocc.grids.evidential import occupancy_probability
from dynocc.grids.ground import finite_rows
from dynocc.runtime.records import STEPS, ForecastRecord

FORECAST_SECONDS = (0.5, 1.0, 1.5)
VIEWER_PORT = 9876  # rerun's own default
LOOPBACK = "127.0.0.1"


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError(
            "the live viewer needs rerun-sdk: pip install 'dynocc[viewer]' (or rerun-sdk)"
        ) from None
    return rr


def display_available(
    platform: str = sys.platform, environ: Mapping[str, str] = os.environ
) -> bool:
    """Whether a window can be shown: on Linux (and other X11/Wayland systems) only with
    ``DISPLAY`` or ``WAYLAND_DISPLAY`` set; macOS and Windows always have a desktop."""
    if platform.startswith(("darwin", "win", "cygwin")):
        return True
    return bool(environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"))


def require_viewer(spawn: bool, recording: bool) -> None:
    """Check, before any sweep, that what ``stream.viewer`` / ``stream.recording`` ask for
    can run: rerun-sdk importable and, for a live viewer, a display. ConfigError in one
    line otherwise (a headless machine is told to write a recording instead: serving the
    stream to a remote viewer would mean listening on the network)."""
    if not (spawn or recording):
        return
    _rerun()
    if spawn and not display_available():
        raise ConfigError(
            "stream.viewer=true needs a display and this machine has none (no DISPLAY or "
            "WAYLAND_DISPLAY): write a recording instead (stream.viewer=false "
            "stream.recording=outputs/stream/replay.rrd) and open it with `rerun <file>` "
            "where there is a display"
        )


def host_in_url(address: str) -> str:
    """``address`` as the host part of a URL (an IPv6 address in brackets)."""
    return f"[{address}]" if ipaddress.ip_address(address).version == 6 else address


def spawn_viewer(stream, address: str = LOOPBACK, port: int = VIEWER_PORT) -> str:
    """Start the rerun viewer listening on ``address:port`` only (the CLI's ``--bind``;
    rerun's own default is every interface) and connect ``stream`` to it; returns
    ``"<address>:<port>"``. A viewer already listening on ``port`` is reused as it is.
    ConfigError when the installed rerun-sdk cannot pass the bind address (never a viewer on
    every interface by default)."""
    import inspect

    try:
        from rerun._spawn import _spawn_viewer

        binds = "extra_args" in inspect.signature(_spawn_viewer).parameters
    except ImportError:
        binds = False
    if not binds:
        raise ConfigError(
            "this rerun-sdk cannot bind its viewer to stream.viewer_address: "
            "pip install -U rerun-sdk (or write stream.recording instead)"
        )
    _spawn_viewer(port=port, extra_args=["--bind", address])
    ip = ipaddress.ip_address(address)
    local = ("::1" if ip.version == 6 else LOOPBACK) if ip.is_unspecified else address
    stream.connect_grpc(f"rerun+http://{host_in_url(local)}:{port}/proxy")
    return f"{host_in_url(address)}:{port}"


def shown_horizons(steps: int) -> list[int]:
    """Indices of the forecast frames the viewer shows: those of :data:`FORECAST_SECONDS`
    that exist, and the last one."""
    wanted = {int(round(s * 10)) - 1 for s in FORECAST_SECONDS} | {steps - 1}
    return sorted(i for i in wanted if 0 <= i < steps)


def _probability(masses: np.ndarray) -> np.ndarray:
    return np.asarray(occupancy_probability(np.asarray(masses, np.float32), axis=0), np.float32)


class RerunViewer:
    """Logs every record to rerun: a live viewer (``spawn=True``, needs a display; it
    listens on ``address:port`` only, logged in one line) and/or a recording file
    (``recording``, ``.rrd``: open it later with ``rerun <file>``), written to a hidden
    temp file beside it and renamed on :meth:`close`; :meth:`abort` removes it."""

    def __init__(
        self,
        recording: Path | str | None = None,
        spawn: bool = False,
        address: str = LOOPBACK,
        port: int = VIEWER_PORT,
    ) -> None:
        rr = _rerun()
        if recording is None and not spawn:
            raise ConfigError("the rerun viewer needs a recording path or spawn=True")
        self.rr = rr
        self.stream = rr.RecordingStream("dynocc")
        self.recording = Path(recording) if recording is not None else None
        self._partial: Path | None = None
        try:
            if spawn:
                where = spawn_viewer(self.stream, address, port)
                print(f"viewer: rerun listens on {where} (stream.viewer_address)")
            if self.recording is not None:
                self.recording.parent.mkdir(parents=True, exist_ok=True)
                self._partial = self.recording.with_name(f".{self.recording.name}.tmp")
                self.stream.save(self._partial)
            classes = [(int(c), c.name.lower()) for c in Cell]
            self.stream.log("grid/sgm", rr.AnnotationContext(classes), static=True)
            mask_classes = rr.AnnotationContext([(0, "static"), (1, "dynamic")])
            self.stream.log("grid/dynamic_mask", mask_classes, static=True)
        except BaseException:
            self.abort()
            raise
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
        """Flush; the recording (if any) appears complete under its name."""
        self.stream.flush()
        if self._partial is not None:
            self.stream.disconnect()
            self._partial.replace(self.recording)
            self._partial = None

    def abort(self) -> None:
        """Stop logging and remove the partial recording (an interrupted or failed replay;
        after :meth:`close`, nothing to remove)."""
        try:
            self.stream.disconnect()
        finally:
            if self._partial is not None:
                self._partial.unlink(missing_ok=True)
                self._partial = None


__all__ = [
    "FORECAST_SECONDS",
    "LOOPBACK",
    "VIEWER_PORT",
    "RerunViewer",
    "display_available",
    "require_viewer",
    "shown_horizons",
    "spawn_viewer",
]
