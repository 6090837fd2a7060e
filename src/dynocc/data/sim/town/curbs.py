"""Curbs, sidewalks and the surface map of the town's ground.

Every heightfield sample belongs to the road side (road, left or right) whose centreline is
nearest. Each road side draws its own curb height (``curb_height_min_m`` to
``curb_height_max_m``) and sidewalk cross-slope (rise over run, rising away from the curb,
``sidewalk_cross_slope_min`` to ``..._max``); both are blended over a few metres where two
road sides meet (junction corners), so sidewalks never show a false step. Driveway ramps
and the curb cuts at crosswalk ends lower the curb to a lip of 15 % of its height at the
road edge, ramping up to the full sidewalk over 1.2 m. Where a smooth random field says the
road falls away, the carriageway is lowered by up to ``road_fall_m`` (never more than
leaves the sidewalk ``max_sidewalk_rise_m`` above the road). Dead-end turning circles get a
raised traffic island, and the avenues a raised median (``MEDIAN_CURB_MIN_M`` to
``..._MAX_M`` above the carriageway, from stop line to stop line). Heights in metres, world frame (x east, y north, z up).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import uniform_filter

from dynocc.data.frame import Surface

CUT_LIP_FRACTION = 0.15  # curb left at the road edge of a driveway ramp or curb cut
RAMP_LENGTH_M = 1.2  # a ramp rises from the lip to the full sidewalk over this run
ISLAND_RADIUS_M = 2.5  # the raised island at the centre of a dead-end turning circle
BLEND_M = 4.0  # width over which curb heights and slopes of neighbouring road sides blend
MEDIAN_CURB_MIN_M = 0.10  # a median's curb height above the carriageway, drawn per town
MEDIAN_CURB_MAX_M = 0.15
MEDIAN_END_GAP_M = 0.5  # a median ends this far short of the stop line


def stamp_rectangle(field, xs, ys, centre, along, half_length, half_width, value=1.0):
    """Raise ``field`` (``(len(xs), len(ys))``) to ``value`` inside an oriented rectangle.

    ``along`` is the unit direction of its ``half_length`` axis; metres, world frame.
    """
    res = xs[1] - xs[0]
    reach = math.hypot(half_length, half_width)
    i0 = max(0, int((centre[0] - reach - xs[0]) / res))
    i1 = min(len(xs), int((centre[0] + reach - xs[0]) / res) + 2)
    j0 = max(0, int((centre[1] - reach - ys[0]) / res))
    j1 = min(len(ys), int((centre[1] + reach - ys[0]) / res) + 2)
    if i0 >= i1 or j0 >= j1:
        return
    gx = xs[i0:i1, None] - centre[0]
    gy = ys[None, j0:j1] - centre[1]
    u = gx * along[0] + gy * along[1]
    v = -gx * along[1] + gy * along[0]
    inside = (np.abs(u) <= half_length) & (np.abs(v) <= half_width)
    window = field[i0:i1, j0:j1]
    window[inside] = np.maximum(window[inside], value)


def driveway_sites(roads, params, rng):
    """Driveways along both sides of every road: ``(curb_xy, along, outward, width)`` rows.

    Spacing is ``driveway_spacing_m`` on average (at least 8 m), away from the road ends.
    """
    sites = []
    for road in roads:
        hw = road.half_width_m
        clear = hw + params.sidewalk_width_m + 14.0  # corner lots keep their buildings
        line = road.centreline
        far = clear if road.end_junction >= 0 else params.dead_end_disc_radius_m + 6.0
        for side in (+1, -1):
            a = clear + float(rng.uniform(0.0, params.driveway_spacing_m))
            while a < line.length - far:
                width = float(rng.uniform(3.0, 5.0))
                px, py, dx, dy = line.pose_at(a)
                outward = side * np.array([-dy, dx])
                curb = np.array([px, py]) + hw * outward
                sites.append((curb, np.array([dx, dy]), outward, width))
                a += 8.0 + float(rng.exponential(params.driveway_spacing_m))
    return sites


def smooth_field(xs, ys, rng, wavelength_m: float) -> np.ndarray:
    """``(len(xs), len(ys))`` float32 smooth random field in [0, 1] (three cosine waves)."""
    field = np.zeros((len(xs), len(ys)), np.float32)
    for _ in range(3):
        angle = rng.uniform(0, 2 * math.pi)
        k = 2 * math.pi / (wavelength_m * rng.uniform(0.8, 1.3))
        phase = rng.uniform(0, 2 * math.pi)
        ax = np.cos(k * math.cos(angle) * xs + phase).astype(np.float32)
        bx = np.sin(k * math.cos(angle) * xs + phase).astype(np.float32)
        ay = np.cos(k * math.sin(angle) * ys).astype(np.float32)
        by = np.sin(k * math.sin(angle) * ys).astype(np.float32)
        field += ax[:, None] * ay[None, :] - bx[:, None] * by[None, :]
    return np.clip(0.5 + field / 3.0, 0.0, 1.0)


class CurbMixin:
    """Town-builder step: curbs, sidewalks, ramps, islands and the surface map.

    Needs ``roads``, ``crosswalks``, ``ped_edges`` and the terrain samples; sets
    ``driveways`` (their curb sites, which street furniture leaves free; the lots behind
    may hold garages) and returns the heights and the
    ``(NX, NY)`` int8 surface map (:class:`~dynocc.data.frame.Surface`).
    """

    def _shape_ground(self, xs, ys, heights, road_dist, road_side, median):
        p = self.p
        rng = self.rng
        hw = p.half_road_width_m
        sw = p.sidewalk_width_m
        res = p.heightfield_resolution_m
        n_sides = 2 * len(self.roads)
        curb_by_side = rng.uniform(p.curb_height_min_m, p.curb_height_max_m, n_sides)
        slope_by_side = rng.uniform(p.sidewalk_cross_slope_min, p.sidewalk_cross_slope_max, n_sides)
        size = max(1, int(round(BLEND_M / res)))
        curb = uniform_filter(curb_by_side[road_side].astype(np.float32), size, mode="nearest")
        slope = uniform_filter(slope_by_side[road_side].astype(np.float32), size, mode="nearest")

        # Driveway ramps and curb cuts at the crosswalk ends: cut = 1 inside them.
        cut = np.zeros_like(heights)
        self.driveways = driveway_sites(self.roads, p, rng)
        for curb_xy, along, outward, width in self.driveways:
            stamp_rectangle(cut, xs, ys, curb_xy + 0.5 * sw * outward, along, width / 2, sw / 2)
        for crosswalk in self.crosswalks:
            path = self.ped_edges[crosswalk.edge].path.points
            for end in (path[0], path[-1]):
                stamp_rectangle(cut, xs, ys, end, np.array([1.0, 0.0]), 1.6, 1.6)

        off_road = np.maximum(road_dist - hw, 0.0)
        ramp = np.clip(1.0 - off_road / RAMP_LENGTH_M, 0.0, 1.0)
        curb_here = curb * (1.0 - (1.0 - CUT_LIP_FRACTION) * cut * ramp)
        rise = curb_here + slope * np.minimum(off_road, sw)
        on_road = road_dist <= hw

        # Dead-end turning circles: a raised island in the middle.
        island = np.zeros_like(on_road)
        for road in self.roads:
            if road.dead_end_centre is not None:
                c = road.dead_end_centre
                near = (xs[:, None] - c[0]) ** 2 + (ys[None, :] - c[1]) ** 2 <= ISLAND_RADIUS_M**2
                island |= near
        island &= on_road
        median = median & on_road & ~island

        # Where the road falls away, lower the carriageway (the sidewalk stays put); a
        # median stands on the carriageway.
        fall = p.road_fall_m * np.clip(2.0 * smooth_field(xs, ys, rng, 110.0) - 1.0, 0.0, 1.0)
        fall = np.minimum(fall, np.maximum(p.max_sidewalk_rise_m - curb, 0.0))
        median_curb = float(rng.uniform(MEDIAN_CURB_MIN_M, MEDIAN_CURB_MAX_M))
        on_road_height = np.where(median, median_curb - fall, -fall)
        heights += np.where(on_road & ~island, on_road_height, np.where(island, curb, rise))

        surface = np.full(heights.shape, int(Surface.TERRAIN), np.int8)
        surface[off_road <= sw] = int(Surface.SIDEWALK)
        surface[on_road] = int(Surface.ROAD)
        surface[island | median] = int(Surface.SIDEWALK)
        return heights, surface
