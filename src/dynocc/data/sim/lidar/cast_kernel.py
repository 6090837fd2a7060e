"""Numba kernel casting every ray of a sweep against the binned primitives and terrain.

Each ray tests only its column's candidates (sorted by near distance) and stops once the
next candidate cannot beat the current hit; then the terrain is marched up to that hit.
The kernel is serial (one core); parallelise across sweeps if needed.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dynocc.data.sim.lidar.binning import _KIND_BOX, _KIND_CYLINDER
from dynocc.data.sim.lidar.ray_shapes import _ray_box, _ray_cylinder, _ray_sphere
from dynocc.data.sim.lidar.ray_terrain import _ray_terrain
from dynocc.data.sim.scene import NO_HIT, TERRAIN_HIT


@njit(cache=True)
def _cast_rays(
    origin,
    rotation,
    sin_incl,
    cos_incl,
    cos_az,
    sin_az,
    max_range,
    column_start,
    column_items,
    kind,
    index_in_kind,
    object_index,
    near,
    bound_center,
    bound_radius2,
    box_local_origin,
    box_cos,
    box_sin,
    box_half,
    cyl_center_xy,
    cyl_radius2,
    cyl_bottom_top,
    sph_center,
    sph_radius2,
    heights,
    x0,
    y0,
    resolution,
    i_lo,
    j_lo,
    block,
    block_max,
    group,
    group_max,
    h_max,
    out_range,
    out_hit,
):
    """Fill ``out_range`` (metres, inf without a hit) and ``out_hit`` for every ray.

    Primitive positions are relative to the sensor origin (world axes); see
    :func:`_bin_primitives` for the layout.
    """
    num_beams = sin_incl.shape[0]
    num_columns = cos_az.shape[0]
    for c in range(num_columns):
        start, stop = column_start[c], column_start[c + 1]
        for b in range(num_beams):
            vx = cos_incl[b] * cos_az[c]
            vy = cos_incl[b] * sin_az[c]
            vz = sin_incl[b]
            dx = rotation[0, 0] * vx + rotation[0, 1] * vy + rotation[0, 2] * vz
            dy = rotation[1, 0] * vx + rotation[1, 1] * vy + rotation[1, 2] * vz
            dz = rotation[2, 0] * vx + rotation[2, 1] * vy + rotation[2, 2] * vz
            best = max_range
            best_object = NO_HIT
            for item in range(start, stop):
                p = column_items[item]
                if near[p] >= best:
                    break  # lists are sorted by near distance
                px, py, pz = bound_center[p, 0], bound_center[p, 1], bound_center[p, 2]
                along = px * dx + py * dy + pz * dz
                miss2 = px * px + py * py + pz * pz - along * along
                if miss2 > bound_radius2[p] or along * along > bound_radius2[p] and along < 0:
                    continue  # misses the bounding sphere
                k = index_in_kind[p]
                if kind[p] == _KIND_BOX:
                    t = _ray_box(box_local_origin, box_cos, box_sin, box_half, dx, dy, dz, k)
                elif kind[p] == _KIND_CYLINDER:
                    t = _ray_cylinder(cyl_center_xy, cyl_radius2, cyl_bottom_top, dx, dy, dz, k)
                else:
                    t = _ray_sphere(sph_center, sph_radius2, dx, dy, dz, k)
                if t < best:
                    best = t
                    best_object = object_index[p]
            t = _ray_terrain(
                origin,
                dx,
                dy,
                dz,
                best,
                heights,
                x0,
                y0,
                resolution,
                i_lo,
                j_lo,
                block,
                block_max,
                group,
                group_max,
                h_max,
            )
            if t < best:
                best = t
                best_object = TERRAIN_HIT
            out_range[b, c] = best if best_object != NO_HIT else np.inf
            out_hit[b, c] = best_object
