"""The geometric description of the simulated world at one instant, in world coordinates.

This is the contract between the world model (``world.py``: town, actors, ego) and the
ray-casting LiDAR (``lidar``). Everything is flat numpy arrays so the ray caster can be
compiled with numba. All lengths in metres, angles in radians, world frame (x east,
y north, z up).

Every primitive carries an ``object_index``: an index into the scene's object table
(``Scene.objects``), so a return can be traced back to the actor or structure it hit.
Terrain hits report ``TERRAIN_HIT`` and rays that hit nothing ``NO_HIT``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NO_HIT = -2
TERRAIN_HIT = -1


@dataclass
class Heightfield:
    """Terrain height ``z = h(x, y)`` sampled on a regular grid, bilinear in between.

    Attributes:
        origin_xy: ``(2,)`` float64, world (x, y) of sample ``heights[0, 0]``.
        resolution_m: spacing of the samples in x and y.
        heights: ``(NX, NY)`` float32, ``heights[i, j] = h(origin_x + i * res, origin_y + j * res)``.
        surface: optional ``(NX, NY)`` int8 :class:`~dynocc.data.frame.Surface` of each
            sample (road, sidewalk and curb, terrain).
    Outside the sampled area the height is the nearest edge sample (clamped).
    Curbs are steps in this field (a sidewalk is 8 to 25 cm higher than the road next to it).
    """

    origin_xy: np.ndarray
    resolution_m: float
    heights: np.ndarray
    surface: np.ndarray | None = None

    def surface_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``Surface`` value of the ground at world points ``(x, y)``, int8.

        The four samples around a point vote by the largest value, so a curb face (whose
        cell has road and sidewalk corners) counts as sidewalk and curb. Without a surface
        map every point is ``Surface.ROAD``.
        """
        x = np.asarray(x)
        if self.surface is None:
            return np.ones(x.shape, np.int8)
        nx, ny = self.surface.shape
        fx = np.clip((x - self.origin_xy[0]) / self.resolution_m, 0.0, nx - 1.000001)
        fy = np.clip((np.asarray(y) - self.origin_xy[1]) / self.resolution_m, 0.0, ny - 1.000001)
        i = np.floor(fx).astype(np.int64)
        j = np.floor(fy).astype(np.int64)
        s = self.surface
        return np.maximum(
            np.maximum(s[i, j], s[i + 1, j]), np.maximum(s[i, j + 1], s[i + 1, j + 1])
        )

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear terrain height at world points ``(x, y)`` (any equal shapes), metres."""
        nx, ny = self.heights.shape
        fx = np.clip((np.asarray(x) - self.origin_xy[0]) / self.resolution_m, 0.0, nx - 1.000001)
        fy = np.clip((np.asarray(y) - self.origin_xy[1]) / self.resolution_m, 0.0, ny - 1.000001)
        i = np.floor(fx).astype(np.int64)
        j = np.floor(fy).astype(np.int64)
        tx = fx - i
        ty = fy - j
        h = self.heights
        return (
            h[i, j] * (1 - tx) * (1 - ty)
            + h[i + 1, j] * tx * (1 - ty)
            + h[i, j + 1] * (1 - tx) * ty
            + h[i + 1, j + 1] * tx * ty
        )


@dataclass
class Primitives:
    """Solid shapes of one instant, world frame.

    Oriented boxes (vehicles, buildings, walls, hedges, pedestrians' bodies):
        box_center ``(B, 3)``, box_size ``(B, 3)`` (length, width, height),
        box_yaw ``(B,)``, box_object ``(B,)`` int32.
    Vertical cylinders (poles, trunks):
        cyl_center_xy ``(C, 2)``, cyl_radius ``(C,)``, cyl_z ``(C, 2)`` (bottom, top),
        cyl_object ``(C,)`` int32.
    Spheres (tree crowns, heads):
        sph_center ``(S, 3)``, sph_radius ``(S,)``, sph_object ``(S,)`` int32.
    """

    box_center: np.ndarray
    box_size: np.ndarray
    box_yaw: np.ndarray
    box_object: np.ndarray
    cyl_center_xy: np.ndarray
    cyl_radius: np.ndarray
    cyl_z: np.ndarray
    cyl_object: np.ndarray
    sph_center: np.ndarray
    sph_radius: np.ndarray
    sph_object: np.ndarray

    @staticmethod
    def empty() -> Primitives:
        return Primitives(
            box_center=np.zeros((0, 3)),
            box_size=np.zeros((0, 3)),
            box_yaw=np.zeros(0),
            box_object=np.zeros(0, np.int32),
            cyl_center_xy=np.zeros((0, 2)),
            cyl_radius=np.zeros(0),
            cyl_z=np.zeros((0, 2)),
            cyl_object=np.zeros(0, np.int32),
            sph_center=np.zeros((0, 3)),
            sph_radius=np.zeros(0),
            sph_object=np.zeros(0, np.int32),
        )

    @staticmethod
    def concatenate(parts: list[Primitives]) -> Primitives:
        if not parts:
            return Primitives.empty()
        return Primitives(
            **{
                name: np.concatenate([getattr(p, name) for p in parts])
                for name in Primitives.__dataclass_fields__
            }
        )


@dataclass
class SceneObject:
    """One row of the object table: what a primitive belongs to.

    ``class_id`` uses :class:`dynocc.data.frame.ObjectClass` for labelled actors; static
    structures (buildings, walls, poles, trees, hedges) use ``ObjectClass.UNKNOWN`` with
    ``track_id = -1`` and are not reported as boxes.
    """

    kind: str
    class_id: int
    track_id: int
    center: np.ndarray  # (3,) world box centre
    size: np.ndarray  # (3,) length, width, height
    heading: float  # world yaw
    velocity: np.ndarray  # (3,) world velocity, m/s
    labelled: bool  # reported as a Frame box


@dataclass
class Scene:
    """Everything the LiDAR can see at one instant."""

    terrain: Heightfield
    primitives: Primitives
    objects: list[SceneObject]
