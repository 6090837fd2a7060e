"""Checks across sections: what one section's values demand of another's.

Each section's own ``validate`` checks its values alone; these run after all of them, on the
typed root, and each names the key to change. They hold for the whole pipeline, so every
stage refuses a configuration a later stage could not run (before it writes or deletes
anything).
"""

from __future__ import annotations

from typing import Any

from dynocc.config.checks import require

# SalsaNext (the segmenter) halves H and W four times and concatenates each level with its
# skip connection on the way up: both must be multiples of 2**4.
SEGMENTER_SIZE_MULTIPLE = 16


def check_sections(root: Any) -> None:
    """Raise ConfigError, naming the key, if one section's values do not fit another's.

    ``root``: the validated :class:`dynocc.config.schema.RootConfig` object.
    """
    check_segmenter_offsets_are_stored(root)
    check_grid_holds_the_sensor(root)
    if root.data.source == "sim":
        check_segments_hold_the_offsets(root)


def check_segmenter_offsets_are_stored(root: Any) -> None:
    """The segmenter reads the RGMs the store holds: ``segmenter.rgm_offsets`` must be among
    ``preprocess.rgm_offsets`` (the RGM-offset ablation's variants, set by dvc.yaml, too)."""
    stored = [int(k) for k in root.preprocess.rgm_offsets]
    read = [int(k) for k in root.segmenter.rgm_offsets]
    require(
        set(read) <= set(stored),
        "segmenter.rgm_offsets",
        read,
        f"among preprocess.rgm_offsets={stored} (the RGMs the grid store holds)",
    )


def check_segments_hold_the_offsets(root: Any) -> None:
    """A frame's RGM at offset ``k`` needs the sweep ``k`` frames earlier in its segment, so
    only frames ``k, k + 1, ...`` of a segment have it: a simulated segment needs more
    frames than the largest offset any stage reads, or the segmenter finds no frame."""
    offsets = [int(k) for k in root.preprocess.rgm_offsets]
    offsets += [int(k) for k in root.segmenter.rgm_offsets]
    largest = max(offsets)
    frames = root.data.sim.frames_per_segment
    require(
        frames > largest,
        "data.sim.frames_per_segment",
        frames,
        f"> {largest}, the largest RGM offset of preprocess.rgm_offsets / "
        "segmenter.rgm_offsets (no frame of a shorter segment has that RGM): raise it or "
        "lower the offsets",
    )


def check_grid_holds_the_sensor(root: Any) -> None:
    """The simulated LiDAR's mount (``data.sim.lidar.mount_xyz_m``, vehicle frame) must lie
    inside the grid: every ray is traced from its cell. Other sources carry their own
    sensor origin per frame; the ego footprint check (``grid``) covers the usual mounts."""
    if root.data.source != "sim":
        return
    half = root.grid.size_cells * root.grid.resolution_m / 2.0
    mount = [float(v) for v in root.data.sim.lidar.mount_xyz_m][:2]
    require(
        all(-half < v < half for v in mount),
        "grid.size_cells",
        root.grid.size_cells,
        f"large enough to hold the LiDAR mount (data.sim.lidar.mount_xyz_m x, y = {mount} m; "
        f"the grid reaches +-{half:.3g} m at grid.resolution_m={root.grid.resolution_m:.4g})",
    )
