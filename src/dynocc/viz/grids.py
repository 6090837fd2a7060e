"""Grids in the paper's colours. Arrays follow ``dynocc.grids`` (row 0 ahead, column 0 left),
so ``imshow`` with its default origin shows what is ahead at the top."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dynocc.grids import Cell  # noqa: E402

SGM_COLOURS = {
    Cell.OCCLUDED: (0.0, 0.0, 1.0),  # blue
    Cell.FREE: (1.0, 1.0, 0.0),  # yellow
    Cell.OCCUPIED: (0.0, 1.0, 1.0),  # cyan
    Cell.EGO: (0.55, 0.0, 0.0),  # dark red
}
RGM_CHANGE = (0.0, 0.8, 0.0)  # green
RGM_NONE = (0.45, 0.0, 0.55)  # purple
MASK_DYNAMIC = (1.0, 1.0, 1.0)
MASK_STATIC = (0.0, 0.0, 0.0)
#: The eOGM colours of :func:`eogm_rgb` (a cell's colour mixes them by its masses).
EOGM_COLOURS = {
    "occupied": (1.0, 0.0, 0.0),  # red: m(O)
    "free": (0.0, 0.0, 1.0),  # blue: m(F)
    "unknown": (0.0, 1.0, 0.0),  # green: 1 - m(O) - m(F)
}
#: The sequential colour map of :func:`occupancy_error` images (0 white, 1 dark purple).
ERROR_CMAP = "Purples"


def sgm_rgb(sgm: np.ndarray) -> np.ndarray:
    """``(H, W)`` uint8 classes -> ``(H, W, 3)`` float RGB."""
    palette = np.zeros((256, 3))
    for cell, colour in SGM_COLOURS.items():
        palette[int(cell)] = colour
    return palette[sgm]


def rgm_rgb(rgm: np.ndarray) -> np.ndarray:
    """``(H, W)`` {0, 1} -> RGB: green where the class changed, purple elsewhere."""
    return np.where(rgm[..., None] > 0, np.array(RGM_CHANGE), np.array(RGM_NONE))


def eogm_rgb(masses: np.ndarray) -> np.ndarray:
    """``(2, H, W)`` masses (m(O), m(F)) -> RGB: red occupied, blue free, green unknown."""
    occupied = np.clip(masses[0].astype(np.float32), 0, 1)
    free = np.clip(masses[1].astype(np.float32), 0, 1)
    unknown = np.clip(1.0 - occupied - free, 0, 1)
    return np.stack([occupied, unknown, free], axis=-1)


def eogm_legend_handles() -> list:
    """Matplotlib legend handles of :data:`EOGM_COLOURS` (for ``legend(handles=...)``)."""
    from matplotlib.patches import Patch

    return [Patch(facecolor=c, edgecolor="black", label=n) for n, c in EOGM_COLOURS.items()]


def occupancy_error(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``|p - p_truth|`` ``(H, W)`` in [0, 1] of two ``(2, H, W)`` mass grids, where
    ``p = 0.5 m(O) + 0.5 (1 - m(F))`` is the occupancy probability
    (:func:`dynocc.grids.evidential.occupancy_probability`)."""
    from dynocc.grids.evidential import occupancy_probability

    p = occupancy_probability(np.asarray(predicted, np.float32), axis=0)
    p_truth = occupancy_probability(np.asarray(truth, np.float32), axis=0)
    return np.abs(p - p_truth)


#: The outline colour of :func:`outline_rgb` (yellow: apart from the eOGM's red, green, blue).
OUTLINE_COLOUR = (1.0, 1.0, 0.0)


def mask_boundary(mask: np.ndarray) -> np.ndarray:
    """The boundary cells ``(H, W)`` bool of a ``(H, W)`` mask: the cells of ``mask`` with
    a 4-neighbour outside it (off the grid counts as outside), i.e. ``mask & ~erosion(mask)``
    with the 4-connected cross."""
    mask = np.asarray(mask, bool)
    inner = np.pad(mask, 1, constant_values=False)
    eroded = (
        inner[1:-1, 1:-1] & inner[:-2, 1:-1] & inner[2:, 1:-1] & inner[1:-1, :-2] & inner[1:-1, 2:]
    )
    return mask & ~eroded


def outline_rgb(
    rgb: np.ndarray, mask: np.ndarray, colour: tuple[float, float, float] = OUTLINE_COLOUR
) -> np.ndarray:
    """``(H, W, 3)`` RGB with the boundary cells of ``mask`` (``(H, W)`` bool,
    :func:`mask_boundary`) painted ``colour``; the cells inside and outside keep their
    colour. A new array; ``rgb`` is unchanged."""
    out = np.array(rgb, dtype=np.float64 if rgb.dtype.kind != "f" else rgb.dtype, copy=True)
    out[mask_boundary(mask)] = colour
    return out


def mask_rgb(mask: np.ndarray) -> np.ndarray:
    return np.where(mask[..., None], np.array(MASK_DYNAMIC), np.array(MASK_STATIC))


def grid_panels(
    panels: list[tuple[str, np.ndarray]], title: str = "", extent_m: float | None = None
):
    """One row of RGB grid images with titles; axes in metres when ``extent_m`` is given."""
    figure, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.6), squeeze=False)
    for axis, (name, image) in zip(axes[0], panels):
        kwargs = {}
        if extent_m is not None:
            kwargs["extent"] = (-extent_m, extent_m, -extent_m, extent_m)
        axis.imshow(image, interpolation="nearest", **kwargs)
        axis.set_title(name, fontsize=10)
        if extent_m is None:
            axis.set_axis_off()
        else:
            axis.set_xlabel("-y (m)")
            axis.set_ylabel("x (m, ahead is up)")
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    return figure


def grid_table(rows: list[tuple], column_titles: list[str], title: str = ""):
    """A table of RGB grid images: one row per ``(label, images)`` or ``(label, images,
    titles)``, one column per title (e.g. the paper's Fig. 4: ground truth and each model's
    predictions at several horizons). A row with its own ``titles`` (e.g. observed frames
    at their own times) shows them over its cells; ``column_titles`` go over the first row
    without."""
    columns = len(column_titles)
    header_row = next((r for r, row in enumerate(rows) if len(row) < 3), 0)
    figure, axes = plt.subplots(
        len(rows), columns, figsize=(2.4 * columns, 2.5 * len(rows)), squeeze=False
    )
    for r, (label, images, *own) in enumerate(rows):
        cell_titles = own[0] if own else None
        for c in range(columns):
            axis = axes[r][c]
            axis.set_xticks([])
            axis.set_yticks([])
            if c < len(images) and images[c] is not None:
                axis.imshow(images[c], interpolation="nearest")
            else:
                axis.set_axis_off()
            if cell_titles is not None and c < len(cell_titles):
                axis.set_title(cell_titles[c], fontsize=9)
            elif r == header_row:
                axis.set_title(column_titles[c], fontsize=9)
            if c == 0:
                axis.set_ylabel(label, fontsize=9)
    top = 1.0
    if title:
        figure.suptitle(title, fontsize=10)
        top = 1.0 - 0.45 / figure.get_figheight()  # room for the title above the column titles
    figure.tight_layout(rect=(0, 0, 1, top))
    return figure
