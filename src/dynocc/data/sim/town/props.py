"""Town-builder helpers: static props as LiDAR primitives.

Boxes (buildings, walls, hedges, sign plates, masts), trees (trunk cylinder and crown
sphere), street lights, stop signs and traffic lights, each registered as an unlabelled
:class:`~dynocc.data.sim.scene.SceneObject`; and the final :class:`Primitives` arrays.
World frame, metres, radians.
"""

from __future__ import annotations

import math

import numpy as np

from dynocc.data.frame import ObjectClass
from dynocc.data.sim.scene import Primitives, SceneObject


class StaticPropsMixin:
    """Adds primitives to ``boxes``, ``cylinders`` and ``spheres`` and objects to
    ``static_objects``; turns them into :class:`Primitives`."""

    def _terrain_z(self, x: float, y: float) -> float:
        return float(self.heightfield.height_at(np.array([x]), np.array([y]))[0])

    def _new_static(self, kind: str, centre, size, yaw) -> int:
        self.static_objects.append(
            SceneObject(
                kind=kind,
                class_id=int(ObjectClass.UNKNOWN),
                track_id=-1,
                center=np.asarray(centre, dtype=np.float64),
                size=np.asarray(size, dtype=np.float64),
                heading=float(yaw),
                velocity=np.zeros(3),
                labelled=False,
            )
        )
        return len(self.static_objects) - 1

    def _box(self, kind, xy, yaw, length, width, height, z_bottom=None, obj=None):
        """Add an oriented box standing on the terrain (or from ``z_bottom``)."""
        if z_bottom is None:
            # Stand on the lowest corner (sunk a little) so sloped ground never shows a gap.
            c, s = math.cos(yaw), math.sin(yaw)
            du = np.array([1, 1, -1, -1]) * 0.5 * length
            dv = np.array([1, -1, 1, -1]) * 0.5 * width
            corner_z = self.heightfield.height_at(xy[0] + c * du - s * dv, xy[1] + s * du + c * dv)
            top = self._terrain_z(xy[0], xy[1]) + height
            z_bottom = float(np.min(corner_z)) - 0.15
            height = top - z_bottom
        centre = np.array([xy[0], xy[1], z_bottom + height / 2])
        if obj is None:
            obj = self._new_static(kind, centre, (length, width, height), yaw)
        self.boxes.append((centre, (length, width, height), yaw, obj))
        return obj

    def _tree(self, xy, crown_scale=1.0):
        rng = self.rng
        z = self._terrain_z(xy[0], xy[1])
        crown = float(rng.uniform(1.3, 2.4)) * crown_scale
        trunk_top = 1.7 + 0.5 * crown + float(rng.uniform(0.0, 0.6))  # crown base 1.7-2.3 m
        radius = float(rng.uniform(0.12, 0.18))
        crown_centre = np.array([xy[0], xy[1], z + trunk_top + 0.5 * crown])
        obj = self._new_static(
            "tree",
            np.array([xy[0], xy[1], z + 0.5 * (trunk_top + 1.5 * crown)]),
            (2 * crown, 2 * crown, trunk_top + 1.5 * crown),
            0.0,
        )
        self.cylinders.append(
            (np.array(xy, dtype=float), radius, (z - 0.2, z + trunk_top + 0.3), obj)
        )
        self.spheres.append((crown_centre, crown, obj))

    def _street_light(self, xy, toward_road: np.ndarray, pole: bool = True):
        """A street light at ``xy`` with its arm over ``toward_road``; ``pole=False`` adds
        only a second arm to the light last added there (a double-armed median light)."""
        z = self._terrain_z(xy[0], xy[1])
        yaw = math.atan2(toward_road[1], toward_road[0])
        if pole:
            height = float(self.rng.uniform(6.5, 8.0))
            obj = self._new_static(
                "street_light", np.array([xy[0], xy[1], z + height / 2]), (0.2, 0.2, height), yaw
            )
            self.cylinders.append((np.array(xy, dtype=float), 0.1, (z - 0.2, z + height), obj))
        else:
            obj = len(self.static_objects) - 1
            height = float(self.static_objects[obj].size[2])
        arm_centre = np.asarray(xy) + 0.9 * toward_road
        self._box(None, arm_centre, yaw, 1.9, 0.25, 0.18, z_bottom=z + height - 0.25, obj=obj)

    def _stop_sign(self, xy, facing: np.ndarray):
        z = self._terrain_z(xy[0], xy[1])
        yaw = math.atan2(facing[1], facing[0])
        obj = self._new_static(
            "stop_sign", np.array([xy[0], xy[1], z + 1.4]), (0.75, 0.75, 2.8), yaw
        )
        self.cylinders.append((np.array(xy, dtype=float), 0.04, (z - 0.2, z + 2.2), obj))
        self._box(None, xy, yaw, 0.05, 0.75, 0.75, z_bottom=z + 2.05, obj=obj)

    def _traffic_light(self, xy, facing: np.ndarray, over_road: np.ndarray, reach_m: float):
        z = self._terrain_z(xy[0], xy[1])
        yaw = math.atan2(facing[1], facing[0])
        height = 5.6
        obj = self._new_static(
            "traffic_light", np.array([xy[0], xy[1], z + height / 2]), (0.3, 0.3, height), yaw
        )
        self.cylinders.append((np.array(xy, dtype=float), 0.13, (z - 0.2, z + height), obj))
        mast_yaw = math.atan2(over_road[1], over_road[0])
        mast_centre = np.asarray(xy) + 0.5 * reach_m * over_road
        self._box(
            None, mast_centre, mast_yaw, reach_m, 0.2, 0.2, z_bottom=z + height - 0.3, obj=obj
        )
        head = np.asarray(xy) + (reach_m - 0.4) * over_road
        # Over a wide road the ground may rise under the head: keep its clearance.
        z_head = max(z, self._terrain_z(head[0], head[1]))
        self._box(None, head, yaw, 0.35, 0.35, 1.0, z_bottom=z_head + height - 1.35, obj=obj)
        self._box(None, xy, yaw, 0.3, 0.3, 0.9, z_bottom=z + 2.2, obj=obj)

    def _primitives(self) -> Primitives:
        def arr(items, k, shape, dtype=np.float64):
            if not items:
                return np.zeros(shape, dtype)
            return np.array([it[k] for it in items], dtype=dtype)

        boxes, cyls, sphs = self.boxes, self.cylinders, self.spheres
        return Primitives(
            box_center=arr(boxes, 0, (0, 3)),
            box_size=arr(boxes, 1, (0, 3)),
            box_yaw=arr(boxes, 2, (0,)),
            box_object=arr(boxes, 3, (0,), np.int32),
            cyl_center_xy=arr(cyls, 0, (0, 2)),
            cyl_radius=arr(cyls, 1, (0,)),
            cyl_z=arr(cyls, 2, (0, 2)),
            cyl_object=arr(cyls, 3, (0,), np.int32),
            sph_center=arr(sphs, 0, (0, 3)),
            sph_radius=arr(sphs, 1, (0,)),
            sph_object=arr(sphs, 2, (0,), np.int32),
        )
