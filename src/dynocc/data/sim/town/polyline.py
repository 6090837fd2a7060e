"""2D polylines parametrised by arc length, and the geometric helpers built on them.

World frame: x east, y north, metres. Used for lane centrelines, connectors through
junctions, U-turn loops and pedestrian paths.
"""

from __future__ import annotations

import bisect
import math

import numpy as np


def _rot90(v: np.ndarray) -> np.ndarray:
    """Rotate 2-vectors (..., 2) by +90 degrees (to the left)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


class Polyline:
    """A 2D piecewise-linear curve parametrised by arc length ``s`` (metres, world frame).

    Attributes:
        points: ``(K, 2)`` vertices. s: ``(K,)`` arc length at each vertex.
        directions: ``(K-1, 2)`` unit direction of each piece. length: total length.
    Scalar evaluation (:meth:`pose_at`) is pure Python for speed inside per-agent loops;
    beyond either end the curve is extended along its end pieces.
    """

    __slots__ = (
        "points",
        "s",
        "directions",
        "length",
        "_s",
        "_x",
        "_y",
        "_dx",
        "_dy",
        "_n",
        "_kappa",
    )

    def __init__(self, points: np.ndarray):
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if len(pts) > 1:
            step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            keep = np.concatenate([[True], step > 1e-6])
            pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a polyline needs two distinct points")
        pieces = np.diff(pts, axis=0)
        lengths = np.linalg.norm(pieces, axis=1)
        self.points = pts
        self.s = np.concatenate([[0.0], np.cumsum(lengths)])
        self.directions = pieces / lengths[:, None]
        self.length = float(self.s[-1])
        self._s = self.s.tolist()
        self._x = pts[:, 0].tolist()
        self._y = pts[:, 1].tolist()
        self._dx = self.directions[:, 0].tolist()
        self._dy = self.directions[:, 1].tolist()
        self._n = len(pts) - 1
        self._kappa = None

    def curvature_at(self, s: float) -> float:
        """Signed curvature (1/m, positive turning left) of the piece containing ``s``."""
        if self._kappa is None:
            kappa = self.signed_curvature()
            self._kappa = (0.5 * (kappa[:-1] + kappa[1:])).tolist()
        i = bisect.bisect_right(self._s, s) - 1
        return self._kappa[min(max(i, 0), self._n - 1)]

    def pose_at(self, s: float) -> tuple[float, float, float, float]:
        """``(x, y, dx, dy)``: point and unit tangent at arc length ``s`` (scalar)."""
        i = bisect.bisect_right(self._s, s) - 1
        if i < 0:
            i = 0
        elif i >= self._n:
            i = self._n - 1
        t = s - self._s[i]
        dx = self._dx[i]
        dy = self._dy[i]
        return self._x[i] + t * dx, self._y[i] + t * dy, dx, dy

    def points_at(self, s: np.ndarray) -> np.ndarray:
        """``(N, 2)`` points at arc lengths ``s`` ``(N,)`` (clamped to the curve)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        return np.stack(
            [np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])],
            axis=-1,
        )

    def tangents_at(self, s: np.ndarray) -> np.ndarray:
        """``(N, 2)`` unit tangents at arc lengths ``s``."""
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self._n - 1)
        return self.directions[i]

    def reversed(self) -> Polyline:
        return Polyline(self.points[::-1])

    def offset(self, lateral_m) -> Polyline:
        """Parallel curve, ``lateral_m`` to the left (negative: right), mitred at vertices.

        ``lateral_m`` is a scalar or a ``(K,)`` array with one offset per vertex.
        """
        lateral_m = np.broadcast_to(np.asarray(lateral_m, dtype=np.float64), (len(self.points),))[
            :, None
        ]
        normals = _rot90(self.directions)
        vertex_normals = np.empty_like(self.points)
        vertex_normals[0] = normals[0]
        vertex_normals[-1] = normals[-1]
        if len(self.points) > 2:
            bisector = normals[:-1] + normals[1:]
            bisector /= np.linalg.norm(bisector, axis=1, keepdims=True)
            miter = 1.0 / np.maximum(np.sum(bisector * normals[:-1], axis=1), 0.3)
            vertex_normals[1:-1] = bisector * miter[:, None]
        return Polyline(self.points + lateral_m * vertex_normals)

    def trimmed(self, s_start: float, s_end: float) -> Polyline:
        """The piece between arc lengths ``s_start < s_end``."""
        inner = (self.s > s_start) & (self.s < s_end)
        pts = np.concatenate(
            [
                self.points_at(np.array([s_start])),
                self.points[inner],
                self.points_at(np.array([s_end])),
            ]
        )
        return Polyline(pts)

    def resampled(self, step_m: float) -> np.ndarray:
        """``(N, 2)`` points every ``step_m`` or closer, including both ends."""
        n = max(2, int(math.ceil(self.length / step_m)) + 1)
        return self.points_at(np.linspace(0.0, self.length, n))

    def signed_curvature(self) -> np.ndarray:
        """``(K,)`` curvature estimate at each vertex, 1/m, positive turning left (0 at the ends)."""
        kappa = np.zeros(len(self.points))
        if len(self.points) > 2:
            d0 = self.directions[:-1]
            d1 = self.directions[1:]
            turn = np.arctan2(d0[:, 0] * d1[:, 1] - d0[:, 1] * d1[:, 0], np.sum(d0 * d1, axis=1))
            seg = np.diff(self.s)
            kappa[1:-1] = turn / (0.5 * (seg[:-1] + seg[1:]))
        return kappa

    def curvature(self) -> np.ndarray:
        """``(K,)`` unsigned curvature estimate at each vertex, 1/m (0 at the ends)."""
        return np.abs(self.signed_curvature())


def filleted_polyline(
    waypoints: list[np.ndarray], radius_m: float, step_m: float = 1.0
) -> Polyline:
    """A polyline through ``waypoints`` with every inner corner replaced by a circular arc.

    ``radius_m`` is reduced where a corner's neighbouring pieces are too short.
    Arcs are sampled every ``step_m`` metres of arc or closer.
    """
    wps = [np.asarray(w, dtype=np.float64) for w in waypoints]
    out = [wps[0]]
    for i in range(1, len(wps) - 1):
        prev, corner, nxt = wps[i - 1], wps[i], wps[i + 1]
        d_in = corner - prev
        d_out = nxt - corner
        len_in = np.linalg.norm(d_in)
        len_out = np.linalg.norm(d_out)
        d_in /= len_in
        d_out /= len_out
        cross = d_in[0] * d_out[1] - d_in[1] * d_out[0]
        angle = math.atan2(cross, float(np.dot(d_in, d_out)))
        if abs(angle) < 1e-4:
            out.append(corner)
            continue
        r = min(radius_m, 0.99 * min(len_in, len_out) / math.tan(abs(angle) / 2))
        tangent = r * math.tan(abs(angle) / 2)
        start = corner - tangent * d_in
        side = _rot90(d_in) if angle > 0 else -_rot90(d_in)
        centre = start + r * side
        a0 = math.atan2(start[1] - centre[1], start[0] - centre[0])
        n = max(2, int(math.ceil(r * abs(angle) / step_m)) + 1)
        for t in np.linspace(0.0, angle, n):
            out.append(centre + r * np.array([math.cos(a0 + t), math.sin(a0 + t)]))
    out.append(wps[-1])
    return Polyline(np.array(out))


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)
