"""Numba kernels: ray intersection with oriented boxes, vertical cylinders and spheres.

Directions are unit vectors in the world frame, positions are relative to the sensor
origin; all return the ray parameter (= range, metres) of the nearest entry at t > 0, or
inf. A ray starting inside a solid does not see that solid.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def _slab(origin, direction, half, t_near, t_far):
    """Clip ``[t_near, t_far]`` to the slab ``|origin + t direction| <= half``."""
    if abs(direction) < 1e-15:
        if abs(origin) > half:
            return 1.0, 0.0
        return t_near, t_far
    inverse = 1.0 / direction
    t0 = (-half - origin) * inverse
    t1 = (half - origin) * inverse
    if t0 > t1:
        t0, t1 = t1, t0
    return max(t_near, t0), min(t_far, t1)


@njit(cache=True)
def _ray_box(local_origin, cos_yaw, sin_yaw, half, dx, dy, dz, b):
    """Ray vs box ``b`` (``local_origin``: sensor in the box frame)."""
    local_dx = cos_yaw[b] * dx + sin_yaw[b] * dy
    local_dy = -sin_yaw[b] * dx + cos_yaw[b] * dy
    t_near, t_far = _slab(local_origin[b, 0], local_dx, half[b, 0], -np.inf, np.inf)
    t_near, t_far = _slab(local_origin[b, 1], local_dy, half[b, 1], t_near, t_far)
    t_near, t_far = _slab(local_origin[b, 2], dz, half[b, 2], t_near, t_far)
    if t_near > t_far or t_near <= 0.0:
        return np.inf
    return t_near


@njit(cache=True)
def _ray_cylinder(center_xy, radius2, bottom_top, dx, dy, dz, k):
    """Ray vs vertical cylinder ``k``: side interval intersected with the cap slab."""
    a = dx * dx + dy * dy
    ox = -center_xy[k, 0]
    oy = -center_xy[k, 1]
    c = ox * ox + oy * oy - radius2[k]
    if a < 1e-24:
        if c > 0.0:
            return np.inf
        t_near, t_far = -np.inf, np.inf
    else:
        b = ox * dx + oy * dy
        disc = b * b - a * c
        if disc < 0.0:
            return np.inf
        root = math.sqrt(disc)
        t_near = (-b - root) / a
        t_far = (-b + root) / a
    half = 0.5 * (bottom_top[k, 1] - bottom_top[k, 0])
    mid = 0.5 * (bottom_top[k, 1] + bottom_top[k, 0])
    t_near, t_far = _slab(-mid, dz, half, t_near, t_far)
    if t_near > t_far or t_near <= 0.0:
        return np.inf
    return t_near


@njit(cache=True)
def _ray_sphere(center, radius2, dx, dy, dz, k):
    """Ray vs sphere ``k``; a sensor inside the sphere does not see it."""
    cx, cy, cz = center[k, 0], center[k, 1], center[k, 2]
    c = cx * cx + cy * cy + cz * cz - radius2[k]
    if c <= 0.0:
        return np.inf
    b = cx * dx + cy * dy + cz * dz
    disc = b * b - c
    if b <= 0.0 or disc < 0.0:
        return np.inf
    t = b - math.sqrt(disc)
    if t <= 0.0:
        return np.inf
    return t
