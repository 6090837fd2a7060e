"""The town's ground: the smooth terrain shape and the heightfield with curbs.

Heights in metres, world frame (x east, y north, z up). :class:`TerrainMixin` is the
terrain step of the town builder (see :mod:`dynocc.data.sim.town.builder`).
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.sim.scene import Heightfield
from dynocc.data.sim.town.curbs import BLEND_M, MEDIAN_END_GAP_M


class TerrainShape:
    """The smooth ground ``z = slope . (x, y) + sum of cosine bumps`` (no curbs), metres."""

    def __init__(
        self,
        gradient: np.ndarray,
        wave_vectors: np.ndarray,
        phases: np.ndarray,
        amplitudes: np.ndarray,
        z_offset: float,
    ):
        self.gradient = gradient  # (2,)
        self.wave_vectors = wave_vectors  # (C, 2) rad/m
        self.phases = phases  # (C,)
        self.amplitudes = amplitudes  # (C,)
        self.z_offset = z_offset

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        arg = (
            x[..., None] * self.wave_vectors[:, 0]
            + y[..., None] * self.wave_vectors[:, 1]
            + self.phases
        )
        return (
            self.gradient[0] * x
            + self.gradient[1] * y
            + np.sum(self.amplitudes * np.cos(arg), axis=-1)
            + self.z_offset
        )

    def gradient_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``(..., 2)`` terrain gradient ``(dz/dx, dz/dy)``."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        arg = (
            x[..., None] * self.wave_vectors[:, 0]
            + y[..., None] * self.wave_vectors[:, 1]
            + self.phases
        )
        s = -self.amplitudes * np.sin(arg)
        return np.stack(
            [
                self.gradient[0] + s @ self.wave_vectors[:, 0],
                self.gradient[1] + s @ self.wave_vectors[:, 1],
            ],
            axis=-1,
        )

    def grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """``(len(xs), len(ys))`` float32 heights on a grid, via a separable product."""
        kx = self.wave_vectors[:, 0]
        ky = self.wave_vectors[:, 1]
        ax = xs[:, None] * kx + self.phases
        ay = ys[:, None] * ky
        left = np.concatenate([self.amplitudes * np.cos(ax), -self.amplitudes * np.sin(ax)], axis=1)
        right = np.concatenate([np.cos(ay), np.sin(ay)], axis=1).T
        h = left.astype(np.float32) @ right.astype(np.float32)  # float32 keeps memory low
        h += (self.gradient[0] * xs + self.z_offset).astype(np.float32)[:, None]
        h += (self.gradient[1] * ys).astype(np.float32)[None, :]
        return h


class TerrainMixin:
    """Town-builder step: samples the terrain over the road network's extent.

    Sets ``heightfield`` (curbs, sidewalks, ramps, islands and medians shaped by
    :class:`~dynocc.data.sim.town.curbs.CurbMixin`, with its surface map), ``terrain_shape``,
    ``bounds``, ``road_dist`` (distance of every sample to the nearest road centreline,
    less how much wider than a street that road is, so the curb lies at
    ``half_road_width_m`` on every road; used to place structures) and ``grid_axes``.
    """

    def _terrain(self):
        p = self.p
        res = p.heightfield_resolution_m
        hw = max(r.half_width_m for r in self.roads)
        cut = hw + p.sidewalk_width_m + 1.0 + BLEND_M  # curb blending reaches this far
        all_pts = [r.centreline.points for r in self.roads]
        pts = np.concatenate(all_pts)
        margin = hw + p.sidewalk_width_m + 26.0
        xmin, ymin = pts.min(axis=0) - margin
        xmax, ymax = pts.max(axis=0) + margin
        xmin = math.floor(xmin / res) * res
        ymin = math.floor(ymin / res) * res
        nx = int(math.ceil((xmax - xmin) / res)) + 1
        ny = int(math.ceil((ymax - ymin) / res)) + 1
        xs = xmin + res * np.arange(nx)
        ys = ymin + res * np.arange(ny)

        # Distance from every sample to the nearest road centreline (capped), and discs.
        road_dist = np.full((nx, ny), np.inf, dtype=np.float32)
        road_side = np.zeros((nx, ny), dtype=np.int32)  # 2 * road + (1 left of travel, 0 right)
        median = np.zeros((nx, ny), dtype=bool)  # raised medians of the avenues
        # A road ends square at a junction centre (no round cap there): the roads meeting
        # there pave the junction, and a wider road's cap would bulge across the far side
        # of a T junction.
        pieces = []
        for road in self.roads:
            q = road.centreline.points
            wider = road.half_width_m - p.half_road_width_m
            last = len(q) - 2
            for k, (a, b, s0) in enumerate(zip(q[:-1], q[1:], road.centreline.s[:-1])):
                square = (k == 0 and road.start_junction >= 0, k == last and road.end_junction >= 0)
                pieces.append((a, b, wider, road.index, float(s0), square))
            if road.dead_end_centre is not None:
                c = road.dead_end_centre
                extra = p.dead_end_disc_radius_m - p.half_road_width_m
                pieces.append((c, c, extra, road.index, 0.0, (False, False)))
        for a, b, extra, road_index, s0, square in pieces:
            lo = np.minimum(a, b) - cut - extra
            hi = np.maximum(a, b) + cut + extra
            i0 = max(0, int((lo[0] - xmin) / res))
            i1 = min(nx, int((hi[0] - xmin) / res) + 2)
            j0 = max(0, int((lo[1] - ymin) / res))
            j1 = min(ny, int((hi[1] - ymin) / res) + 2)
            if i0 >= i1 or j0 >= j1:
                continue
            gx = xs[i0:i1, None] - a[0]
            gy = ys[None, j0:j1] - a[1]
            ab = b - a
            denom = float(ab @ ab)
            if denom > 0:
                t_line = (gx * ab[0] + gy * ab[1]) / denom
                t = np.clip(t_line, 0.0, 1.0)
            else:
                t_line = t = 0.0
            true_d = np.sqrt((gx - t * ab[0]) ** 2 + (gy - t * ab[1]) ** 2)
            if square[0]:
                true_d = np.where(t_line < 0.0, np.inf, true_d)
            if square[1]:
                true_d = np.where(t_line > 1.0, np.inf, true_d)
            d = (true_d - extra).astype(np.float32)
            left = (ab[0] * gy - ab[1] * gx) > 0
            closer = d < road_dist[i0:i1, j0:j1]
            road_dist[i0:i1, j0:j1][closer] = d[closer]
            road_side[i0:i1, j0:j1][closer] = (2 * road_index + left.astype(np.int32))[closer]
            road = self.roads[road_index]
            if road.median_width_m > 0.0 and a is not b:
                # The median runs between the stop lines, a little short of them.
                s = s0 + t * math.sqrt(denom)
                lo_s = self.junctions[road.start_junction].stop_setback_m + MEDIAN_END_GAP_M
                hi_s = road.centreline.length - lo_s
                if road.end_junction >= 0:
                    hi_s = road.centreline.length - (
                        self.junctions[road.end_junction].stop_setback_m + MEDIAN_END_GAP_M
                    )
                on = (true_d <= 0.5 * road.median_width_m) & (s >= lo_s) & (s <= hi_s)
                window = median[i0:i1, j0:j1]
                window[closer] = on[closer]

        # Smooth ground: a plane of random direction plus a few long cosine bumps.
        slope_dir = self.rng.uniform(0, 2 * math.pi)
        slope = p.terrain_slope * self.rng.uniform(0.6, 1.2)
        gradient = slope * np.array([math.cos(slope_dir), math.sin(slope_dir)])
        n_waves = 6
        wavelengths = p.terrain_bump_wavelength_m * self.rng.uniform(0.8, 1.6, n_waves)
        angles = self.rng.uniform(0, 2 * math.pi, n_waves)
        wave_vectors = (2 * math.pi / wavelengths)[:, None] * np.stack(
            [np.cos(angles), np.sin(angles)], axis=1
        )
        phases = self.rng.uniform(0, 2 * math.pi, n_waves)
        amplitudes = np.full(n_waves, p.terrain_bump_amplitude_m * math.sqrt(2.0 / n_waves) * 0.7)
        centre = np.array([0.5 * (xmin + xmax), 0.5 * (ymin + ymax)])
        shape = TerrainShape(gradient, wave_vectors, phases, amplitudes, 0.0)
        shape.z_offset = -float(shape.height(centre[0], centre[1]))
        heights = shape.grid(xs, ys)
        heights, surface = self._shape_ground(xs, ys, heights, road_dist, road_side, median)
        self.heightfield = Heightfield(np.array([xmin, ymin]), res, heights, surface)
        self.terrain_shape = shape
        self.bounds = (float(xmin), float(ymin), float(xs[-1]), float(ys[-1]))
        self.road_dist = road_dist
        self.grid_axes = (xs, ys)
