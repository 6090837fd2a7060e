"""Sweep setup: primitive culling and azimuth binning (numpy + a small numba CSR builder).

Primitives beyond ``max_range_m`` are culled; each remaining primitive's bounding sphere,
seen from the sensor, subtends an azimuth interval that is exact under pitch and roll
because it is computed in the sensor frame. Primitives are binned by column in CSR lists
sorted by their nearest possible distance. Positions are made relative to the sensor
origin (world axes), metres.
"""

from __future__ import annotations

import numpy as np
from numba import njit

_KIND_BOX = 0
_KIND_CYLINDER = 1
_KIND_SPHERE = 2


def _bin_primitives(scene, origin, rotation, azimuths, max_range, exclude_objects):
    """Cull primitives beyond range and bin the rest by the columns they may cover.

    Returns the primitive arrays the kernel consumes (see :func:`_cast_rays`).
    """
    prims = scene.primitives
    box_center = np.asarray(prims.box_center, np.float64).reshape(-1, 3)
    box_size = np.asarray(prims.box_size, np.float64).reshape(-1, 3)
    box_yaw = np.asarray(prims.box_yaw, np.float64).reshape(-1)
    cyl_xy = np.asarray(prims.cyl_center_xy, np.float64).reshape(-1, 2)
    cyl_radius = np.asarray(prims.cyl_radius, np.float64).reshape(-1)
    cyl_z = np.asarray(prims.cyl_z, np.float64).reshape(-1, 2)
    sph_center = np.asarray(prims.sph_center, np.float64).reshape(-1, 3)
    sph_radius = np.asarray(prims.sph_radius, np.float64).reshape(-1)

    num_box, num_cyl, num_sph = box_center.shape[0], cyl_xy.shape[0], sph_center.shape[0]
    cyl_center = np.column_stack((cyl_xy, 0.5 * (cyl_z[:, 0] + cyl_z[:, 1])))
    cyl_half_height = 0.5 * np.abs(cyl_z[:, 1] - cyl_z[:, 0])

    bound_center = np.concatenate((box_center, cyl_center, sph_center))
    bound_radius = np.concatenate(
        (
            0.5 * np.linalg.norm(box_size, axis=1),
            np.hypot(cyl_radius, cyl_half_height),
            sph_radius,
        )
    )
    kind = np.concatenate(
        (
            np.full(num_box, _KIND_BOX, np.int32),
            np.full(num_cyl, _KIND_CYLINDER, np.int32),
            np.full(num_sph, _KIND_SPHERE, np.int32),
        )
    )
    index_in_kind = np.concatenate(
        (np.arange(num_box), np.arange(num_cyl), np.arange(num_sph))
    ).astype(np.int32)
    object_index = np.concatenate(
        (
            np.asarray(prims.box_object).reshape(-1),
            np.asarray(prims.cyl_object).reshape(-1),
            np.asarray(prims.sph_object).reshape(-1),
        )
    ).astype(np.int32)

    relative = bound_center - origin
    distance = np.linalg.norm(relative, axis=1)
    near = distance - bound_radius
    keep = near < max_range
    excluded = np.asarray(list(exclude_objects), dtype=np.int64)
    if excluded.size:
        keep &= ~np.isin(object_index, excluded)
    order = np.flatnonzero(keep)
    order = order[np.argsort(near[order], kind="stable")]

    kind, index_in_kind, object_index = kind[order], index_in_kind[order], object_index[order]
    relative, bound_radius, near = relative[order], bound_radius[order], near[order]

    # Azimuth interval of each bounding sphere in the sensor frame (vehicle axes), where
    # a column's rays span a vertical half-plane.
    relative_sensor = relative @ rotation
    horizontal = np.hypot(relative_sensor[:, 0], relative_sensor[:, 1])
    center_azimuth = np.arctan2(relative_sensor[:, 1], relative_sensor[:, 0])
    full_circle = horizontal <= bound_radius
    half_width = np.arcsin(np.clip(bound_radius / np.maximum(horizontal, 1e-300), 0.0, 1.0))
    num_columns = azimuths.shape[0]
    columns_per_rad = num_columns / (2.0 * np.pi)
    # Column c is at azimuth -pi + (c + 0.5) / columns_per_rad; one column of margin.
    first = (
        np.ceil((center_azimuth - half_width + np.pi) * columns_per_rad - 0.5).astype(np.int64) - 1
    )
    last = (
        np.floor((center_azimuth + half_width + np.pi) * columns_per_rad - 0.5).astype(np.int64) + 1
    )
    full_circle |= (last - first + 1) >= num_columns
    first[full_circle] = 0
    last[full_circle] = num_columns - 1

    column_start, column_items = _build_column_lists(first, last, num_columns)

    box_cos = np.cos(box_yaw)
    box_sin = np.sin(box_yaw)
    box_offset = origin - box_center
    # Sensor origin in each box's frame (rotation by -yaw about z).
    box_local_origin = np.column_stack(
        (
            box_cos * box_offset[:, 0] + box_sin * box_offset[:, 1],
            -box_sin * box_offset[:, 0] + box_cos * box_offset[:, 1],
            box_offset[:, 2],
        )
    )
    cyl_bottom_top = np.column_stack((cyl_z.min(axis=1), cyl_z.max(axis=1)))

    return (
        column_start,
        column_items,
        kind,
        index_in_kind,
        object_index,
        np.ascontiguousarray(near),
        np.ascontiguousarray(relative),
        np.ascontiguousarray(bound_radius**2),
        np.ascontiguousarray(box_local_origin),
        np.ascontiguousarray(box_cos),
        np.ascontiguousarray(box_sin),
        np.ascontiguousarray(0.5 * np.abs(box_size)),
        np.ascontiguousarray(cyl_xy - origin[:2]),
        np.ascontiguousarray(cyl_radius**2),
        np.ascontiguousarray(cyl_bottom_top - origin[2]),
        np.ascontiguousarray(sph_center - origin),
        np.ascontiguousarray(sph_radius**2),
    )


@njit(cache=True)
def _build_column_lists(first, last, num_columns):
    """CSR lists of candidates per column; columns ``first[k]..last[k]`` wrap modulo W.

    Candidates keep their input order (sorted by near distance), so each list is sorted.
    """
    counts = np.zeros(num_columns + 1, np.int64)
    for k in range(first.shape[0]):
        for c in range(first[k], last[k] + 1):
            counts[(c % num_columns) + 1] += 1
    for c in range(num_columns):
        counts[c + 1] += counts[c]
    items = np.empty(counts[num_columns], np.int32)
    fill = counts[:num_columns].copy()
    for k in range(first.shape[0]):
        for c in range(first[k], last[k] + 1):
            column = c % num_columns
            items[fill[column]] = k
            fill[column] += 1
    return counts, items
