"""An animated GIF of a replayed stream (``stream.gif``) in the report's colours.

Per accepted sweep, side by side: the SGM (:data:`dynocc.viz.grids.SGM_COLOURS`), the
predicted dynamic mask (white dynamic, black static), the eOGM and the forecast at +0.5 /
+1.0 / +1.5 s (current vehicle frame), both in the eOGM colours of
:func:`dynocc.viz.grids.eogm_rgb` (red occupied, blue free, green unknown; a forecast is
grey until the window is full). A title strip names the panels and a legend strip under
them names the colours. Row 0 of every panel is ahead of the vehicle (:mod:`dynocc.grids`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dynocc import io
from dynocc.grids import Cell
from dynocc.viz.grids import (
    EOGM_COLOURS,
    MASK_DYNAMIC,
    SGM_COLOURS,
    eogm_rgb,
    mask_rgb,
    sgm_rgb,
)

FORECAST_PANELS_S = (0.5, 1.0, 1.5)  # the forecast panels, seconds ahead
FRAME_MS = 100  # real time at 10 Hz
SCALE = 2  # pixels per grid cell
GAP_PX = 2  # white columns between panels (before scaling)
TITLE_PX = 18
LEGEND_PX = 20
FONT_PX = 12
WAITING_GREY = 0.5  # a forecast panel before the window is full
TITLES = ("SGM", "dynamic", "eOGM", *(f"forecast +{s:.1f} s" for s in FORECAST_PANELS_S))


def legend_entries() -> list[tuple[str, tuple[float, float, float]]]:
    """``(text, RGB in [0, 1])`` of the legend strip, panel by panel."""
    sgm = {
        Cell.OCCUPIED: "occupied",
        Cell.FREE: "free",
        Cell.OCCLUDED: "occluded",
        Cell.EGO: "ego",
    }
    return [
        *((f"eOGM {name}", colour) for name, colour in EOGM_COLOURS.items()),
        ("forecast waiting", (WAITING_GREY,) * 3),
        *((f"SGM {text}", SGM_COLOURS[cell]) for cell, text in sgm.items()),
        ("dynamic", MASK_DYNAMIC),
    ]


class GifWriter:
    """A sink of :func:`dynocc.runtime.replay.replay`: collects one frame per accepted
    record (``sgm (H, W)``, ``dynamic_mask (H, W)`` or None, ``eogm (2, H, W)``, ``future
    (S, 2, H, W)`` or None, ``flags.accepted``) and writes the GIF on :meth:`close`, at
    most ``max_frames`` frames (:meth:`abort`: none). A frame is
    ``SCALE * (6 W + 5 GAP_PX)`` pixels wide and ``SCALE * H + TITLE_PX + LEGEND_PX`` high
    (a legend line more where a narrow grid needs it)."""

    def __init__(self, path: Path | str, max_frames: int = 600) -> None:
        self.path = Path(path)
        self.max_frames = max_frames
        self.frames: list[np.ndarray] = []

    def log(self, record: Any, points: np.ndarray | None = None) -> None:
        if not record.flags.accepted or len(self.frames) >= self.max_frames:
            return
        self.frames.append(record_image(record))

    def abort(self) -> None:
        """Drop the frames and write nothing (an interrupted or failed replay)."""
        self.frames.clear()

    def close(self) -> None:
        """Write the GIF through a hidden temp file beside it, renamed when complete (removed
        when the write fails or is interrupted)."""
        from PIL import Image

        if not self.frames:
            return
        images = [
            Image.fromarray(framed(frame, n)).convert("P", palette=Image.Palette.ADAPTIVE)
            for n, frame in enumerate(self.frames)
        ]
        with io.atomic_path(self.path, suffix=".gif") as tmp:
            images[0].save(
                tmp,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=FRAME_MS,
                loop=0,
            )


def record_image(record: Any) -> np.ndarray:
    """The panels of one record side by side: ``(SCALE H, SCALE (6 W + 5 GAP_PX), 3)``
    uint8 RGB."""
    shape = record.sgm.shape
    mask = record.dynamic_mask if record.dynamic_mask is not None else np.zeros(shape, bool)
    panels = [sgm_rgb(record.sgm), mask_rgb(mask), eogm_rgb(record.eogm)]
    for seconds in FORECAST_PANELS_S:
        index = int(round(seconds * 10)) - 1
        if record.future is not None and index < len(record.future):
            panels.append(eogm_rgb(record.future[index]))
        else:
            panels.append(np.full((*shape, 3), WAITING_GREY))
    gap = np.ones((shape[0], GAP_PX, 3))
    tiles = [p for panel in panels for p in (panel, gap)][:-1]
    image = (np.concatenate(tiles, axis=1) * 255).round().astype(np.uint8)
    return image.repeat(SCALE, axis=0).repeat(SCALE, axis=1)


def framed(image: np.ndarray, number: int) -> np.ndarray:
    """``image`` (:func:`record_image`) with the title strip above (each panel's name, the
    sweep ``number`` on the first) and the legend below, in as many lines of
    ``LEGEND_PX`` as the width needs; uint8 RGB."""
    from PIL import Image, ImageDraw, ImageFont

    try:
        font = ImageFont.load_default(size=FONT_PX)
    except (TypeError, OSError):  # a Pillow without FreeType: its small bitmap font
        font = ImageFont.load_default()
    height, width = image.shape[:2]
    measure = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lines: list[list[tuple[int, str, tuple]]] = [[]]  # per line: (x, text, colour)
    x = 4
    for text, colour in legend_entries():
        step = 16 + int(measure.textlength(text, font=font)) + 16
        if lines[-1] and x + step > width:
            lines.append([])
            x = 4
        lines[-1].append((x, text, colour))
        x += step
    canvas = Image.new("RGB", (width, height + TITLE_PX + LEGEND_PX * len(lines)), "white")
    canvas.paste(Image.fromarray(image), (0, TITLE_PX))
    draw = ImageDraw.Draw(canvas)
    panel = width // len(TITLES)
    for k, title in enumerate(TITLES):
        label = title if k else f"{title}  #{number}"
        draw.text((k * panel + 4, 2), label, fill="black", font=font)
    for row, entries in enumerate(lines):
        top = TITLE_PX + height + LEGEND_PX * row + 4
        for x, text, colour in entries:
            fill = tuple(int(round(255 * c)) for c in colour)
            draw.rectangle((x, top, x + 12, top + 12), fill=fill, outline="black")
            draw.text((x + 16, top - 1), text, fill="black", font=font)
    return np.asarray(canvas)


__all__ = ["FORECAST_PANELS_S", "GifWriter", "framed", "legend_entries", "record_image"]
